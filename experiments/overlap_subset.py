"""The problems whose start the obstacle boxes already overlap: a test set of them, for planner variants aimed there.

Session 25 (`experiments/start_overlap.py --all-starts`) found the default planner's failures gathered where the
robot's link boxes overlap the obstacles' world AABBs at the start by more than 10 litres (367 v2 problems, all
dresser scenes; 73.6% solved against 99.6% with no overlap). This script writes those problems, per set, as
problem-set files (`scene.io.save_problem_set`, pose goals as in the test sets) that `evaluate` and
`benchmarks/device/eval_sets.py` read like the test sets (TS_VERSION=<DIR's name under data/testsets>), and a
manifest with each problem's index in its source set, its digest (the same as the source's: evaluation folders
pair by digest, so runs on the subset pair with the full sets' records) and its start overlap in world AABBs and in
the obstacles' own frames (CostConfig(obstacle_frame="oriented")).

Usage: python experiments/overlap_subset.py [--testsets data/testsets/v2] [--sets hybrid,global,both]
           [--above-litres 10] [--out data/testsets/v2_overlap10]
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
from failure_anatomy import start_overlaps  # the anatomy's measure, in either frame

LITRE = 1e-3  # m^3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--testsets", type=pathlib.Path, default=ROOT / "data" / "testsets" / "v2")
    ap.add_argument("--sets", default="hybrid,global,both")
    ap.add_argument("--above-litres", type=float, default=10.0)
    ap.add_argument("--out", type=pathlib.Path, default=ROOT / "data" / "testsets" / "v2_overlap10")
    a = ap.parse_args(argv)
    from socdiff_jax import evaluate as ev

    if a.above_litres < 0:
        ap.error("--above-litres must be >= 0")
    a.out.mkdir(parents=True, exist_ok=True)
    manifest = {"source": str(a.testsets), "above_litres": a.above_litres, "sets": {}}
    for name in a.sets.split(","):
        path = a.testsets / f"{name}.h5"
        if not path.is_file():
            ap.error(f"no test set {path}")
        problems = ev.load_problems(path)
        world = start_overlaps(problems)
        keep = np.flatnonzero(world > a.above_litres * LITRE)
        subset = [problems[i] for i in keep]
        oriented = start_overlaps(subset, "oriented")
        out = a.out / f"{name}.h5"
        try:
            digests = ev.save_problem_subset(subset, out)
        except ValueError as e:
            raise SystemExit(f"error: {e}") from None
        manifest["sets"][name] = {
            "problems": len(subset), "of": len(problems),
            "world_litres_median": float(np.median(world[keep]) / LITRE) if keep.size else None,
            "oriented_litres_median": float(np.median(oriented) / LITRE) if keep.size else None,
            "oriented_below_1_litre": int(np.sum(oriented < LITRE)),
            "rows": [{"index": int(i), "digest": d, "scene": s.scene_type, "world_litres": float(world[i] / LITRE),
                      "oriented_litres": float(o / LITRE)} for i, d, s, o in zip(keep, digests, subset, oriented)]}
        m = manifest["sets"][name]
        print(f"{name}: {m['problems']} of {m['of']} problems start above {a.above_litres:g} L (median "
              f"{m['world_litres_median']:.1f} L in world AABBs, {m['oriented_litres_median']:.2f} L in the obstacles' "
              f"frames; {m['oriented_below_1_litre']} below 1 L there) -> {out}", flush=True)
    (a.out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
