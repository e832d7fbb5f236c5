"""Join an evaluation folder and the folder of its rest, planned at another chunk size, into one for the tables.

An evaluation folder resumes only at the chunk size it was begun with (`evaluate`'s run.json). The EDMP-style
ensemble's folders were begun at chunk 1 in sessions 18-19, and on a shared H200 (session 43) the unguided chain
planned 0.57 problems/s a process at chunk 1 against 1.31 at chunk 8. So the rest of such a folder (the HEAD) is written as
a test set of the problems it has not scored (`experiments/retry_subset.py --select unscored`), planned with the
same planner settings in chunks of 8 into a second folder (the TAIL), and joined here:

- every record is taken to its problem's index in the full SET file by digest (a record whose digest is not in
  SET is refused);
- a problem scored in both is refused, unless the head's record is an error (then the tail's replaces it);
- the two folders must hold the same run: run.json's meta (but `set_file`; it names the obstacle bucket and the
  cost kernel, so the tail plans at the head's) and planner record equal up to `evaluate`'s uncompared fields;
- OUT/<set>/ gets the records (packed, each with "joined": "head" or "tail" and its folder's chunk), summary.json
  and summary.md (`evaluate.summarize` over the full set's total), and run.json with both folders' calls (so the
  tables cite every card that planned into it) and "joined": the two folders and their chunk sizes. Its chunk is
  null: `evaluate` refuses to resume it, so it is regenerated from the two folders, never planned into.

While the tail is incomplete the joined records are the head's prefix of its interleaved order plus a spread prefix
of the rest's own order: spread over the set, but not one order's prefix (the tables' "n of 1800").

Usage: python experiments/join_folders.py --head experiments/results/eval_h100_s19_v2_20261222/ensemble+rad/global \\
           --tail experiments/results/ensemble_tail_h200_s44/ensemble+rad/global --set data/testsets/v2/global.h5 \\
           --out experiments/results/ensemble_joined_v2/ensemble+rad/global
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _run(folder: pathlib.Path) -> dict:
    try:
        return json.loads((folder / "run.json").read_text())
    except (OSError, ValueError) as e:
        raise SystemExit(f"error: {folder}: no readable run.json ({e})") from None


def join(head: pathlib.Path, tail: pathlib.Path, set_file: pathlib.Path, out: pathlib.Path) -> dict:
    """Write OUT from HEAD and TAIL (see the module docstring); returns the summary written."""
    from socdiff_jax import evaluate as ev
    from socdiff_jax.provenance import cited

    run_h, run_t = _run(head), _run(tail)
    strip = lambda m: {k: v for k, v in (m or {}).items() if k not in ev._UNCOMPARED_META}
    if strip(run_h.get("meta")) != strip(run_t.get("meta")):
        raise SystemExit(f"error: {head} and {tail} hold other runs: meta {strip(run_h.get('meta'))} against "
                         f"{strip(run_t.get('meta'))}")
    compared = lambda p: {k: v for k, v in (p or {}).items() if k not in ev._UNCOMPARED_PLANNER}
    diff = ev._planner_differences(compared(run_h.get("planner")), compared(run_t.get("planner")))
    if diff:
        raise SystemExit(f"error: {head} and {tail} hold other planner settings ({'; '.join(diff)})")
    problems = ev.load_problems(set_file)
    index = {ev.problem_digest(s): i for i, s in enumerate(problems)}
    joined: dict[str, dict] = {}
    for part, folder, chunk in (("head", head, run_h.get("chunk")), ("tail", tail, run_t.get("chunk"))):
        for r in ev.read_results(folder):
            d = r.get("digest")
            if d not in index:
                raise SystemExit(f"error: {folder}: problem {r.get('index')} (digest {d}) is not in {set_file}")
            if d in joined and not (part == "tail" and joined[d].get("error") is not None):
                raise SystemExit(f"error: problem {d} is scored in both {head} and {tail}")
            joined[d] = {**r, "index": index[d], "chunk": 0,
                         "joined": {"part": part, "chunk": r.get("chunk"), "index": r.get("index"), "chunk_size": chunk}}
    records = sorted(joined.values(), key=lambda r: r["index"])
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    if records:
        ev.write_chunk(out, 0, records)
        ev.pack_results(out)
    how = {"head": cited(head, ROOT), "tail": cited(tail, ROOT), "set": cited(set_file, ROOT),
           "head_chunk": run_h.get("chunk"), "tail_chunk": run_t.get("chunk"),
           "head_records": sum(1 for r in records if r["joined"]["part"] == "head"),
           "tail_records": sum(1 for r in records if r["joined"]["part"] == "tail")}
    run = {"format": ev.RUN_FORMAT, "chunk": None, "meta": run_h.get("meta") or {}, "joined": how,
           "planner": run_h.get("planner"), "calls": list(run_h.get("calls") or []) + list(run_t.get("calls") or [])}
    (out / "run.json").write_text(json.dumps(run, indent=1) + "\n")
    summary = ev.summarize(records, total=len(problems), meta={**(run_h.get("meta") or {}), "joined": how})
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "summary.md").write_text(ev.summary_markdown(summary))
    return summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--head", type=pathlib.Path, required=True, help="the folder begun first (one set's records)")
    ap.add_argument("--tail", type=pathlib.Path, required=True, help="the folder of its rest, at another chunk")
    ap.add_argument("--set", type=pathlib.Path, required=True, help="the full set's problem file")
    ap.add_argument("--out", type=pathlib.Path, required=True, help="the joined folder (<variant>/<set>; replaced)")
    a = ap.parse_args(argv)
    for p in (a.head, a.tail):
        if not p.is_dir():
            ap.error(f"no folder {p}")
    if not a.set.is_file():
        ap.error(f"no problem file {a.set}")
    if a.out.resolve() in (a.head.resolve(), a.tail.resolve()):
        ap.error("--out must be a folder of its own (it is replaced)")
    s = join(a.head, a.tail, a.set, a.out)
    pct = s["overall"]["success_paper_pct"]
    print(f"{a.out}: {s['problems_done']} of {s['problems_total']} problems, "
          f"{'-' if pct is None else f'{pct:.1f}'}% (paper's criterion)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
