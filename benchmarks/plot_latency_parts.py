"""One plan's seconds by part (IK, chain, check) for each latency variant of a bench_plan.py result, as a bar chart.

Usage: python benchmarks/plot_latency_parts.py benchmarks/results/plan_h200_s30_steps_latency_20261224.json
    [--out benchmarks/results/latency_parts_h200_s30.png] [--goal-ms 50]

Each bar is a latency entry (its chain steps, bucket and IK device named under it), stacked from the medians of
the warm plans (median IK + median chain + median check; the total's own median is printed above the bar), with
the 50 ms goal of #10 drawn across. The card, date and commit of the run are in the title.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys


def bars(result: dict) -> list[dict]:
    """One dict per latency entry: label, ik, chain, check, total (seconds, medians of the warm plans)."""
    out = []
    for lat in result.get("latency", []):
        steps = lat.get("chain_steps", 256)
        label = f"{steps} steps"
        if lat.get("ik_device", "default") != "default":
            label += f"\nIK on {lat['ik_device']}"
        out.append({"label": label, "ik": lat["median_ik_s"], "chain": lat["median_chain_s"],
                    "check": lat["median_check_s"], "total": lat["median_total_s"]})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("result", type=pathlib.Path)
    ap.add_argument("--out", type=pathlib.Path, default=None)
    ap.add_argument("--goal-ms", type=float, default=50.0)
    a = ap.parse_args(argv)
    d = json.loads(a.result.read_text())
    rows = bars(d)
    if not rows:
        raise SystemExit(f"{a.result}: no latency section")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 + 1.3 * len(rows), 3.6))
    x = range(len(rows))
    bottom = [0.0] * len(rows)
    for part, colour in (("ik", "#8da0cb"), ("chain", "#fc8d62"), ("check", "#66c2a5")):
        ms = [1e3 * r[part] for r in rows]
        ax.bar(x, ms, bottom=bottom, color=colour, label=part, width=0.6)
        bottom = [b + m for b, m in zip(bottom, ms)]
    for i, r in enumerate(rows):
        ax.text(i, bottom[i] * 1.02, f"{1e3 * r['total']:.0f} ms", ha="center", va="bottom", fontsize=8)
    ax.axhline(a.goal_ms, color="k", ls="--", lw=0.8)
    ax.text(len(rows) - 0.5, a.goal_ms, f" goal {a.goal_ms:.0f} ms", va="bottom", ha="right", fontsize=8)
    ax.set_xticks(list(x), [r["label"] for r in rows], fontsize=8)
    ax.set_ylabel("ms (median of warm plans)")
    ax.set_ylim(0, max(bottom) * 1.15)
    k = d.get("k", "?")
    ax.set_title(f"one plan, K = {k}: {d.get('card', '?')}, {str(d.get('date', '?'))[:10]}, {d.get('commit', '?')}",
                 fontsize=8)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    out = a.out or a.result.with_suffix(".png")
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
