"""The problems a reference run's planner failed on: a test set of them, to measure a second try (a retry).

A planner knows when it failed: no candidate passed the final check (`planner_success` false in its record). On the
default's v2 records that verdict is the paper's criterion's exactly (session 39: every planner success there is a
paper success). So a policy "plan; where no candidate passes, plan again with other settings" is measured by planning
only the reference's failures with the second settings: its success is the reference's successes plus the second
run's on these problems (`experiments/retry_success.py`). This script writes those problems, per set, as problem-set
files (`scene.io.save_problem_set`) that `evaluate` and `benchmarks/device/eval_sets.py` read like the test sets (a
slot "set@<DIR's name under data/testsets>" of `s18_call_variants.sh`), and a manifest with each problem's index in
its source set and its digest (the same as the source's: evaluation folders pair by digest).

With `--select unscored` (session 43) it writes instead the problems the reference's folder has not scored yet, in
the set's order: the rest of a folder begun at one chunk size, to plan at another (an evaluation folder resumes only
at its own chunk: on a shared H200 in session 43 the unguided chain planned 0.57 problems/s a process at chunk 1 and
1.31 at chunk 8, and the ensemble's folders were begun at chunk 1). `experiments/join_folders.py` joins the two folders' records for the tables.
`--ref-set SET=FOLDER` gives one set another reference (the ensemble's Both lives in another session's folder); a
manifest already in --out keeps its other sets.

Usage: python experiments/retry_subset.py --ref experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333
           [--testsets data/testsets/v2] [--sets global,both,hybrid] [--out data/testsets/v2_retry]
           [--select failed|unscored] [--ref-set SET=FOLDER ...]
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import paired_compare  # the same folder: scored records by digest, planner failures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=pathlib.Path, required=True, help="a variant's folder holding <set>/ records")
    ap.add_argument("--testsets", type=pathlib.Path, default=ROOT / "data" / "testsets" / "v2")
    ap.add_argument("--sets", default="global,both,hybrid")
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "data" / "testsets" / "v2_retry")
    ap.add_argument("--select", choices=("failed", "unscored"), default="failed",
                    help="failed: the reference's planner failures (default); unscored: the problems it has not scored")
    ap.add_argument("--ref-set", action="append", default=[], metavar="SET=FOLDER",
                    help="a variant's folder holding <SET>/ for this set instead of --ref (repeatable)")
    a = ap.parse_args(argv)
    from socdiff_jax import evaluate as ev
    from socdiff_jax.provenance import cited

    refs = {}
    for item in a.ref_set:
        name, sep, folder = item.partition("=")
        if not sep or not folder:
            ap.error(f"--ref-set wants SET=FOLDER, got {item!r}")
        refs[name] = pathlib.Path(folder)
    manifest = {"source": cited(a.testsets, ROOT), "ref": cited(a.ref, ROOT), "sets": {}}
    old = a.out / "manifest.json"
    if old.is_file():  # another call's sets stay (each set names its own reference and selection)
        prior = json.loads(old.read_text())
        if prior.get("source") == manifest["source"]:
            manifest["sets"] = dict(prior.get("sets") or {})
    a.out.mkdir(parents=True, exist_ok=True)
    for name in a.sets.split(","):
        path, ref = a.testsets / f"{name}.h5", refs.get(name, a.ref) / name
        if not path.is_file():
            ap.error(f"no test set {path}")
        if not ref.is_dir():
            ap.error(f"no reference records {ref}")
        records = paired_compare.records(ref)
        problems = ev.load_problems(path)
        digests = [ev.problem_digest(s) for s in problems]
        if a.select == "failed":
            chosen = paired_compare.planner_failures(records)
            keep = [i for i, d in enumerate(digests) if d in chosen]
        else:
            chosen = set(records)
            keep = [i for i, d in enumerate(digests) if d not in chosen]
        missing = sorted(set(records) - set(digests))
        if missing:
            raise SystemExit(f"{ref}: {len(missing)} scored problems are not in {path} (e.g. {missing[0]})")
        out = a.out / f"{name}.h5"
        try:
            ev.save_problem_subset([problems[i] for i in keep], out)
        except ValueError as e:
            raise SystemExit(f"error: {e}") from None
        manifest["sets"][name] = {
            "select": a.select, "ref": cited(ref, ROOT),
            "problems": len(keep), "of": len(problems), "scored_in_ref": len(records),
            "rows": [{"index": i, "digest": digests[i], "scene": problems[i].scene_type} for i in keep]}
        what = "the reference's planner failed" if a.select == "failed" else "the reference has not scored"
        print(f"{name}: {len(keep)} problems {what} -> {out}", flush=True)
    (a.out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
