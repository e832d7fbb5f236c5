"""Does a larger guidance scale bring back the problems a respaced chain loses? (#9, #10; session 34)

On Both, Global and Hybrid the 32-step chain solves as many problems as the paper's 256 steps, but not the same
ones: it loses cubbies and wins dressers (`experiments/results/steps_h200_s30_v2_20261224/`). With the detector
loosened it starts at the 256-step chain's noise level and still loses them (`respaced_start_steps_s34/`). It does
apply the guidance step x <- x - w g about 8 times less often at the same w. This probe plans a few of those
discordant problems again here at several w and counts the solved ones.

A probe, not an evaluation: the first n problems of each discordant group in set order, with keys of their own
(evaluate's, over the probe's list, so not the device records' draws). They were chosen *because* one chain failed
them, so on a new draw some come back by chance: the row at the folder's own w is the control, and only a
difference from it says anything. Writes OUT/respaced_w_probe.json and .md, and OUT/w_<w>/<set>/ (evaluate's
folders, resumable).

  JAX_PLATFORMS=cpu python experiments/respaced_w_probe.py \\
      --default "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" \\
      --chain "experiments/results/steps_h200_s30_v2_20261224/dynamic+rad+steps:32~w=0.008333~gamma=0.4305~epsilon_rel=0.04" \\
      --set both --lost-scenes cubby,merged_cubby --lost 10 --won-scenes dresser --won 6 \\
      --w 0.008333,0.0333,0.0667 --k 500 --out experiments/results/respaced_w_probe_cpu_s34
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import statistics
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))


def discordant(default_recs: dict, chain_recs: dict, lost_scenes, won_scenes, n_lost: int, n_won: int):
    """(lost, won): digests the chain failed and the default solved (scene in lost_scenes), and the reverse (scene
    in won_scenes), each the first n by the default's record index (the paper's criterion)."""
    common = set(default_recs) & set(chain_recs)

    def pick(a, b, scenes, n):
        ds = [d for d in common if a[d].get("success_paper") and not b[d].get("success_paper")
              and a[d].get("scene_type") in scenes]
        return sorted(ds, key=lambda d: default_recs[d].get("index", 0))[:n]

    return pick(default_recs, chain_recs, lost_scenes, n_lost), pick(chain_recs, default_recs, won_scenes, n_won)


def tally(recs: dict, group: list[str]) -> dict:
    """Solved count and median start step of one group's records (digest -> record)."""
    got = [recs[d] for d in group if d in recs]
    starts = [r["start_step"] for r in got if isinstance(r.get("start_step"), int)]
    return {"n": len(got), "solved": sum(bool(r.get("success_paper")) for r in got),
            "median_start": statistics.median(starts) if starts else None}


def markdown(res: dict) -> str:
    out = ["# A larger w on a respaced chain: the discordant problems planned again", "",
           (f"Chain `{res['chain']}` ({res['steps']} steps) against `{res['default']}` on {res['set']}. Lost: the "
           f"chain failed, the 256-step chain solved ({', '.join(res['lost_scenes'])}); won: the reverse "
           f"({', '.join(res['won_scenes'])}). Planned here with K = {res['k']} and keys of the probe's own, so the "
           f"row at w = {res['w_control']:g} (the folder's) is the control."), "",
           "| w | x control | lost: solved / n | won: solved / n | median start (lost, won) |", "|---|---|---|---|---|"]
    for row in res["rows"]:
        lo, wo = row["lost"], row["won"]
        out.append(f"| {row['w']:g} | {row['w'] / res['w_control']:.1f} | {lo['solved']} / {lo['n']} | "
                   f"{wo['solved']} / {wo['n']} | {lo['median_start']}, {wo['median_start']} |")
    p = res["provenance"]
    out += ["", f"Card: {p.get('card')}; commit {p.get('commit')}; date {p.get('date')}."]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--default", required=True, help="the 256-step chain's variant folder")
    ap.add_argument("--chain", required=True, help="the respaced chain's variant folder")
    ap.add_argument("--set", default="both", help="the set both folders hold (both, global, hybrid)")
    ap.add_argument("--testsets-dir", default=None, help="folder of the named sets (default: evaluate's, data/testsets/v2)")
    ap.add_argument("--lost-scenes", default="cubby,merged_cubby")
    ap.add_argument("--won-scenes", default="dresser")
    ap.add_argument("--lost", type=int, default=10, help="problems of the lost group")
    ap.add_argument("--won", type=int, default=6, help="problems of the won group")
    ap.add_argument("--w", default="0.008333,0.0333,0.0667", help="comma list of guidance scales; the first is the control")
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    try:
        ws = [float(x) for x in a.w.split(",") if x]
    except ValueError:
        ap.error(f"--w: {a.w!r} is not a comma list of numbers")
    if not ws or any(not (w > 0) for w in ws):
        ap.error("--w: give one or more positive scales")
    if a.k < 1 or a.lost < 0 or a.won < 0 or a.lost + a.won == 0:
        ap.error("--k must be >= 1 and --lost + --won >= 1")

    import jax
    import paired_compare
    from respaced_start_steps import chain_steps  # the same folder: a folder's (T, S) from its run.json

    from socdiff_jax import evaluate as ev
    from socdiff_jax import guidance
    from socdiff_jax import planner as planner_lib
    from socdiff_jax.provenance import provenance

    (rd, rc), _ = paired_compare.common_records([a.default, a.chain], a.set, f"{a.chain} on {a.set}")
    T, steps = chain_steps(pathlib.Path(a.chain) / a.set, 256)
    if steps == T:
        raise SystemExit(f"error: {a.chain}/{a.set}: its run.json names no respaced chain (guidance.sample_steps)")
    lost, won = discordant(rd, rc, set(a.lost_scenes.split(",")), set(a.won_scenes.split(",")), a.lost, a.won)
    if not lost and not won:
        raise SystemExit("error: no discordant problems in those scenes")
    set_path = ev.resolve_set(a.set, a.testsets_dir or ev.DEFAULT_TESTSETS_DIR)
    specs = {ev.problem_digest(s): s for s in ev.load_problems(set_path)}
    missing = [d for d in lost + won if d not in specs]
    if missing:
        raise SystemExit(f"error: {len(missing)} of the chosen problems are not in the set file (e.g. {missing[0]})")
    problems = [specs[d] for d in lost + won]
    print(f"{len(lost)} lost and {len(won)} won problems, {steps}-step chain, w {ws}", file=sys.stderr)

    chain = planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(
        guidance=guidance.GuidanceConfig(K=a.k), obstacle_bucket=16)).respaced(steps)
    out = pathlib.Path(a.out)
    rows = []
    for w in ws:
        p = planner_lib.Planner(cfg=dataclasses.replace(chain.cfg, guidance=chain.cfg.guidance.replace(w=w)),
                                model=chain.model)
        folder = out / f"w_{w:g}" / a.set
        ev.evaluate(problems, p, jax.random.PRNGKey(a.seed), folder, chunk=1,
                    meta={"probe": "respaced_w_probe", "w": w, "k": a.k, "steps": steps})
        recs = paired_compare.records(folder)
        rows.append({"w": w, "lost": tally(recs, lost), "won": tally(recs, won)})
        print(json.dumps(rows[-1]), file=sys.stderr)
    res = {"default": a.default, "chain": a.chain, "set": a.set, "steps": steps, "k": a.k, "w_control": ws[0],
           "lost_scenes": a.lost_scenes.split(","), "won_scenes": a.won_scenes.split(","),
           "lost": lost, "won": won, "rows": rows, "provenance": provenance()}
    (out / "respaced_w_probe.json").write_text(json.dumps(res, indent=1))
    (out / "respaced_w_probe.md").write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
