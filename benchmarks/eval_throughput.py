"""Problems per second with one evaluation process against n sharing the GPU (#10), from the records themselves.

`benchmarks/device/s5_call_b.sh` with `WORKERS=n` runs n evaluation processes on one GPU and one folder
(`evaluate(worker=(i, n))`); each record says `"worker": [i, n]` (absent for a lone process). This script
groups one folder's records by n and, for each group, reports:

- the mean time of each timed part (ik, chain, check, total) of the plans that did not compile: with n > 1 that is
  what one plan took beside n - 1 others, i.e. a latency under contention, not a lone plan's latency;
- the steady throughput n / mean(total) problems per second (n plans always in flight, compiles left out);
- the busy throughput: records of the group (compiles included) over the longest worker's summed plan time;
- the ratio of each throughput to the lone process's (n = 1), when the folder holds both.

Usage:
  python benchmarks/eval_throughput.py FOLDER [FOLDER ...] --label "..." --out benchmarks/results/NAME.json
(each FOLDER an evaluation folder with run.json, e.g. ROOT/<variant>/both)
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import subprocess
import sys

import numpy as np

PARTS = ("ik", "chain", "check", "total")


def group_stats(records: list[dict]) -> dict[int, dict]:
    """Per worker count n: the records' part means, steady and busy throughput (problems per second)."""
    groups: dict[int, list[dict]] = {}
    for r in records:
        if r.get("timings"):
            groups.setdefault(int((r.get("worker") or [0, 1])[1]), []).append(r)
    out = {}
    for n, rs in sorted(groups.items()):
        warm = [r for r in rs if not r.get("compiled")]
        if not warm:
            continue
        means = {p: float(np.mean([r["timings"][p] for r in warm])) for p in PARTS}
        per_worker: dict[int, float] = {}
        for r in rs:
            w = int((r.get("worker") or [0, 1])[0])
            per_worker[w] = per_worker.get(w, 0.0) + float(r["timings"]["total"])
        out[n] = {"records": len(rs), "compiled": len(rs) - len(warm), "workers_seen": len(per_worker),
                  "mean_s": means, "median_total_s": float(np.median([r["timings"]["total"] for r in warm])),
                  "steady_problems_per_s": n / means["total"],
                  "busy_problems_per_s": len(rs) / max(per_worker.values())}
    if 1 in out:
        for n, g in out.items():
            g["steady_ratio_to_1"] = g["steady_problems_per_s"] / out[1]["steady_problems_per_s"]
            g["busy_ratio_to_1"] = g["busy_problems_per_s"] / out[1]["busy_problems_per_s"]
            g["chain_ratio_to_1"] = g["mean_s"]["chain"] / out[1]["mean_s"]["chain"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=pathlib.Path)
    ap.add_argument("--label", default="")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args(argv)

    from socdiff_jax import evaluate as ev

    result = {"label": args.label, "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              "script_commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], check=False,
                                              capture_output=True, text=True).stdout.strip(), "folders": {}}
    for f in args.folders:
        if not (f / "run.json").exists():
            raise SystemExit(f"{f}: not an evaluation folder (no run.json)")
        run = json.loads((f / "run.json").read_text())
        stats = group_stats(ev.read_results(f))
        if not stats:
            raise SystemExit(f"{f}: no timed records")
        result["folders"][str(f)] = {"meta": run.get("meta", {}),
                                     "calls": [{k: c.get(k) for k in ("date", "card", "commit")}
                                               for c in run.get("calls", [])],
                                     "by_workers": {str(n): g for n, g in stats.items()}}
        for n, g in stats.items():
            ratio = f", {g['steady_ratio_to_1']:.2f}x steady / {g['busy_ratio_to_1']:.2f}x busy" \
                if "steady_ratio_to_1" in g else ""
            print(f"{f} n={n}: {g['records']} plans, mean total {g['mean_s']['total']:.3f} s "
                  f"(chain {g['mean_s']['chain']:.3f}), {g['steady_problems_per_s']:.2f} problems/s steady, "
                  f"{g['busy_problems_per_s']:.2f} busy{ratio}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
