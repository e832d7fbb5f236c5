"""Which half of a split-scale chain's candidates solved each problem, per scene type.

A `+wsplit:R` planner guides candidates k < K / 2 at w and k >= K / 2 at R w in one chain (`GuidanceConfig.w_split`),
and the final check returns the lowest-cost candidate that passes. Its records keep that candidate's index
(`candidate_index`) and K (`candidates`). For one set's folder this counts, per scene type: problems, solved (the
paper's criterion), solved by a candidate of the first half (at w) and of the second (at R w), and the mean number
of candidates the check went through; with --ref (another folder of the same set, e.g. the default planner's), the
problems both scored, each side's success on them, the discordant pairs and the exact McNemar p.

The halves are not a clean attribution: the check walks candidates in cost order and equal costs keep index order,
so where several candidates cost the same (often 0 on tabletops) the first half's come first. An unsplit chain shows
the bias: the default's records on v2 Both returned a first-half candidate for 1,161 of its 1,741 successes
(tabletops 487 of 599), where its halves are exchangeable. Read the halves beside that baseline (run this on the
reference folder too), and the success columns as the measurement.

--also LABEL FOLDER (repeatable) pairs the split with further runs of the same set the same way (e.g. the unsplit
chain at R w), and the figure shows, per scene type, each run's success on the problems all of them scored.

  python experiments/split_halves.py "experiments/results/F/dynamic+rad+w:0.008333+wsplit:0.25/both" \
      --ref "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333/both" --ref-label "w (default)" \
      --also "w / 4" "experiments/results/w_quarter_h200_s37_v2_20261225/dynamic+rad~w=0.002083/both" \
      --out experiments/results/F/halves_both
writes OUT/halves.json, OUT/halves.md and OUT/halves.png.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import paired_compare  # the same folder: scored records by digest, McNemar's test

from socdiff_jax.provenance import cited, provenance


def half(rec: dict) -> int:
    """0 for a returned candidate of the first half (k < K // 2, guided at w), 1 for the second (at R w)."""
    k, i = rec.get("candidates"), rec.get("candidate_index")
    if not isinstance(k, int) or not isinstance(i, int) or not 0 <= i < k:
        raise SystemExit(f"error: record {rec.get('digest')!r}: needs K ('candidates') and the returned candidate's "
                         f"index ('candidate_index') within it, got {k!r} and {i!r}")
    return int(i >= k // 2)


def _paired(scene: dict, ref: dict) -> dict:
    """The split's records of one scene type against another run's: success on the problems both scored, the
    discordant pairs, McNemar's p and the mean number of candidates each check went through."""
    c = paired_compare.compare(scene, ref, "success_paper")  # discordant pairs, McNemar: problems both scored
    both = [d for d in scene if d in ref]
    return {"n": c["n"], "split": sum(bool(scene[d]["success_paper"]) for d in both),
            "ref": sum(bool(ref[d]["success_paper"]) for d in both),
            "only_split": c["only_a"], "only_ref": c["only_b"], "p": c["mcnemar_p"],
            "split_mean_checked": sum(scene[d]["num_checked"] for d in both) / len(both) if both else None,
            "ref_mean_checked": sum(ref[d]["num_checked"] for d in both) / len(both) if both else None,
            # the other run's successes by the half its candidate came from, and how many of those the split solved:
            # with the same keys (same chunk) a half at the same scale is the same chain, so these should all hold.
            # None where the other run's records do not say which candidate they returned (older folders)
            **_by_ref_half(scene, ref, both),
            "same_start_step": sum(1 for d in both if scene[d].get("start_step") is not None
                                   and scene[d].get("start_step") == ref[d].get("start_step"))}


def _by_ref_half(scene: dict, ref: dict, both: list) -> dict:
    """{"ref_solved_by_half": [first, second], "split_solved_of_ref_half": [first, second]} over the problems both
    scored (None, None where a success of ref lacks its returned candidate's index or K)."""
    ok = [d for d in both if ref[d]["success_paper"]]
    if not all(isinstance(ref[d].get("candidates"), int) and isinstance(ref[d].get("candidate_index"), int)
               for d in ok):
        return {"ref_solved_by_half": None, "split_solved_of_ref_half": None}
    halves = {d: half(ref[d]) for d in ok}
    return {"ref_solved_by_half": [sum(1 for d in ok if halves[d] == h) for h in (0, 1)],
            "split_solved_of_ref_half": [sum(1 for d in ok if halves[d] == h and scene[d]["success_paper"])
                                         for h in (0, 1)]}


def _by_scene(split: dict) -> dict:
    """{scene type or "all": the split's records of it}."""
    scenes = sorted({r["scene_type"] for r in split.values()})
    return {s: {d: r for d, r in split.items() if s == "all" or r["scene_type"] == s} for s in scenes + ["all"]}


def count(split: dict, ref: dict | None = None) -> dict:
    """{scene type or "all": counts} over the split folder's records (and, with ref, the problems both scored)."""
    out = {}
    for s, scene in _by_scene(split).items():
        halves = [half(r) for r in scene.values() if r["success_paper"]]
        row = {"n": len(scene), "solved": len(halves),
               "solved_first_half": halves.count(0), "solved_second_half": halves.count(1),
               "mean_checked": sum(r["num_checked"] for r in scene.values()) / len(scene)}
        if ref is not None:
            row["paired"] = _paired(scene, ref)
        out[s] = row
    return out


def common(split: dict, runs: dict) -> dict:
    """{scene type or "all": {"n": problems every run scored, run label: success % on them}}; the split's label is
    "split". The scene type is the split's record's."""
    shared = [d for d in split if all(d in r for r in runs.values())]
    out = {}
    for s, scene in _by_scene({d: split[d] for d in shared}).items():
        row = {"n": len(scene)}
        for lab, recs in {"split": split, **runs}.items():
            row[lab] = 100.0 * sum(bool(recs[d]["success_paper"]) for d in scene) / len(scene) if scene else None
        out[s] = row
    return out


def figure(res: dict, path: pathlib.Path) -> None:
    """Grouped bars: per scene type, the split's success and each other run's on the problems all of them scored."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["common"]
    scenes = list(rows)
    labels = list(next(iter(rows.values())))[1:]  # "split", then the reference and each --also
    width = 0.8 / len(labels)
    fig, ax = plt.subplots(figsize=(max(7.0, 1.6 * len(scenes) + 1.0) + 2.6, 4.2))
    lo = 100.0
    for j, lab in enumerate(labels):
        ys = [rows[s][lab] for s in scenes]
        ax.bar([i + (j - (len(labels) - 1) / 2) * width for i in range(len(scenes))], ys, width,
               label=res["split_label"] if lab == "split" else lab)
        lo = min([lo, *ys])
    ax.set_xticks(range(len(scenes)), [f"{s.replace('_', ' ')} ({rows[s]['n']})" for s in scenes])
    ax.set_ylim(max(0.0, lo - 3.0), 100.0)
    ax.set_ylabel("success, paper's criterion (%)")
    ax.set_title("Half the candidates at another guidance scale, in one chain\n"
                 "(on the problems every run scored; pairs and p in halves.md)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the bars, not over them
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _kept(p: dict) -> str:
    """'1049 of 1052 / 517 of 519': of the other run's successes from its first / second half, those the split
    solved."""
    if p["ref_solved_by_half"] is None:
        return "-"
    (a, b), (c, d) = p["ref_solved_by_half"], p["split_solved_of_ref_half"]
    return f"{c} of {a} / {d} of {b}"


def _pct(a: int, n: int) -> str:
    return f"{100 * a / n:.1f}" if n else "-"


def _paired_row(scene: str, p: dict) -> str:
    """One scene's row of a pairing table (`_paired`'s counts), for the reference and each --also run alike."""
    checked = " / ".join("-" if p[k] is None else f"{p[k]:.1f}" for k in ("split_mean_checked", "ref_mean_checked"))
    return (f"| {scene} | {p['n']} | {_pct(p['split'], p['n'])} | {_pct(p['ref'], p['n'])} | "
            f"{p['only_split']} / {p['only_ref']} | {p['p']:.3g} | {checked} | {_kept(p)} | {p['same_start_step']} |")


def to_markdown(res: dict) -> str:
    lines = [f"# Which half solved: `{res['folder']}`", "",
             ("Generated by `experiments/split_halves.py` from the folder's records: the returned candidate's index "
              "k says which half of the K candidates it came from (k < K / 2: guided at w; k >= K / 2: at the split "
              "scale). Equal costs keep index order in the final check, so ties go to the first half (the script's "
              "notes). Success is the paper's criterion."), "",
             "| scene | n | solved % | solved by a first-half candidate | by a second-half candidate | mean checked |",
             "|---|---|---|---|---|---|"]
    for s, r in res["scenes"].items():
        lines.append(f"| {s} | {r['n']} | {_pct(r['solved'], r['n'])} | {r['solved_first_half']} | "
                     f"{r['solved_second_half']} | {r['mean_checked']:.1f} |")
    if res.get("ref"):
        lines += ["", f"## Against {res.get('ref_label', 'the reference')} (`{res['ref']}`) on the problems both scored", "",
                  ("| scene | n | split % | reference % | only split / only reference | p | mean checked (split / ref) "
                   "| reference's successes from its first / second half: split solved | same start step |"),
                  "|---|---|---|---|---|---|---|---|---|"]
        lines += [_paired_row(s, r["paired"]) for s, r in res["scenes"].items()]
    for also in res.get("also", []):
        lines += ["", f"## Against {also['label']} (`{also['folder']}`) on the problems both scored", "",
                  (f"| scene | n | split % | {also['label']} % | only split / only {also['label']} | p | "
                   "mean checked (split / other) | other's successes from its first / second half: split solved "
                   "| same start step |"), "|---|---|---|---|---|---|---|---|---|"]
        lines += [_paired_row(s, p) for s, p in also["scenes"].items()]
    if res.get("common"):
        labels = list(next(iter(res["common"].values())))[1:]
        names = [res["split_label"] if lab == "split" else lab for lab in labels]
        lines += ["", "## On the problems every run scored (the figure's)", "",
                  "| scene | n | " + " | ".join(f"{n} %" for n in names) + " |", "|---|---|" + "---|" * len(names)]
        for s, r in res["common"].items():
            lines.append(f"| {s} | {r['n']} | " + " | ".join("-" if r[lab] is None else f"{r[lab]:.1f}"
                                                               for lab in labels) + " |")
    lines += ["", (f"Card {res['card']}, commit {res['commit']}, {res['date']} (where this table was made; the "
                   "plans' own cards are in the folders' run.json).")]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=pathlib.Path, help="one set's evaluation folder of a +wsplit:R variant")
    ap.add_argument("--ref", type=pathlib.Path, default=None, help="a folder of the same set to pair with")
    ap.add_argument("--ref-label", default="reference", help="the reference's name in the figure and tables")
    ap.add_argument("--split-label", default="split", help="the split run's name in the figure")
    ap.add_argument("--also", nargs=2, action="append", default=[], metavar=("LABEL", "FOLDER"),
                    help="another run of the same set to pair with (repeatable)")
    ap.add_argument("--out", type=pathlib.Path, required=True,
                    help="folder for halves.json, halves.md and (with --ref) halves.png")
    a = ap.parse_args(argv)
    if a.also and a.ref is None:
        raise SystemExit("error: --also needs --ref")
    labels = [a.ref_label, *(lab for lab, _ in a.also)]
    if len(set(labels)) < len(labels) or "split" in labels:
        raise SystemExit(f"error: run labels must differ from each other and from 'split', got {labels}")
    for f in (a.folder, a.ref, *(pathlib.Path(f) for _, f in a.also)):
        if f is not None and not f.is_dir():
            raise SystemExit(f"error: {f}: no such evaluation folder")
    split = paired_compare.records(a.folder)
    if not split:
        raise SystemExit(f"error: {a.folder}: no scored problems")
    ref = paired_compare.records(a.ref) if a.ref is not None else None
    if ref is not None and not set(split) & set(ref):
        raise SystemExit(f"error: {a.folder} and {a.ref} share no problem")
    res = {"folder": cited(a.folder, ROOT), "ref": cited(a.ref, ROOT) if a.ref is not None else None, **provenance(),
           "split_label": a.split_label, "ref_label": a.ref_label, "scenes": count(split, ref)}
    runs = {}
    if ref is not None:
        runs[a.ref_label] = ref
        res["also"] = []
        for lab, f in a.also:
            other = paired_compare.records(pathlib.Path(f))
            if not set(split) & set(other):
                raise SystemExit(f"error: {a.folder} and {f} share no problem")
            runs[lab] = other
            res["also"].append({"label": lab, "folder": cited(f, ROOT),
                                "scenes": {s: _paired(scene, other) for s, scene in _by_scene(split).items()}})
        res["common"] = common(split, runs)
        if not res["common"].get("all", {}).get("n"):
            raise SystemExit("error: no problem is scored by every run")
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "halves.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.out / "halves.md").write_text(to_markdown(res))
    if runs:
        figure(res, a.out / "halves.png")
    print(f"wrote {a.out / 'halves.md'}" + (f" and {a.out / 'halves.png'}" if runs else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
