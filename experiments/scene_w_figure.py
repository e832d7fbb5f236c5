"""Success by scene type against the guidance per noise level, each run paired with one reference (#9/#10, session 35).

Session 35 found the 32-step chain loses cubbies and wins dressers at the default's w, and matches the 256-step
default on every scene type at 4x w: the scenes want different amounts of guidance. This figure puts the runs of
several chains on one axis, the guidance applied per noise level relative to the reference's, RATIO = (w / w_ref) x
(T / S) for a chain of S steps over the model's T (a 32-step chain at the default's w: 1/8; at 4x: 1/2; unguided: 0).
Whether runs of different chain lengths line up on that axis is what the figure shows, not what it assumes.

Each --point LABEL RATIO FOLDER is paired with --ref LABEL FOLDER on the problems both scored (matched by digest), so
points differ in n; per scene type (the reference's records) each point gives both success rates, the difference in
points, an approximate 95% interval of the paired difference (Wald) and the discordant pairs with the exact McNemar
p. Writes OUT/scene_w.png, OUT/scene_w.json and OUT/scene_w.md.

  python experiments/scene_w_figure.py --set both \\
      --ref "256 steps, w = 0.1 / 12 (default)" "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \\
      --point "unguided" 0 experiments/results/ablate_h100_s18_v2_20261222/off \\
      --point "32 steps, w x4" 0.5 "experiments/results/steps_w_h100_s35_v2_20261224/dynamic+rad+steps:32~w=0.0333~gamma=0.4305~epsilon_rel=0.04" \\
      --out experiments/results/scene_w
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import shlex
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import paired_compare  # the same folder: records by digest, McNemar

from socdiff_jax.provenance import provenance

CRITERION = "success_paper"


def _rows(folder: str, set_name: str) -> dict:
    """{digest: record} of one run's set folder; ValueError if it holds none."""
    path = pathlib.Path(folder) / set_name
    recs = paired_compare.records(path)
    if not recs:
        raise ValueError(f"{path}: no scored records")
    return recs


def paired_by_scene(point: dict, ref: dict) -> dict:
    """{"all" and each scene type: {n, point_pct, ref_pct, diff_pp, diff_ci95_pp, only_point, only_ref, mcnemar_p}}
    on the digests both scored; the scene type is the reference record's."""
    common = sorted(set(point) & set(ref))
    groups: dict = {"all": common}
    for d in common:
        groups.setdefault(ref[d].get("scene_type") or "unknown", []).append(d)
    out = {}
    for name, ds in groups.items():
        n = len(ds)
        a = sum(bool(point[d][CRITERION]) and not ref[d][CRITERION] for d in ds)
        b = sum(bool(ref[d][CRITERION]) and not point[d][CRITERION] for d in ds)
        kp = sum(bool(point[d][CRITERION]) for d in ds)
        kr = sum(bool(ref[d][CRITERION]) for d in ds)
        diff = (a - b) / n if n else float("nan")
        half = 1.96 * math.sqrt(max(a + b - n * diff * diff, 0.0)) / n if n else float("nan")
        out[name] = {"n": n, "point_pct": 100.0 * kp / n if n else float("nan"),
                     "ref_pct": 100.0 * kr / n if n else float("nan"), "diff_pp": 100.0 * diff,
                     "diff_ci95_pp": [100.0 * (diff - half), 100.0 * (diff + half)],
                     "only_point": a, "only_ref": b, "mcnemar_p": paired_compare.mcnemar_p(a, b)}
    return out


def _x(ratio: float, zero_at: float) -> float:
    """Axis position: log2 of the ratio; 0 (unguided) one unit left of the smallest positive ratio."""
    return math.log2(ratio) if ratio > 0 else zero_at


def plot(doc: dict, path: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = doc["points"]
    pos = [p["ratio"] for p in points if p["ratio"] > 0] + [1.0]
    zero_at = math.log2(min(pos)) - 1
    scenes = sorted({s for p in points for s in p["by_scene"] if s != "all"}) + ["all"]
    fig, ax = plt.subplots(figsize=(9.0, 4.8), dpi=120)
    ax.axhline(0.0, color="0.3", linewidth=1)
    ax.plot([0.0], [0.0], marker="*", color="0.3", markersize=11, linestyle="none",
            label=f"reference: {doc['ref']['label']}")
    for i, s in enumerate(scenes):
        pts = sorted((p for p in points if s in p["by_scene"]), key=lambda p: p["ratio"])
        xs = [_x(p["ratio"], zero_at) + 0.04 * (i - len(scenes) / 2) for p in pts]
        e = [p["by_scene"][s] for p in pts]
        ys = [g["diff_pp"] for g in e]
        err = [[g["diff_pp"] - g["diff_ci95_pp"][0] for g in e], [g["diff_ci95_pp"][1] - g["diff_pp"] for g in e]]
        style = {"color": "k", "linewidth": 2.2} if s == "all" else {"color": f"C{i}"}
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=2, label=s.replace("_", " "), **style)
    ticks = sorted({_x(p["ratio"], zero_at) for p in points} | {0.0})
    ax.set_xticks(ticks)
    ax.set_xticklabels(["0" if t == zero_at else f"{2 ** t:g}" for t in ticks])
    runs = [f"1: {doc['ref']['label']} (reference)"] + [f"{p['ratio']:g}: {p['label']}" for p in points]
    ax.text(1.02, 0.0, "runs (ratio: run)\n" + "\n".join(runs), transform=ax.transAxes, fontsize=6.5, va="bottom")
    ax.set_xlabel("guidance per noise level relative to the reference, (w / w_ref) x (T / S): log2 axis, 0 unguided",
                  fontsize=8)
    ax.set_ylabel("success minus the reference's, same problems (points)", fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def markdown(doc: dict) -> str:
    lines = [f"# Success by scene type against the guidance per noise level ({doc['set']})", "",
             ("Generated by `experiments/scene_w_figure.py`: each run paired with the reference "
              f"({doc['ref']['label']}, `{doc['ref']['folder']}`) on the problems both scored (matched by digest), "
              "the scene type the reference record's; ratio = (w / w_ref) x (T / S); diff = run minus reference in "
              "points with an approximate 95% interval (Wald, paired); 'a / b': solved by the run alone / by the "
              "reference alone, exact McNemar p."), ""]
    scenes = sorted({s for p in doc["points"] for s in p["by_scene"] if s != "all"})
    lines += ["| run | ratio | " + " | ".join(["all", *[s.replace("_", " ") for s in scenes]]) + " |",
              "|---|---|" + "---|" * (len(scenes) + 1)]
    for p in doc["points"]:
        cells = []
        for s in ["all", *scenes]:
            g = p["by_scene"].get(s)
            cells.append("-" if g is None else (
                f"{g['point_pct']:.1f} vs {g['ref_pct']:.1f} ({g['diff_pp']:+.1f}; {g['only_point']} / {g['only_ref']}, "
                f"p {g['mcnemar_p']:.2g}; n {g['n']})"))
        lines.append(f"| {p['label']} | {p['ratio']:g} | " + " | ".join(cells) + " |")
    lines += ["", "Folders:", ""] + [f"- {p['label']}: `{p['folder']}`" for p in doc["points"]] + [""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--point", nargs=3, action="append", default=[], metavar=("LABEL", "RATIO", "FOLDER"))
    ap.add_argument("--ref", nargs=2, required=True, metavar=("LABEL", "FOLDER"))
    ap.add_argument("--set", default="both")
    ap.add_argument("--title", default=None, help="default: 'v2 <Set>: where each scene type wants its guidance'")
    ap.add_argument("--out", required=True, type=pathlib.Path)
    a = ap.parse_args(argv)
    if not a.point:
        ap.error("at least one --point LABEL RATIO FOLDER")
    try:
        ratios = [float(r) for _, r, _ in a.point]
    except ValueError as exc:
        ap.error(f"--point: RATIO must be a number ({exc})")
    if any(not (math.isfinite(r) and r >= 0) for r in ratios):
        ap.error("--point: RATIO must be finite and >= 0 (0: unguided)")
    try:
        ref = _rows(a.ref[1], a.set)
        points = []
        for (label, _, folder), ratio in zip(a.point, ratios):
            by_scene = paired_by_scene(_rows(folder, a.set), ref)
            if by_scene["all"]["n"] == 0:
                raise ValueError(f"{folder}/{a.set}: no problem in common with the reference {a.ref[1]}")
            points.append({"label": label, "ratio": ratio, "folder": folder, "by_scene": by_scene})
    except ValueError as exc:
        print(f"scene_w_figure: {exc}", file=sys.stderr)
        return 2
    points.sort(key=lambda p: p["ratio"])
    command = shlex.join(["python", "experiments/scene_w_figure.py", *(sys.argv[1:] if argv is None else argv)])
    doc = {"set": a.set, "criterion": CRITERION, **provenance(), "command": command,
           "ref": {"label": a.ref[0], "folder": a.ref[1]}, "points": points}
    a.out.mkdir(parents=True, exist_ok=True)
    plot(doc, a.out / "scene_w.png", a.title or f"v2 {a.set.capitalize()}: where each scene type wants its guidance")
    (a.out / "scene_w.md").write_text(markdown(doc))
    (a.out / "scene_w.json").write_text(json.dumps(doc, indent=1))
    print(f"wrote {a.out / 'scene_w.png'}, {a.out / 'scene_w.md'}, {a.out / 'scene_w.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
