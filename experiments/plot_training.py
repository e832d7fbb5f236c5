"""Loss curve of a training run (metrics.jsonl) as a PNG.

Usage: python experiments/plot_training.py RUN_DIR [RUN_DIR ...] --out PNG
"""
from __future__ import annotations

import argparse
import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run folders holding metrics.jsonl (and config.json)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for run in args.runs:
        run = pathlib.Path(run)
        recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
        label = run.name
        cfg_path = run / "config.json"
        if cfg_path.is_file():
            cfg = json.loads(cfg_path.read_text())
            tr = cfg.get("train", cfg)
            label = f"{run.name}: {tr.get('optimizer', '?')} lr {tr.get('lr', '?')}, batch {tr.get('batch', '?')}"
        ax.plot([r["step"] for r in recs], [r["loss"] for r in recs], label=label)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("epsilon MSE (interior waypoints)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
