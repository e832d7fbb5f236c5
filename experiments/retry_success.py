"""A second try where the planner failed: the success of "plan; where no candidate passes, plan again", per set.

`PlannerConfig.retry_w` plans again, at w times a factor and with a fresh key, only where the final check passed no
candidate. Its success on a set is therefore the reference run's successes plus, on the reference's planner
failures, the second run's: measured by planning those failures alone (`experiments/retry_subset.py` writes them as
test sets; `s18_call_variants.sh` plans a slot on them with VARIANT_SETS "set@v2_retry"). For each retry folder this
reads, per set and scene type: the reference's success, the retry policy's (both under the paper's criterion), the
failures the retry solved, and what the retries cost (the share of problems planned twice, the retries' median plan
time). With two or more retry folders the policies are paired on the failures they both planned (discordant pairs,
exact McNemar p), e.g. a retry at w / 4 against one at w with another key (a second draw of the same planner).

A retry is triggered by the planner's own verdict (`planner_success`), not the paper's criterion; a reference
problem the planner passed but the criterion failed stays failed (none in the default's v2 records: session 39).

  python experiments/retry_success.py --ref "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
      --retry "w/4=experiments/results/F/dynamic+rad~w=0.002083" --retry "w, new key=experiments/results/F/dynamic+rad~w=0.008333" \
      --out experiments/results/F/retry_success
writes OUT/retry.json, OUT/retry.md and OUT/retry.png (bars per set). Whole-set runs of other settings serve as retries too (their records on the
reference's failures are what a retry at those settings would have planned, with that run's keys): --partial reads
one not yet finished on the problems it scored.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import paired_compare  # the same folder: scored records by digest, McNemar's test

from socdiff_jax.provenance import provenance

KEY = "success_paper"


def policy(ref: dict, retry: dict, partial: bool = False) -> dict:
    """{scene type or "all": row} of the retry policy over the reference's records. Every reference planner
    failure must have a retry record (SystemExit naming how many do not: the retry run is unfinished), unless
    `partial`: then the policy is read on the reference problems the retry folder scored (a whole-set run not yet
    finished), and "n" says how many."""
    if partial:
        ref = {d: r for d, r in ref.items() if d in retry}
    failed = paired_compare.planner_failures(ref)
    missing = failed - set(retry)
    if missing:
        raise SystemExit(f"error: {len(missing)} of the reference's {len(failed)} planner failures have no retry "
                         f"record (e.g. {min(missing)}): finish the retry run first (or --partial)")
    scenes = sorted({r["scene_type"] for r in ref.values()})
    out = {}
    for s in scenes + ["all"]:
        ds = [d for d, r in ref.items() if s == "all" or r["scene_type"] == s]
        fs = [d for d in ds if d in failed]
        ref_ok = sum(bool(ref[d][KEY]) for d in ds)
        fixed = sum(bool(retry[d][KEY]) for d in fs)
        times = [retry[d]["plan_time_s"] for d in fs if isinstance(retry[d].get("plan_time_s"), (int, float))]
        out[s] = {"n": len(ds), "ref_solved": ref_ok, "ref_pct": 100.0 * ref_ok / len(ds),
                  "retried": len(fs), "retry_solved": fixed,
                  "policy_solved": ref_ok + fixed, "policy_pct": 100.0 * (ref_ok + fixed) / len(ds),
                  "retried_pct": 100.0 * len(fs) / len(ds),
                  "retry_median_plan_s": statistics.median(times) if times else None}
    return out


def pair(retries: dict, failed: set) -> list[dict]:
    """Each pair of retry folders on the failures both planned: discordant pairs and McNemar's p."""
    names = list(retries)
    rows = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            ra = {d: r for d, r in retries[a].items() if d in failed}
            rb = {d: r for d, r in retries[b].items() if d in failed}
            c = paired_compare.compare(ra, rb, KEY)
            rows.append({"a": a, "b": b, **c})
    return rows


def retry_folder(folders: list, name: str, label: str) -> pathlib.Path | None:
    """The one folder of a label's that holds <name>/ (a label may take one folder per set, e.g. a variant landed in
    another results folder for each set); None when none does, SystemExit when several do."""
    have = [f for f in folders if (f / name).is_dir()]
    if len(have) > 1:
        raise SystemExit(f"error: --retry {label}: {', '.join(map(str, have))} all hold {name}/; give one")
    return have[0] / name if have else None


def summary_lines(res: dict) -> list[str]:
    """The "all" row of every set and retry: one short table (README's)."""
    lines = [("| set | retry | problems | first attempt % | with the retry % | failures solved by the retry "
              "| planned twice % |"), "|---|---|---|---|---|---|---|"]
    for name, out in res["sets"].items():
        for lab, rows in out["policies"].items():
            r = rows["all"]
            lines.append(f"| {name} | {lab} | {r['n']} | {r['ref_pct']:.1f} | {r['policy_pct']:.1f} | "
                         f"{r['retry_solved']} of {r['retried']} | {r['retried_pct']:.1f} |")
    return lines


def figure(res: dict, path: pathlib.Path) -> None:
    """Grouped bars: per set, the first attempt's success and the policy's with each retry (the paper's criterion)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    sets = list(res["sets"])
    labels = list(dict.fromkeys(lab for s in sets for lab in res["sets"][s]["policies"]))
    width = 0.8 / (len(labels) + 1)
    fig, ax = plt.subplots(figsize=(max(7.0, 2.2 * len(sets) + 0.4 * len(labels) + 2.0), 4.2))
    lo, handles = 100.0, []
    for j, lab in enumerate(["first attempt", *labels]):
        xs, ys, part = [], [], []
        for i, s in enumerate(sets):
            pol = res["sets"][s]["policies"]
            if j == 0:  # the whole set's first attempt (the reference rate over the most problems read)
                r = max(pol.values(), key=lambda p: p["all"]["n"])["all"]
                y = r["ref_pct"]
            elif lab in pol:
                r = pol[lab]["all"]
                y = r["policy_pct"]
            else:
                continue
            xs.append(i + (j - len(labels) / 2) * width)
            ys.append(y)
            part.append(r["n"] < res["sets"][s]["n"])
            lo = min(lo, y)
        bars = ax.bar(xs, ys, width, color="0.6" if j == 0 else None)
        handles.append(Patch(facecolor=bars.patches[0].get_facecolor(), label=lab))  # unhatched in the legend
        for b, p in zip(bars, part):
            if p:  # read on the problems a partial run scored (--partial)
                b.set_hatch("//")
    ax.set_xticks(range(len(sets)), [f"{s} ({res['sets'][s]['n']})" for s in sets])
    ax.set_ylim(max(0.0, lo - 3.0), 100.0)
    ax.set_ylabel("success, paper's criterion (%)")
    ax.set_title("A second try where the first attempt's check passed no candidate\n"
                 "(hatched: on the problems a partial run scored)", fontsize=10)
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _parse_retry(value: str) -> tuple[str, pathlib.Path]:
    label, sep, path = value.partition("=")
    if not sep or not label or not path:
        raise argparse.ArgumentTypeError(f"--retry takes LABEL=FOLDER, got {value!r}")
    return label, pathlib.Path(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", type=pathlib.Path, required=True, help="the first attempt's folder holding <set>/")
    ap.add_argument("--retry", type=_parse_retry, action="append", required=True, metavar="LABEL=FOLDER",
                    help="a retry run's folder holding <set>/ (the reference's failures planned again); repeatable, "
                         "and a label repeated takes each set from the one of its folders that holds it")
    ap.add_argument("--partial", action="store_true",
                    help="read a retry folder that lacks some of the reference's failures (a whole-set run not yet "
                         "finished) on the reference problems it scored, instead of refusing it")
    ap.add_argument("--sets", default=",".join(paired_compare.SETS))
    ap.add_argument("--out", type=pathlib.Path, required=True)
    a = ap.parse_args(argv)
    folders: dict = {}
    for lab, path in a.retry:
        if path in folders.get(lab, []):
            ap.error(f"--retry {lab}={path} given twice")
        folders.setdefault(lab, []).append(path)
    res = {"ref": str(a.ref), "retries": {lab: list(map(str, fs)) for lab, fs in folders.items()},
           "partial": a.partial, **provenance(), "sets": {}}
    lines = ["# A second try where the planner failed", "",
             (f"Generated by `experiments/retry_success.py`. First attempt: `{a.ref}`. Where its final check passed "
              "no candidate, the problem was planned again by each retry run (a fresh key); the policy's success is "
              "the first attempt's successes plus the retry's on those failures (the paper's criterion). 'retried': "
              "the share of problems planned twice."), ""]
    for name in a.sets.split(","):
        if not (a.ref / name).is_dir():
            continue
        ref = paired_compare.records(a.ref / name)
        got = {}
        for lab, fs in folders.items():
            f = retry_folder(fs, name, lab)
            if f is not None:
                got[lab] = paired_compare.records(f)
        if not got:
            continue
        failed = paired_compare.planner_failures(ref)
        out = {"n": len(ref), "policies": {lab: policy(ref, r, a.partial) for lab, r in got.items()},
               "pairs": pair(got, failed)}
        res["sets"][name] = out
        lines += [f"## {name} ({len(ref)} problems, {len(failed)} planner failures in the first attempt)", "",
                  ("| retry | scene | n | first attempt % | with the retry % | failures retried | solved by the retry "
                   "| retried % of problems | retry median plan s |"),
                  "|---|---|---|---|---|---|---|---|---|"]
        for lab, rows in out["policies"].items():
            for scene, r in [("all", rows["all"])] + [(s, v) for s, v in rows.items() if s != "all"]:
                t = r["retry_median_plan_s"]
                lines.append(f"| {lab} | {scene} | {r['n']} | {r['ref_pct']:.1f} | {r['policy_pct']:.1f} | "
                             f"{r['retried']} | {r['retry_solved']} | {r['retried_pct']:.1f} | "
                             f"{'' if t is None else f'{t:.2f}'} |")
        if out["pairs"]:
            lines += ["", "| retry A | retry B | failures both planned | A solved % | B solved % | only A | only B | p |",
                      "|---|---|---|---|---|---|---|---|"]
            for c in out["pairs"]:
                lines.append(f"| {c['a']} | {c['b']} | {paired_compare.cells(c)}")
        lines.append("")
    if not res["sets"]:
        print("error: no set with both a reference and a retry folder", file=sys.stderr)
        return 2
    lines[4:4] = ["## All problems", "", *summary_lines(res), "",
                  ("Rows on fewer problems than the set (--partial) read a whole-set run not yet finished on the "
                   "problems it scored. Per scene type, and each pair of retries on the failures both planned:"), ""]
    a.out.mkdir(parents=True, exist_ok=True)
    figure(res, a.out / "retry.png")
    (a.out / "retry.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "retry.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
