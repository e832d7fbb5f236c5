"""Chain time of an evaluation grouped by each scene's obstacle bucket (what per-scene buckets buy).

An evaluation planned with `OBSTACLE_BUCKET=16` runs each scene's costs at its own bucket (its primitives
rounded up to a multiple of 16: 16, 32 or 48 slots). Its records keep the chain's time but not the bucket,
so this script reads the problems back from the test set, groups the records by bucket and reports the
median chain (records flagged compiling left out) per bucket and set. It also gives the mean chain of the
mix against the largest bucket's mean chain (what every plan would cost padded to that bucket: the chain's
shape, not the scene, sets its time): the padding saved, within one run.

Usage: python experiments/chain_by_bucket.py FOLDER [--sets hybrid,global,both] [--testsets DIR]
       [--multiple 16] [--json OUT]      (FOLDER holds <set>/ evaluation folders)
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

sys.path.insert(0, str(ROOT / "experiments"))
from failure_anatomy import (  # (the sets' folders and test-set files, checked)
    set_arguments,
    set_paths,
)

from socdiff_jax import evaluate as ev
from socdiff_jax.costs import bucket_size
from socdiff_jax.provenance import provenance


def buckets_of(set_file, multiple: int) -> dict[int, int]:
    """Test-set row -> obstacle bucket of its scene."""
    return {p.extra["testset_row"]: bucket_size(p.num_cuboids + p.num_cylinders, multiple)
            for p in ev.load_testset(set_file)}


def group(records: list[dict], buckets: dict[int, int]) -> dict[int, list[float]]:
    """Bucket -> chain seconds of the records that did not compile and have a chain time."""
    out: dict[int, list[float]] = {}
    for r in records:
        t = (r.get("timings") or {}).get("chain")
        if r.get("compiled") or t is None or r.get("error"):
            continue
        if r["index"] not in buckets:
            raise ValueError(f"record index {r['index']} is not a row of the test set")
        out.setdefault(buckets[r["index"]], []).append(float(t))
    return out


def summarise(groups: dict[int, list[float]]) -> dict:
    """Per bucket n / median / mean; the mix's mean chain against the top bucket's mean (padding_ratio)."""
    rows = {str(b): {"n": len(v), "median_s": float(np.median(v)), "mean_s": float(np.mean(v))}
            for b, v in sorted(groups.items())}
    if not groups:
        return {"buckets": rows}
    allv = np.concatenate([np.asarray(v) for v in groups.values()])
    top = max(groups)
    padded = float(np.mean(groups[top]))
    return {"buckets": rows, "n": int(allv.size), "mix_mean_s": float(allv.mean()), "top_bucket": top,
            "all_at_top_mean_s": padded, "padding_ratio": padded / float(allv.mean())}


def main(argv=None) -> int:
    ap = set_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--multiple", type=int, default=16)
    ap.add_argument("--json", type=pathlib.Path, default=None)
    a = ap.parse_args(argv)
    if a.multiple <= 0:
        ap.error("--multiple must be positive")
    per_set, pooled = {}, {}
    for s, d, set_file in set_paths(ap, a.folder, a.sets, a.testsets):
        g = group(ev.read_results(d), buckets_of(set_file, a.multiple))
        per_set[s] = summarise(g)
        for b, v in g.items():
            pooled.setdefault(b, []).extend(v)
        rows = per_set[s]["buckets"]
        print(f"{s}: " + ", ".join(f"{b} slots {r['median_s']:.2f} s (n = {r['n']})" for b, r in rows.items()))
    tot = summarise(pooled)
    print("all: " + ", ".join(f"{b} slots {r['median_s']:.2f} s (n = {r['n']})" for b, r in tot["buckets"].items()))
    if "mix_mean_s" in tot:
        print(f"mix mean chain {tot['mix_mean_s']:.2f} s; all at {tot['top_bucket']} slots "
              f"{tot['all_at_top_mean_s']:.2f} s ({tot['padding_ratio']:.2f}x)")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        cards = sorted({json.loads((a.folder / s / "summary.json").read_text()).get("card", "?")
                        for s in per_set if (a.folder / s / "summary.json").is_file()})
        out = {**provenance(), "timed_on": cards, "folder": str(a.folder), "multiple": a.multiple, "sets": per_set, "all": tot,
               "command": "python experiments/chain_by_bucket.py " + " ".join(argv if argv is not None else sys.argv[1:])}
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
