"""Figure 1 of the paper with our data: distribution of the chosen guidance start step per scene type.

Reads the per-problem records of an evaluation (results_*.jsonl of one or more sets) and writes a
histogram per scene type. Usage:
  python experiments/figure1_start_steps.py experiments/results/eval_h100_20261213 --set both --out PNG
"""
from __future__ import annotations

import argparse
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def start_steps(eval_dir: pathlib.Path, sets) -> dict:
    """{scene type: [start step, ...]} over the records of the given sets."""
    from socdiff_jax import evaluate as ev

    out: dict = {}
    for s in sets:
        for r in ev.read_results(eval_dir / s):
            if r.get("error") is None and r.get("start_step") is not None:
                out.setdefault(r["scene_type"], []).append(int(r["start_step"]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_dir")
    ap.add_argument("--set", action="append", default=None, help="set name(s) (default: both)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    eval_dir = pathlib.Path(args.eval_dir)
    sets = args.set or ["both"]
    steps = start_steps(eval_dir, sets)
    meta = json.loads((eval_dir / sets[0] / "summary.json").read_text())
    fig, ax = plt.subplots(figsize=(6, 3.4))
    bins = np.arange(0, 258, 4)
    # start 0 = guidance never started (a gated detector whose U~ never reached its floor): counted, not drawn
    for scene, v in sorted(steps.items()):
        started = [s for s in v if s > 0]
        if started:
            ax.hist(started, bins=bins, density=True, alpha=0.55,
                    label=f"{scene} (n={len(v)}, never started {len(v) - len(started)})")
    lo = min((s for v in steps.values() for s in v if s > 0), default=150)
    ax.set_xlim(min(150, max(0, lo - 4)), 257)
    ax.set_xlabel("guidance start step t (T = 256; guidance runs at t <= start)")
    ax.set_ylabel("density (of problems that started)")
    variant = meta.get("meta", {}).get("variant") or "dynamic"
    ax.set_title(f"{variant} start, sets {'+'.join(sets)}; {meta['card']}", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    summary = {k: {"n": len(v), "never_started": sum(s == 0 for s in v), "mean": float(np.mean(v)),
                   "min": int(min(v)), "max": int(max(v))} for k, v in steps.items()}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
