"""Success against the guidance scale w, on the problems every run of one K scored (a figure and its table).

Each --point K W FOLDER is an evaluation folder (FOLDER/<set>/ with evaluate's records) of the sum of costs at
scale W; each --ref K LABEL FOLDER a reference drawn as a horizontal line at that K (e.g. the unguided chain, EDMP's
ensemble). For each K the problems are those every folder of that K scored (matched by digest), so the points of one
line are paired; each point says its 95% Wilson interval and, against every reference, the discordant pairs and the
exact McNemar p. Writes OUT/w_sweep.png, OUT/w_sweep.json and OUT/w_sweep.md.

  python experiments/w_sweep_figure.py --set both \
      --point 500 0.1 experiments/results/ablate_h100_s18_v2_20261222/dynamic+rad \
      --point 500 0.008333 "experiments/results/ablate_h100_s18_v2_20261222/dynamic+rad~w=0.008333" \
      --ref 500 unguided experiments/results/ablate_h100_s18_v2_20261222/off --out experiments/results/w_sweep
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


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of k successes in n, in percent."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (100.0 * (c - h), 100.0 * (c + h))


def sweep(points: list[tuple[int, float, str]], refs: list[tuple[int, str, str]], set_name: str) -> dict:
    """{K: {"n", "points": [...], "refs": [...]}} on the problems all of that K's folders scored."""
    out = {}
    for K in sorted({p[0] for p in points} | {r[0] for r in refs}):
        runs = [("point", w, f) for k, w, f in points if k == K] + [("ref", lab, f) for k, lab, f in refs if k == K]
        recs = []
        for _, _, folder in runs:
            path = pathlib.Path(folder) / set_name
            if not path.is_dir():
                raise SystemExit(f"error: {path}: no such evaluation folder (--set {set_name})")
            r = paired_compare.records(path)
            if not r:
                raise SystemExit(f"error: {path}: no scored problems")
            recs.append(r)
        common = sorted(set.intersection(*(set(r) for r in recs)))
        if not common:
            raise SystemExit(f"error: K = {K}: the folders share no problem")
        solved = [{d: bool(r[d][CRITERION]) for d in common} for r in recs]
        refs_k = [(lab, s) for (kind, lab, _), s in zip(runs, solved) if kind == "ref"]
        entry = {"n": len(common), "points": [], "refs": []}
        for (kind, label, folder), s in zip(runs, solved):
            k = sum(s.values())
            row = {"folder": folder, "pct": 100.0 * k / len(common), "ci95": wilson(k, len(common))}
            if kind == "point":
                row["w"] = float(label)
                row["against"] = {}
                for lab, sr in refs_k:
                    a = sum(s[d] and not sr[d] for d in common)
                    b = sum(sr[d] and not s[d] for d in common)
                    row["against"][lab] = {"only_point": a, "only_ref": b, "mcnemar_p": paired_compare.mcnemar_p(a, b)}
                entry["points"].append(row)
            else:
                entry["refs"].append({"label": label, **row})
        entry["points"].sort(key=lambda r: r["w"])
        out[K] = entry
    return out


def plot(result: dict, path: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=120)
    for i, (K, e) in enumerate(sorted(result.items())):
        color = f"C{i}"
        ws = [p["w"] for p in e["points"]]
        ys = [p["pct"] for p in e["points"]]
        lo = [p["pct"] - p["ci95"][0] for p in e["points"]]
        hi = [p["ci95"][1] - p["pct"] for p in e["points"]]
        ax.errorbar(ws, ys, yerr=[lo, hi], color=color, marker="o", capsize=3,
                    label=f"sum of costs, K = {K} (n = {e['n']} paired)")
        for j, r in enumerate(e["refs"]):
            ax.axhline(r["pct"], color=color, linestyle=("--", ":", "-.")[j % 3], linewidth=1,
                       label=f"{r['label']}, K = {K}: {r['pct']:.1f}%")
    ax.set_xscale("log")
    ax.set_xlabel("guidance scale w (log)")
    ax.set_ylabel("success, paper's criterion (%)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def markdown(result: dict, set_name: str) -> str:
    lines = [f"# Success against the guidance scale w ({set_name})", "",
             ("Generated by `experiments/w_sweep_figure.py`: each K's rows are on the problems every folder of that K "
              "scored (matched by digest); 95% Wilson intervals; 'a / b': solved by the point alone / by the reference "
              "alone, with the exact McNemar p."), ""]
    for K, e in sorted(result.items()):
        ref_names = [r["label"] for r in e["refs"]]
        lines += [f"## K = {K} ({e['n']} paired problems)", "",
                  "| w | success % | 95% CI | " + " | ".join(f"vs {n}" for n in ref_names) + " | folder |",
                  "|---|---|---|" + "---|" * len(ref_names) + "---|"]
        for p in e["points"]:
            vs = " | ".join(f"{p['against'][n]['only_point']} / {p['against'][n]['only_ref']} "
                            f"(p {p['against'][n]['mcnemar_p']:.2g})" for n in ref_names)
            lines.append(f"| {p['w']:g} | {p['pct']:.1f} | {p['ci95'][0]:.1f}-{p['ci95'][1]:.1f} | {vs} | "
                         f"`{p['folder']}` |")
        for r in e["refs"]:
            lines.append(f"| {r['label']} | {r['pct']:.1f} | {r['ci95'][0]:.1f}-{r['ci95'][1]:.1f} | "
                         + " | ".join("-" for _ in ref_names) + f" | `{r['folder']}` |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--point", nargs=3, action="append", default=[], metavar=("K", "W", "FOLDER"))
    ap.add_argument("--ref", nargs=3, action="append", default=[], metavar=("K", "LABEL", "FOLDER"))
    ap.add_argument("--set", default="both")
    ap.add_argument("--title", default="v2 Both: the sum of costs against its guidance scale")
    ap.add_argument("--out", required=True, type=pathlib.Path)
    a = ap.parse_args(argv)
    if not a.point:
        ap.error("at least one --point K W FOLDER")
    try:
        points = [(int(k), float(w), f) for k, w, f in a.point]
        refs = [(int(k), lab, f) for k, lab, f in a.ref]
    except ValueError as exc:
        ap.error(f"--point / --ref: K must be an integer and W a number ({exc})")
    if any(not (math.isfinite(w) and w > 0) for _, w, _ in points):
        ap.error("--point: W must be finite and > 0 (the axis is logarithmic)")
    result = sweep(points, refs, a.set)
    a.out.mkdir(parents=True, exist_ok=True)
    plot(result, a.out / "w_sweep.png", a.title)
    (a.out / "w_sweep.md").write_text(markdown(result, a.set))
    command = shlex.join(["python", "experiments/w_sweep_figure.py", *(sys.argv[1:] if argv is None else argv)])
    doc = {"set": a.set, "criterion": CRITERION, **provenance(), "command": command,
           "by_k": {str(k): v for k, v in result.items()}}
    (a.out / "w_sweep.json").write_text(json.dumps(doc, indent=1))
    print(f"wrote {a.out / 'w_sweep.png'}, {a.out / 'w_sweep.md'}, {a.out / 'w_sweep.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
