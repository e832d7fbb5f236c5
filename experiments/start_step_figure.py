"""Table 2 as a figure: success against the guidance start step, fixed and dynamic, on paired problems.

Each --point READING STEP FOLDER is an evaluation folder (FOLDER/<set>/ with evaluate's records) of one reading of
the planner (e.g. "literal" or "default") with guidance from a fixed STEP (an integer, 1..T) or from the detector's
step (STEP = dynamic); STEP = unguided draws that reading's unguided chain as a horizontal line. A reading's points
are on the problems all of its fixed and dynamic folders scored (matched by digest), so each line is paired; the
unguided line is on those of them it scored (its own n said), so a shorter unguided run does not shrink the rest.
Every fixed point says its 95% Wilson interval and, against the reading's dynamic start, the discordant pairs and
the exact McNemar p. The
dynamic start sits at the median of the steps its detector chose (the records' start_step), with its 5-95%
range as a horizontal bar. The paper's Table 2 (its numbers, on M-pi-nets' Both set) is drawn apart, labelled as
the paper's. Writes OUT/start_step.png, OUT/start_step.json and OUT/start_step.md.

  python experiments/start_step_figure.py --set both \
      --point default 32 "experiments/results/ablate_h200_s22_v2_20261223/fixed:32+rad+w:0.008333" \
      --point default dynamic "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \
      --point default unguided experiments/results/ablate_h100_s18_v2_20261222/off --out experiments/results/start_step
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import paired_compare  # the same folder: records by digest, McNemar
import paper_tables  # the paper's Table 2, with its source
import w_sweep_figure  # the Wilson interval

from socdiff_jax.provenance import provenance

CRITERION = "success_paper"
SPECIAL = ("dynamic", "unguided")


def _percentile(xs: list[float], q: float) -> float:
    """The q-quantile (0..1) of xs by linear interpolation between order statistics."""
    s = sorted(xs)
    pos = q * (len(s) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def _row(solved: dict, folder: str) -> dict:
    """One folder's success on the reading's common problems ({digest: solved}), with its 95% Wilson interval."""
    k, n = sum(solved.values()), len(solved)
    return {"folder": folder, "pct": 100.0 * k / n, "ci95": w_sweep_figure.wilson(k, n)}


def readings(points: list[tuple[str, str, str]], set_name: str) -> dict:
    """{reading: {"n", "points": [...fixed, by step], "dynamic": {...} | None, "unguided": {...} | None}}."""
    out = {}
    for name in dict.fromkeys(p[0] for p in points):  # first-seen order
        mine = [(step, folder) for r, step, folder in points if r == name]
        steps = [s for s, _ in mine]
        for s in SPECIAL:
            if steps.count(s) > 1:
                raise SystemExit(f"error: reading {name!r}: more than one {s} folder")
        fixed = [s for s in steps if s not in SPECIAL]
        if len(set(fixed)) != len(fixed):
            raise SystemExit(f"error: reading {name!r}: a fixed step given twice")
        # The unguided chain is a reference line: it does not shrink the fixed and dynamic points' common problems
        # (it is paired with them on those it shares, its own n said).
        paired = [(s, f) for s, f in mine if s != "unguided"] or mine
        recs, common = paired_compare.common_records([f for _, f in paired], set_name, f"reading {name!r}")
        by_step = dict(zip([s for s, _ in paired], recs))
        solved = {step: {d: bool(r[d][CRITERION]) for d in common} for step, r in by_step.items()}
        folders = dict(mine)
        entry = {"n": len(common), "points": [], "dynamic": None, "unguided": None}
        if "unguided" in folders and "unguided" not in by_step:
            (ur,), _ = paired_compare.common_records([folders["unguided"]], set_name, f"reading {name!r}")
            shared = [d for d in common if d in ur]
            if not shared:
                raise SystemExit(f"error: reading {name!r}: the unguided folder shares no problem with the others")
            solved["unguided"] = {d: bool(ur[d][CRITERION]) for d in shared}

        if "dynamic" in solved:
            r = by_step["dynamic"]
            chosen = [float(r[d]["start_step"]) for d in common if r[d].get("start_step") is not None]
            entry["dynamic"] = {**_row(solved["dynamic"], folders["dynamic"]), "start_step_median": _percentile(chosen, 0.5) if chosen else None,
                                "start_step_p05_p95": [_percentile(chosen, 0.05), _percentile(chosen, 0.95)]
                                if chosen else None}
        if "unguided" in solved:
            entry["unguided"] = {**_row(solved["unguided"], folders["unguided"]), "n": len(solved["unguided"])}
        for step in sorted(fixed, key=int):
            p = {"step": int(step), **_row(solved[step], folders[step])}
            if "dynamic" in solved:
                a = sum(solved[step][d] and not solved["dynamic"][d] for d in common)
                b = sum(solved["dynamic"][d] and not solved[step][d] for d in common)
                p["vs_dynamic"] = {"only_fixed": a, "only_dynamic": b, "mcnemar_p": paired_compare.mcnemar_p(a, b)}
            entry["points"].append(p)
        out[name] = entry
    return out


def plot(result: dict, path: pathlib.Path, title: str, paper_lines: bool = True) -> None:
    """The readings against the start step; paper_lines: the paper's Table 2 beside them (its numbers are on Both,
    so only a Both figure draws them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.8, 4.4), dpi=120)
    for i, (name, e) in enumerate(result.items()):
        c = f"C{i}"
        if e["points"]:
            xs = [p["step"] for p in e["points"]]
            ys = [p["pct"] for p in e["points"]]
            err = [[p["pct"] - p["ci95"][0] for p in e["points"]], [p["ci95"][1] - p["pct"] for p in e["points"]]]
            ax.errorbar(xs, ys, yerr=err, color=c, marker="o", capsize=3, label=f"{name}: fixed start (n = {e['n']})")
        d = e["dynamic"]
        if d is not None and d["start_step_median"] is not None:
            lo, hi = d["start_step_p05_p95"]
            ax.errorbar([d["start_step_median"]], [d["pct"]], xerr=[[d["start_step_median"] - lo], [hi - d["start_step_median"]]],
                        yerr=[[d["pct"] - d["ci95"][0]], [d["ci95"][1] - d["pct"]]], color=c, marker="*", markersize=11,
                        linestyle="none", capsize=3, label=f"{name}: dynamic start {d['pct']:.1f}% (at its median step)")
        if e["unguided"] is not None:
            ax.axhline(e["unguided"]["pct"], color=c, linestyle=":", linewidth=1,
                       label=f"{name}: unguided {e['unguided']['pct']:.1f}% (n = {e['unguided']['n']})")
    paper = paper_tables.PAPER_TABLE2_BOTH if paper_lines else {}
    ps = sorted(int(k) for k in paper if k.isdigit())
    if ps:
        ax.plot(ps, [paper[str(s)] for s in ps], color="0.5", marker="s", linestyle="--", linewidth=1,
                label="paper's reported (not ours): fixed start")
    dyn = next((v for k, v in paper.items() if not k.isdigit()), None)
    if dyn is not None:
        ax.axhline(dyn, color="0.5", linestyle="-.", linewidth=1, label=f"paper's reported (not ours): dynamic {dyn:.2f}%")
    ax.set_xscale("log", base=2)
    ax.set_xticks([32, 64, 128, 256])
    ax.set_xticklabels(["32", "64", "128", "256"])
    ax.set_xlabel("guidance start step (guidance from this step down to 1; log scale)")
    ax.set_ylabel("success, paper's criterion (%)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1, frameon=False)
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)


def markdown(result: dict, set_name: str) -> str:
    lines = [f"# Success against the guidance start step ({set_name})", "",
             ("Generated by `experiments/start_step_figure.py`: each reading's rows are on the problems all of its "
              "fixed and dynamic folders scored (matched by digest), its unguided row on those of them it scored; "
              "95% Wilson intervals; 'a / b': solved by the fixed start alone / by the dynamic start alone, with the "
              "exact McNemar p."), ""]
    for name, e in result.items():
        lines += [f"## {name} ({e['n']} paired problems)", "",
                  "| start | success % | 95% CI | vs dynamic | folder |", "|---|---|---|---|---|"]
        for p in e["points"]:
            vs = p.get("vs_dynamic")
            vs_text = f"{vs['only_fixed']} / {vs['only_dynamic']} (p {vs['mcnemar_p']:.2g})" if vs else "-"
            lines.append(f"| fixed {p['step']} | {p['pct']:.1f} | {p['ci95'][0]:.1f}-{p['ci95'][1]:.1f} | {vs_text} | "
                         f"`{p['folder']}` |")
        for label in SPECIAL:
            r = e[label]
            if r is None:
                continue
            what = label
            if label == "dynamic" and r["start_step_median"] is not None:
                lo, hi = r["start_step_p05_p95"]
                what = f"dynamic (median step {r['start_step_median']:g}, 5-95% {lo:g}-{hi:g})"
            if label == "unguided" and r["n"] != e["n"]:
                what = f"unguided (on {r['n']} of these)"
            lines.append(f"| {what} | {r['pct']:.1f} | {r['ci95'][0]:.1f}-{r['ci95'][1]:.1f} | - | `{r['folder']}` |")
        lines.append("")
    paper = paper_tables.PAPER_TABLE2_BOTH
    lines += ["## The paper's Table 2 (its numbers on M-pi-nets' Both set, not ours)", "",
              "| start | paper's success % |", "|---|---|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in paper.items()]
    lines += ["", f"Source: {paper_tables.PAPER_FILE}, Table 2 (tab:ablation_start_step).", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--point", nargs=3, action="append", default=[], metavar=("READING", "STEP", "FOLDER"),
                    help="STEP: an integer start step, 'dynamic' or 'unguided'")
    ap.add_argument("--set", default="both")
    ap.add_argument("--title", default="v2 Both: success against the guidance start step (Table 2)")
    ap.add_argument("--out", required=True, type=pathlib.Path)
    a = ap.parse_args(argv)
    if not a.point:
        ap.error("at least one --point READING STEP FOLDER")
    for _, step, _ in a.point:
        if step not in SPECIAL and not (step.isdigit() and int(step) >= 1):
            ap.error(f"--point: STEP {step!r} is neither a start step >= 1 nor one of {', '.join(SPECIAL)}")
    result = readings([tuple(p) for p in a.point], a.set)
    a.out.mkdir(parents=True, exist_ok=True)
    plot(result, a.out / "start_step.png", a.title, paper_lines=a.set == "both")
    (a.out / "start_step.md").write_text(markdown(result, a.set))
    command = shlex.join(["python", "experiments/start_step_figure.py", *(sys.argv[1:] if argv is None else argv)])
    doc = {"set": a.set, "criterion": CRITERION, **provenance(), "command": command, "readings": result,
           "paper_table2_both": paper_tables.PAPER_TABLE2_BOTH, "paper_file": paper_tables.PAPER_FILE}
    (a.out / "start_step.json").write_text(json.dumps(doc, indent=1))
    print(f"wrote {a.out / 'start_step.png'}, {a.out / 'start_step.md'}, {a.out / 'start_step.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
