"""Obstacles in their own frames against world boxes, as a figure: success against how much the start overlaps.

The problems are those of `experiments/overlap_subset.py`'s manifest (starts whose robot boxes overlap the world
AABBs of the obstacles by more than 10 litres); each is placed by that overlap (the manifest's world_litres) in
bins of equal counts (by rank). Two evaluation folders (FOLDER/<set>/ with evaluate's records) are compared on the
problems both scored, matched by digest, over the sets given: per bin the success of each (paper's criterion) with
its 95% Wilson interval and the discordant pairs, and the same over all. Writes OUT/obb_overlap.png,
OUT/obb_overlap.json and OUT/obb_overlap.md. With --rest, the problems both scored that are not in the manifest (a
start overlapping by at most its threshold: clear, or nearly) are one more group, left of the bins (session 28: does
the option lose anything where the start is clear?).

  python experiments/obb_overlap_figure.py --manifest data/testsets/v2_overlap10/manifest.json \
      --frames experiments/results/obb_overlap10_h100_s27/dynamic+rad%obb~w=0.008333 \
      --world experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333 \
      --out experiments/results/obb_overlap10_h100_s27
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import paired_compare  # records by digest, McNemar
import w_sweep_figure  # the Wilson interval

from socdiff_jax.provenance import provenance

CRITERION = "success_paper"


def binned(pairs: list[tuple[float, bool, bool]], bins: int) -> list[dict]:
    """pairs (overlap litres, frames solved, world solved) -> `bins` bins of equal counts (within one) by rank of the
    overlap, each with its litres [min, max], n, each one's successes and interval, the discordant pairs and McNemar's
    p."""
    if bins < 1 or len(pairs) < bins:
        raise ValueError(f"binned: {len(pairs)} problems cannot fill {bins} bins")
    ranked = sorted(pairs, key=lambda p: p[0])
    n = len(ranked)
    out = []
    for i in range(bins):
        part = ranked[i * n // bins:(i + 1) * n // bins]
        out.append({"litres": [part[0][0], part[-1][0]], **summary(part)})
    return out


def summary(pairs: list[tuple[float, bool, bool]]) -> dict:
    n = len(pairs)
    a = sum(p[1] for p in pairs)
    b = sum(p[2] for p in pairs)
    only_a = sum(p[1] and not p[2] for p in pairs)
    only_b = sum(p[2] and not p[1] for p in pairs)
    return {"n": n, "frames": a, "world": b, "frames_ci": list(w_sweep_figure.wilson(a, n)) if n else None,
            "world_ci": list(w_sweep_figure.wilson(b, n)) if n else None, "only_frames": only_a,
            "only_world": only_b, "mcnemar_p": paired_compare.mcnemar_p(only_a, only_b)}


Pair = tuple[float, bool, bool]


def collect(manifest: dict, frames: pathlib.Path, world: pathlib.Path, sets: list[str]) -> tuple[list[Pair], list[Pair]]:
    """Over `sets`, from one read of each folder: (world litres, frames solved, world solved) of every manifest
    problem both folders scored, and (nan, frames solved, world solved) of every problem both scored that the
    manifest does not list (--rest)."""
    listed, rest = [], []
    for s in sets:
        rows = manifest["sets"][s]["rows"]
        ra = paired_compare.records(frames / s) if (frames / s).is_dir() else {}
        rb = paired_compare.records(world / s) if (world / s).is_dir() else {}
        for row in rows:
            d = row["digest"]
            if d in ra and d in rb:
                listed.append((float(row["world_litres"]), bool(ra[d][CRITERION]), bool(rb[d][CRITERION])))
        in_manifest = {row["digest"] for row in rows}
        rest += [(float("nan"), bool(ra[d][CRITERION]), bool(rb[d][CRITERION]))
                 for d in sorted(ra) if d in rb and d not in in_manifest]
    return listed, rest


def _groups(result: dict) -> list[tuple[str, dict]]:
    """(label, counts) of the rest (if measured) and of each bin, left to right."""
    rest = result.get("rest")
    out = [(f"<= {result['above_litres']:g} (rest)", rest)] if rest else []
    return out + [(f"{b['litres'][0]:.0f}-{b['litres'][1]:.0f}", b) for b in result["bins"]]


def plot(result: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _groups(result)
    bins = [b for _, b in groups]
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    xs = list(range(len(bins)))
    for off, key, label, colour in ((-0.12, "world", "world AABBs (EDMP's, the default)", "tab:gray"),
                                    (0.12, "frames", "obstacles in their own frames (%obb)", "tab:blue")):
        ys = [100.0 * b[key] / b["n"] if b["n"] else float("nan") for b in bins]
        lo = [y - b[f"{key}_ci"][0] if b["n"] else 0 for y, b in zip(ys, bins)]  # the interval is in percent
        hi = [b[f"{key}_ci"][1] - y if b["n"] else 0 for y, b in zip(ys, bins)]
        ax.errorbar([x + off for x in xs], ys, yerr=[lo, hi], fmt="o", capsize=3, color=colour, label=label)
    for x, b in zip(xs, bins):
        ax.annotate(f"n={b['n']}\n+{b['only_frames']} / -{b['only_world']}", (x, 2), ha="center", fontsize=8)
    ax.set_xticks(xs, [label for label, _ in groups])
    ax.set_xlabel("overlap of the start's robot boxes with the world AABBs (litres)")
    ax.set_ylabel("success, paper's criterion (%)")
    ax.set_ylim(0, 105)
    a = result["all"]
    ax.set_title(f"Starts inside the world boxes, {result['set']}: {100 * a['frames'] / a['n']:.1f} vs "
                 f"{100 * a['world'] / a['n']:.1f}% on {a['n']} paired problems (p = {a['mcnemar_p']:.2g})"
                 + (f"\nthe rest: {_pct(result['rest'], 'frames')} vs {_pct(result['rest'], 'world')}% on "
                    f"{result['rest']['n']} (p = {result['rest']['mcnemar_p']:.2g})" if result.get("rest") else ""),
                 fontsize=9)
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 0.13), fontsize=8)  # above the per-bin counts
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _pct(b: dict, key: str) -> str:
    return f"{100.0 * b[key] / b['n']:.1f}" if b["n"] else "-"


def markdown(result: dict) -> str:
    head = (f"Generated by `experiments/obb_overlap_figure.py` ({result['date']}, commit "
            f"{result['commit']}): `{result['frames']}` against `{result['world']}`, on the problems "
            "both scored (by digest). Success by the paper's criterion; only frames / only world: solved by that one "
            "alone; p: exact McNemar.")
    lines = [f"# Obstacle frames against world boxes by start overlap ({result['set']})", "", head, "",
             "| overlap (litres) | n | frames % | world % | only frames | only world | p |", "|---|---|---|---|---|---|---|"]
    above, has_rest = result["above_litres"], "rest" in result
    rows = [(f"<= {above:g} (the rest)", result["rest"])] if has_rest else []
    rows += [(f"{b['litres'][0]:.1f}-{b['litres'][1]:.1f}", b) for b in result["bins"]]
    rows.append((f"all over {above:g}" if has_rest else "all", result["all"]))
    for what, b in rows:
        lines.append(f"| {what} | {b['n']} | {_pct(b, 'frames')} | {_pct(b, 'world')} | {b['only_frames']} | "
                     f"{b['only_world']} | {b['mcnemar_p']:.3g} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--manifest", type=pathlib.Path, required=True, help="overlap_subset.py's manifest.json")
    ap.add_argument("--frames", type=pathlib.Path, required=True, help="the oriented costs' folder of <set>/")
    ap.add_argument("--world", type=pathlib.Path, required=True, help="the world boxes' (default's) folder of <set>/")
    ap.add_argument("--sets", default="global,both,hybrid")
    ap.add_argument("--bins", type=int, default=4)
    ap.add_argument("--out", type=pathlib.Path, required=True)
    ap.add_argument("--rest", action="store_true",
                    help="also the problems both scored that the manifest does not list (whole-set folders)")
    a = ap.parse_args(argv)
    manifest = json.loads(a.manifest.read_text())
    sets = [s for s in a.sets.split(",") if s]
    missing = [s for s in sets if s not in manifest.get("sets", {})]
    if missing:
        ap.error(f"--sets: {missing} not in {a.manifest}")
    pairs, rest = collect(manifest, a.frames, a.world, sets)
    if not pairs:
        raise SystemExit(f"error: {a.frames} and {a.world} share no problem of {a.manifest}")
    if len(pairs) < a.bins:
        raise SystemExit(f"error: {len(pairs)} paired problems cannot fill --bins {a.bins}")
    # the figure scripts' layout (w_sweep_figure, start_step_figure): "set" and provenance at the top, which
    # report.py's _figure_section reads
    result = {"set": "/".join(sets), "criterion": CRITERION, **provenance(), "manifest": str(a.manifest),
              "frames": str(a.frames), "world": str(a.world), "above_litres": float(manifest.get("above_litres", 10.0)),
              "bins": binned(pairs, a.bins), "all": summary(pairs)}
    if a.rest:
        if not rest:
            raise SystemExit(f"error: --rest: {a.frames} and {a.world} share no problem outside {a.manifest}")
        result["rest"] = summary(rest)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "obb_overlap.json").write_text(json.dumps(result, indent=1) + "\n")
    (a.out / "obb_overlap.md").write_text(markdown(result))
    plot(result, a.out / "obb_overlap.png")
    print(markdown(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
