"""Join trajectory files (float16 .npz or compact archives) into one compact archive to carry (#6).

Usage: python benchmarks/device/pack_pool.py OUT.npz IN.npz [IN.npz ...] [--step 1e-3]
The archive (`socdiff_jax.data.archive`) keeps the global and hybrid groups; `prep_data.py` on the
device reads it like the float16 files.
"""
import argparse
import json
import pathlib

import numpy as np

from socdiff_jax.data import archive


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("inputs", nargs="+")
    ap.add_argument("--step", type=float, default=1e-3)
    a = ap.parse_args(argv)
    groups = {"global_solutions": [], "hybrid_solutions": []}
    scene = {k: [] for k in groups}  # each trajectory's scene type, "unknown" where a source has none
    sources = {}
    for path in a.inputs:
        data = archive.load_trajectories(path)
        st = archive.load_labels(path).get("scene_type", {})
        sources[path] = {k: int(len(data.get(k, ()))) for k in groups}
        for k in groups:
            if k in data and len(data[k]):
                groups[k].append(np.asarray(data[k], np.float32))
                scene[k].append(np.asarray(st[k]) if k in st else np.full(len(data[k]), "unknown"))
    joined = {k: np.concatenate(v) for k, v in groups.items() if v}
    labels = {"scene_type": {k: np.concatenate(scene[k]) for k in joined}}
    mix = {k: dict(zip(*[x.tolist() for x in np.unique(v, return_counts=True)])) for k, v in labels["scene_type"].items()}
    out = archive.save(a.out, joined, step=a.step, labels=labels)
    back = archive.load(out)
    err = max(float(np.abs(back[k] - joined[k]).max()) for k in joined)
    print(json.dumps({"out": str(out), "bytes": out.stat().st_size, "counts": {k: len(v) for k, v in joined.items()},
                      "max_abs_error_rad": err, "scene_types": mix, "sources": sources}))
    pathlib.Path(str(out) + ".json").write_text(json.dumps({"counts": {k: len(v) for k, v in joined.items()},
                                                             "step": a.step, "max_abs_error_rad": err,
                                                             "scene_types": mix, "sources": sources}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
