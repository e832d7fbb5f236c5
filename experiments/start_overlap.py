"""What the box costs see at the start: the robot-box / obstacle-box overlap at waypoints 0 and 1.

Session 24's first-segment study (`experiments/first_segment.py`) found that most failures colliding in segment 0
start within about 2 cm of an obstacle and put waypoint 1 into it. The guidance costs are overlaps of boxes, not
of meshes. This script asks, for records that keep their chosen trajectory, whether those costs could see the
trouble:
  iv0, iv1    summed overlap volume (cm^3) of the robot's link boxes with the raw obstacle AABBs at waypoints 0
              and 1 (`planner.config_intersection_volume`, the IK filter's measure: no inflation, t = 0),
  grad1       the norm of that overlap's gradient at waypoint 1 (m^3 / rad), what guidance at t = 0 could follow,
  worse1      iv1 > iv0: the boxes say waypoint 1 overlaps more than the start,
grouped as first_segment.py does ("first": failed with the first collision in segment 0; "other"; "solved").
Where the boxes already overlap at the pinned start (iv0 > 0) and waypoint 1 penetrates the mesh while the boxes
overlap no more than at the start (worse1 false), the costs cannot tell the bad step from the start itself.

With --all-starts, FOLDER is any evaluation (records need no trajectory): iv0 depends only on the problem's start
and scene, so every scored problem gets it, and success is tabulated by how much the start's boxes overlap
(bins of BINS_CM3), per set and pooled.

Usage: python experiments/start_overlap.py FOLDER [--sets hybrid,global,both] [--testsets DIR] [--json OUT]
       [--first-segment JSON]  (first_segment.py's output, to join the mesh clearances at waypoint 1)
       [--all-starts]  (every scored record of FOLDER, success by the start's overlap)
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))
from failure_anatomy import (  # (the sets' records and problems, checked; the start's overlap)
    set_arguments,
    set_records,
    start_overlaps,
)
from first_segment import GROUPS, group  # the same groups

CM3 = 1e6  # m^3 -> cm^3
#: upper edges (cm^3) of the start-overlap bins of --all-starts: none, up to 1 litre, 1-10 litres, more
BINS_CM3 = (0.0, 1000.0, 10000.0, float("inf"))


def bin_label(i: int) -> str:
    """The i-th bin of BINS_CM3 as text."""
    lo = 0.0 if i == 0 else BINS_CM3[i - 1]
    hi = BINS_CM3[i]
    if i == 0:
        return "none (0)"
    return f"> {lo / 1000:g} L" if hi == float("inf") else f"{lo / 1000:g}-{hi / 1000:g} L"


def aabb_bloat(scene) -> float:
    """The scene's obstacle AABBs' summed volume over the obstacles' own (cuboids, and cylinders as pi r^2 h): how
    much space the box costs take for obstacles (1 = axis-aligned cuboids only)."""
    from socdiff_jax import costs as costs_lib

    ob = costs_lib.obstacle_aabbs(scene)
    m = np.asarray(ob.mask)
    aabb = float(np.prod(np.asarray(ob.hi)[m] - np.asarray(ob.lo)[m], axis=1).sum())
    cm, ym = np.asarray(scene.cuboid_mask, bool), np.asarray(scene.cylinder_mask, bool)
    true = float(np.prod(np.asarray(scene.cuboid_dims)[cm], axis=1).sum()
                 + (np.pi * np.asarray(scene.cylinder_radius)[ym] ** 2 * np.asarray(scene.cylinder_height)[ym]).sum())
    return aabb / true if true > 0 else float("nan")


def by_start_overlap(rows: list[dict]) -> dict:
    """{set or "all": [{"bin", "n", "solved", "pct"[, "bloat_median"]} per bin of BINS_CM3]} from rows with "set",
    "iv0_cm3", "solved" (and "bloat", `aabb_bloat`, when every row of a bin has it)."""
    out = {}
    for name in sorted({r["set"] for r in rows}) + ["all"]:
        rs = [r for r in rows if name == "all" or r["set"] == name]
        table = []
        for i, hi in enumerate(BINS_CM3):
            lo = -1.0 if i == 0 else BINS_CM3[i - 1]
            b = [r for r in rs if lo < r["iv0_cm3"] <= hi]
            k = sum(r["solved"] for r in b)
            entry = {"bin": bin_label(i), "n": len(b), "solved": k, "pct": 100.0 * k / len(b) if b else None}
            if b and all("bloat" in r for r in b):
                entry["bloat_median"] = float(np.median([r["bloat"] for r in b]))
            table.append(entry)
        out[name] = table
    return out


def summarise(rows: list[dict]) -> dict:
    """Per group: n, how many start with the boxes overlapping, median iv0 / iv1 (cm^3), how many have waypoint 1
    overlapping more (worse1), and, where rows carry the mesh clearance at waypoint 1, how many penetrate there with
    the boxes overlapping no more than at an already-overlapping start ("blind")."""
    out = {}
    for g in GROUPS:
        rs = [r for r in rows if r["group"] == g]
        d = {"n": len(rs)}
        if rs:
            d.update({
                "start_overlaps": sum(r["iv0_cm3"] > 0 for r in rs),
                "iv0_cm3_median": float(np.median([r["iv0_cm3"] for r in rs])),
                "iv1_cm3_median": float(np.median([r["iv1_cm3"] for r in rs])),
                "worse1": sum(r["worse1"] for r in rs),
                "grad1_zero": sum(r["grad1"] == 0 for r in rs),
                "grad1_median": float(np.median([r["grad1"] for r in rs])),
            })
            joined = [r for r in rs if r.get("clear1_m") is not None]
            if joined:
                d["with_clearance"] = len(joined)
                d["penetrates1"] = sum(r["clear1_m"] < 0 for r in joined)
                d["blind"] = sum(r["clear1_m"] < 0 and r["iv0_cm3"] > 0 and not r["worse1"] for r in joined)
        out[g] = d
    return out


def main(argv=None) -> int:
    ap = set_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--first-segment", type=pathlib.Path, default=None,
                    help="first_segment.py's JSON for the same folder: joins clear1_m by (set, index)")
    ap.add_argument("--json", type=pathlib.Path, default=None)
    ap.add_argument("--all-starts", action="store_true",
                    help="every scored record (no trajectory needed): success by the start's box overlap")
    ap.add_argument("--against", action="append", default=[], metavar="LABEL=FOLDER",
                    help="with --all-starts: another evaluation of the same sets, paired problem by problem per bin")
    a = ap.parse_args(argv)
    clear = {}
    if a.first_segment is not None:
        if not a.first_segment.is_file():
            ap.error(f"--first-segment {a.first_segment}: no such file")
        clear = {(r["set"], r["index"]): r.get("clear1_m") for r in json.loads(a.first_segment.read_text())["rows"]}
    import jax
    import jax.numpy as jnp

    from socdiff_jax import costs as costs_lib
    from socdiff_jax.planner import config_intersection_volume
    from socdiff_jax.provenance import provenance
    from socdiff_jax.robot import geometry
    from socdiff_jax.robot.kinematics import load_robot
    from socdiff_jax.scene import io

    if a.all_starts:
        command = shlex.join(["python", "experiments/start_overlap.py", *(sys.argv[1:] if argv is None else argv)])
        return _all_starts(a, ap, command)
    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    iv_and_grad = jax.jit(jax.value_and_grad(lambda q, ob: config_intersection_volume(robot, boxes, q, ob)))
    rows = []
    for s, r, spec in set_records(ap, a, trajectories=True):
        ob = costs_lib.compact_obstacles(costs_lib.obstacle_aabbs(io.to_problem(spec).scene), multiple=16)
        traj = jnp.asarray(np.asarray(r["trajectory"], np.float32))
        iv0, _ = iv_and_grad(traj[0], ob)
        iv1, g1 = iv_and_grad(traj[1], ob)
        row = {"set": s, "index": r["index"], "scene_type": r["scene_type"], "group": group(r),
               "iv0_cm3": CM3 * float(iv0), "iv1_cm3": CM3 * float(iv1), "grad1": float(jnp.linalg.norm(g1)),
               "worse1": bool(float(iv1) > float(iv0))}
        if (s, r["index"]) in clear:
            row["clear1_m"] = clear[(s, r["index"])]
        rows.append(row)
    if not rows:
        ap.error(f"{a.folder}: no record keeps a trajectory (plan with save_trajectories=True)")
    res = summarise(rows)
    for g in GROUPS:
        d = res[g]
        if d["n"]:
            line = (f"{g}: n {d['n']}, start boxes overlapping {d['start_overlaps']}, iv0 / iv1 median "
                    f"{d['iv0_cm3_median']:.1f} / {d['iv1_cm3_median']:.1f} cm^3, waypoint 1 overlapping more "
                    f"{d['worse1']}, zero gradient at waypoint 1 {d['grad1_zero']} (median norm {d['grad1_median']:.2e})")
            if "blind" in d:
                line += f"; penetrating at waypoint 1 {d['penetrates1']}, of them with the boxes blind {d['blind']}"
            print(line)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"folder": str(a.folder), "groups": res, "rows": rows,
                                      "provenance": provenance()}, indent=1) + "\n")
        print(f"wrote {a.json}")
    return 0


def paired_by_bin(rows: list[dict], other: dict) -> list[dict]:
    """Per bin of BINS_CM3, on the rows' problems that `other` ({(set, index): solved}) also scored: n, both
    success rates, the discordant pairs and the exact McNemar p."""
    from paired_compare import mcnemar_p  # experiments/ is on the path (above)

    out = []
    for i, hi in enumerate(BINS_CM3):
        lo = -1.0 if i == 0 else BINS_CM3[i - 1]
        b = [r for r in rows if lo < r["iv0_cm3"] <= hi and (r["set"], r["index"]) in other]
        mine = sum(r["solved"] for r in b)
        theirs = sum(other[(r["set"], r["index"])] for r in b)
        only_mine = sum(r["solved"] and not other[(r["set"], r["index"])] for r in b)
        only_theirs = sum(other[(r["set"], r["index"])] and not r["solved"] for r in b)
        out.append({"bin": bin_label(i), "n": len(b), "pct": 100.0 * mine / len(b) if b else None,
                    "other_pct": 100.0 * theirs / len(b) if b else None, "only_this": only_mine,
                    "only_other": only_theirs, "mcnemar_p": mcnemar_p(only_mine, only_theirs)})
    return out


def _all_starts(a, ap, command: str) -> int:
    """--all-starts: the start's overlap (failure_anatomy.start_overlaps, the measure its anatomy bins in terciles)
    for every scored record of a.folder, success tabulated by it in litres and paired with --against."""
    from socdiff_jax import evaluate as ev
    from socdiff_jax.provenance import provenance
    from socdiff_jax.scene import io

    got = list(set_records(ap, a, trajectories=False))
    ivs = start_overlaps([spec for _, _, spec in got])
    rows = [{"set": s, "index": r["index"], "scene_type": r["scene_type"], "iv0_cm3": CM3 * float(iv0),
             "solved": bool(r.get("success_paper")), "bloat": aabb_bloat(io.to_problem(spec).scene)}
            for (s, r, spec), iv0 in zip(got, ivs)]
    if not rows:
        ap.error(f"{a.folder}: no scored record")
    res = by_start_overlap(rows)
    paired = {}
    for item in a.against:
        label, eq, folder = item.partition("=")
        if not eq or not label or not folder:
            ap.error(f"--against {item!r}: expected LABEL=FOLDER")
        other = {}
        for s in sorted({r["set"] for r in rows}):
            d = pathlib.Path(folder) / s
            if d.is_dir():
                other.update({(s, r["index"]): bool(r.get("success_paper")) for r in ev.read_results(d)
                              if not r.get("error")})
        if not other:
            ap.error(f"--against {folder}: no scored record in any of the sets")
        paired[label] = {"folder": folder, "bins": paired_by_bin(rows, other)}
    lines = [f"# Success by the start's box overlap ({a.folder})", "",
             ("Generated by `experiments/start_overlap.py --all-starts`: iv0 = summed overlap volume of the robot's "
              "link boxes at the start with the raw obstacle AABBs (what the guidance costs see at t = 0); success "
              "by the paper's criterion."), "",
             "| set | " + " | ".join(bin_label(i) for i in range(len(BINS_CM3))) + " |",
             "|---|" + "---|" * len(BINS_CM3)]
    for name, table in res.items():
        lines.append(f"| {name} | " + " | ".join(f"{b['pct']:.1f}% of {b['n']}" if b["n"] else "-" for b in table) + " |")
    lines += ["", ("The scenes' obstacle AABBs take this many times the obstacles' own volume (median of the problems in "
                   "each bin, all sets; rotated obstacles make the boxes larger than the obstacles): ")
              + ", ".join(f"{b['bin']} {b['bloat_median']:.1f}x" for b in res["all"] if "bloat_median" in b) + "."]
    for label, p in paired.items():
        lines += ["", (f"Paired with {label} (`{p['folder']}`) on the problems both scored: this folder's success / "
                       f"{label}'s, the discordant pairs (solved by this folder alone / by {label} alone) and the "
                       "exact McNemar p."), "", "| start overlap | n | this % | other % | only this | only other | p |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {b['bin']} | {b['n']} | " + (f"{b['pct']:.1f} | {b['other_pct']:.1f}" if b["n"] else "- | -")
                  + f" | {b['only_this']} | {b['only_other']} | {b['mcnemar_p']:.2g} |" for b in p["bins"]]
    md = "\n".join(lines) + "\n"
    print(md)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        # no per-problem rows: 5,400 of them would add about 0.5 MB a file, and a rerun takes about a minute
        a.json.write_text(json.dumps({"folder": str(a.folder), "bins_cm3": list(BINS_CM3[:-1]), "by_set": res,
                                      "paired": paired, "command": command, "provenance": provenance()},
                                     indent=1) + "\n")
        a.json.with_suffix(".md").write_text(md)
        print(f"wrote {a.json} and {a.json.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
