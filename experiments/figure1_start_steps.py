"""Figure 1 of the paper with our data: distribution of the chosen guidance start step per scene type.

Reads the per-problem records of an evaluation (results_*.jsonl of one or more sets) and writes a
histogram per scene type. Usage:
  python experiments/figure1_start_steps.py experiments/results/eval_h100_20261213 --set both --out PNG
  python experiments/figure1_start_steps.py DIR_A DIR_B --set hybrid --set global --set both --out PNG --json JSON
(one panel a set, each set from the first folder that holds it).
"""
from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _started(records: list[dict]) -> list[dict]:
    """The records that planned and name a start step."""
    return [r for r in records if r.get("error") is None and r.get("start_step") is not None]


def start_steps(records: list[dict]) -> dict:
    """{scene type: [start step, ...]} over one set's records (`evaluate.read_results`)."""
    out: dict = {}
    for r in _started(records):
        out.setdefault(r["scene_type"], []).append(int(r["start_step"]))
    return out


#: Start-step bins for the success table: steps [lo, hi) (T = 256; a start of t guides t of the 256 steps).
#: t = 227 alone: where the EMA's warm-up from U~_{T+1} = 0 flattens at gamma 0.9 (`GuidanceConfig`), the start
#: of every problem whose weights stay one-hot until then.
START_EDGES = (0, 227, 228, 240, 257)


def success_by_start(records: list[dict], edges=START_EDGES) -> dict:
    """{"[lo,hi)": {"n", "solved", "pct"}} of one set's records (paper's criterion) whose start step falls in each
    bin. The detector answers the problem, so this shows which problems it starts late or early, not a cause."""
    out = {f"[{lo},{hi})": [0, 0] for lo, hi in itertools.pairwise(edges)}
    for r in _started(records):
        k = int(np.searchsorted(edges, int(r["start_step"]), side="right")) - 1
        if 0 <= k < len(edges) - 1:
            b = out[f"[{edges[k]},{edges[k + 1]})"]
            b[0] += bool(r.get("success_paper"))
            b[1] += 1
    return {k: {"n": n, "solved": ok, "pct": 100.0 * ok / n if n else None} for k, (ok, n) in out.items()}


def _summary(v: list, std: bool = False) -> dict:
    out = {"n": len(v), "never_started": sum(s == 0 for s in v), "mean": float(np.mean(v)),
           "min": int(min(v)), "max": int(max(v))}
    return out | {"std": float(np.std(v))} if std else out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_dir", nargs="+",
                    help="evaluation folder(s) holding <set>/results_*.jsonl; each set is read from the first "
                         "folder that holds it (e.g. one variant's Hybrid and Global from one session, Both from another)")
    ap.add_argument("--set", action="append", default=None, help="set name(s) (default: both); one panel a set")
    ap.add_argument("--out", required=True)
    ap.add_argument("--json", default=None, help="also write the per-set and pooled summaries, the folders read and "
                                                  "the command here")
    args = ap.parse_args(argv)
    dirs = [pathlib.Path(d) for d in args.eval_dir]
    sets = args.set or ["both"]
    source = {}
    for s in sets:
        held = [d for d in dirs if (d / s / "summary.json").is_file()]
        if not held:
            raise SystemExit(f"no folder of {[str(d) for d in dirs]} holds {s}/summary.json")
        source[s] = held[0]
    from socdiff_jax import evaluate as ev

    records = {s: ev.read_results(source[s] / s) for s in sets}  # each set read once, for both tables
    per_set = {s: start_steps(records[s]) for s in sets}
    metas = {s: json.loads((source[s] / s / "summary.json").read_text()) for s in sets}
    fig, axes = plt.subplots(1, len(sets), figsize=(6 if len(sets) == 1 else 4.2 * len(sets), 3.4),
                             sharey=True, squeeze=False)
    bins = np.arange(0, 258, 4)
    lo = min((x for st in per_set.values() for v in st.values() for x in v if x > 0), default=150)
    for ax, s in zip(axes[0], sets):
        # start 0 = guidance never started (a gated detector whose U~ never reached its floor): counted, not drawn
        for scene, v in sorted(per_set[s].items()):
            started = [x for x in v if x > 0]
            if started:
                ax.hist(started, bins=bins, density=True, alpha=0.55,
                        label=f"{scene} (n={len(v)}, never started {len(v) - len(started)})")
        ax.set_xlim(min(150, max(0, lo - 4)), 257)
        meta = metas[s]
        variant = meta.get("meta", {}).get("variant") or "dynamic"
        title = f"{variant} start, set {s}; {meta['card']}" if len(sets) > 1 else \
            f"{variant} start, sets {'+'.join(sets)}; {meta['card']}"
        ax.set_title(title, fontsize=8)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("density (of problems that started)")
    xlabel = "guidance start step t (T = 256; guidance runs at t <= start)"
    if len(sets) == 1:
        axes[0][0].set_xlabel(xlabel)
    else:
        fig.supxlabel(xlabel, fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    pooled: dict = {}
    for st in per_set.values():
        for scene, v in st.items():
            pooled.setdefault(scene, []).extend(v)
    by_start = {s: success_by_start(records[s]) for s in sets}
    for s, d in by_start.items():
        print(f"{s} success by start step: " + ", ".join(f"{k} {v['pct']:.1f}% of {v['n']}" for k, v in d.items() if v["n"]))
    summary = {k: _summary(v) for k, v in pooled.items()}
    print(json.dumps(summary))  # last line: the pooled summary
    if args.json:
        doc = {"sets": {s: {"folder": str(source[s]), "card": metas[s].get("card"),
                            "variant": metas[s].get("meta", {}).get("variant"),
                            "by_scene_type": {k: _summary(v, std=True) for k, v in st.items()},
                            "all": _summary([x for v in st.values() for x in v], std=True),
                            "success_by_start_step": by_start[s]}
                        for s, st in per_set.items()},
               "pooled_by_scene_type": summary, "figure": str(args.out),
               "command": "python experiments/figure1_start_steps.py " + " ".join(sys.argv[1:] if argv is None else argv)}
        pathlib.Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
