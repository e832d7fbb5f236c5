"""Replay the dynamic-start detector with other gamma / epsilon on recorded U_t curves (#8).

The detector reads only U_t for t = T down to the step it fires at, and before that step the chain
is unguided. So for every recorded problem, any detector that fires at or before the recorded start
(t_replay >= t_recorded) can be replayed exactly on the recording; one that would fire later needs a
rerun (it is counted, not guessed). The replay also tells which starts were set by the EMA's warm-up
alone: where U_t stayed at 1 (one sample carries all the softmax weight) up to the start, the start is
the same for every such problem (t = 227 at gamma 0.9, epsilon 5e-3 relative) and says nothing of it.

Inputs: evaluation folders (records with `u_prefix`, written by `socdiff evaluate` since session 4)
and `bench_plan.py` results (latency rows with `u_curve` and `start_step`).

  python experiments/detector_replay.py --eval experiments/results/eval_X --bench benchmarks/results/plan_Y.json \
      --out experiments/results/detector_replay
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance as G
from socdiff_jax.provenance import cited, provenance

T = 256
GAMMAS = (0.5, 0.8, 0.9, 0.95)
EPS_REL = (1e-3, 2e-3, 5e-3, 1e-2, 2e-2)
#: U within this of 1 counts as one-hot weights (U = 1 / sum w^2 is 1 exactly when one weight is 1).
FLAT_TOL = ev.WARMUP_TOL


def curves_from_eval(root: pathlib.Path) -> list[dict]:
    """{source, set, scene_type, start, u (t = T ...)} of every record with a U prefix."""
    out = []
    folders = {p.parent for p in root.rglob("results_[0-9]*.jsonl")} | {p.parent for p in root.rglob(ev.PACKED_NAME)}
    for folder in sorted(folders):
        source = cited(folder, ROOT)
        for r in ev.read_results(folder):  # evaluate's own reader: by problem index, unreadable chunks skipped
            if r.get("u_prefix") and r.get("start_step") is not None:
                out.append({"source": source, "set": folder.name, "scene_type": r["scene_type"],
                            "start": int(r["start_step"]), "u": np.asarray(r["u_prefix"], np.float64)})
    return out


def curves_from_bench(path: pathlib.Path) -> list[dict]:
    d = json.loads(path.read_text())
    out = []
    for lat in d.get("latency", []):
        for row in lat.get("rows", []):
            if "u_curve" in row and row.get("start_step") is not None:
                s = int(row["start_step"])
                out.append({"source": path.name, "set": "bench", "scene_type": str(row.get("scene")),
                            "start": s, "u": np.asarray(ev.u_prefix_of(row["u_curve"], s), np.float64)})
    return out


def replay(curves: list[dict], base: G.GuidanceConfig) -> dict:
    """The default detector's agreement, the flat (warm-up) share and the (gamma, eps) grid."""
    agree = sum(G.replay_start(c["u"], base, T) == c["start"] for c in curves)
    flat = [c for c in curves if ev.start_is_warmup(c["u"], c["start"])]
    by_scene: dict = {}
    for c in curves:
        s = by_scene.setdefault(c["scene_type"], {"n": 0, "flat": 0, "starts": []})
        s["n"] += 1
        s["starts"].append(c["start"])
    for c in flat:
        by_scene[c["scene_type"]]["flat"] += 1
    grid = []
    for g in GAMMAS:
        for e in EPS_REL:
            cfg = base.replace(gamma=g, epsilon_rel=e)
            starts, later = [], 0
            for c in curves:
                t = G.replay_start(c["u"], cfg, T)
                if t >= c["start"] > 0:
                    starts.append(t)
                else:
                    later += 1  # fires after the recorded start, where the recording was guided
            flat_start = G.replay_start(np.ones(T), cfg, T)
            grid.append({"gamma": g, "epsilon_rel": e, "replayed": len(starts), "needs_rerun": later,
                         "mean_start": float(np.mean(starts)) if starts else None,
                         "start_if_U_is_flat": flat_start})
    return {
        "n": len(curves),
        "default": {"gamma": base.gamma, "epsilon_rel": base.epsilon_rel, "epsilon_scale": base.epsilon_scale,
                    "replay_equals_recorded": agree},
        "flat_until_start": len(flat),
        "flat_starts": sorted({c["start"] for c in flat}),
        "by_scene_type": {k: {"n": v["n"], "flat_until_start": v["flat"],
                              "mean_start": float(np.mean(v["starts"]))} for k, v in sorted(by_scene.items())},
        "grid": grid,
    }


def markdown(res: dict, sources: list[str]) -> str:
    d = res["default"]
    lines = [
        "# Detector replay on recorded U_t curves", "",
        f"Sources: {', '.join(f'`{s}`' for s in sources)}. Curves: {res['n']}.", "",
        f"The default detector (gamma {d['gamma']}, epsilon {d['epsilon_rel']} x U~ ({d['epsilon_scale']})) replayed on "
        f"the curves gives the recorded start on {d['replay_equals_recorded']} of {res['n']}.", "",
        f"U_t stayed at 1 (within {FLAT_TOL}) from t = T down to the start on {res['flat_until_start']} of {res['n']} "
        f"problems (starts {res['flat_starts']}): there the start is the EMA's warm-up, not a uniformity peak.", "",
        "| scene type | n | U flat until start | mean start |", "|---|---|---|---|",
    ]
    for k, v in res["by_scene_type"].items():
        lines.append(f"| {k} | {v['n']} | {v['flat_until_start']} | {v['mean_start']:.1f} |")
    lines += ["", "Other detectors, replayed where they fire at or before the recorded start "
              "(later ones need a rerun: the recording is guided past its start):", "",
              "| gamma | epsilon (x U~) | replayed | needs rerun | mean start (replayed) | start when U is flat |",
              "|---|---|---|---|---|---|"]
    for r in res["grid"]:
        ms = "-" if r["mean_start"] is None else f"{r['mean_start']:.1f}"
        lines.append(f"| {r['gamma']} | {r['epsilon_rel']:g} | {r['replayed']} | {r['needs_rerun']} | {ms} | "
                     f"{r['start_if_U_is_flat']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", action="append", default=[], help="evaluation folder (records with u_prefix)")
    ap.add_argument("--bench", action="append", default=[], help="bench_plan.py result with latency rows")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    curves, sources = [], []
    for e in args.eval:
        got = curves_from_eval(pathlib.Path(e))
        curves += got
        sources.append(e)
        if not got:
            print(f"note: {e} has no records with u_prefix (evaluations before session 4 did not keep them)")
    for b in args.bench:
        curves += curves_from_bench(pathlib.Path(b))
        sources.append(b)
    if not curves:
        print("error: no U_t curves in the inputs", file=sys.stderr)
        return 3
    res = replay(curves, G.GuidanceConfig())
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "replay.json").write_text(json.dumps({**provenance(), "sources": sources, **res}, indent=1))
    (out / "replay.md").write_text(markdown(res, sources))
    print(markdown(res, sources))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
