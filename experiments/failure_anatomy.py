"""Where the planner's failures happen: the first collision's place along the trajectory, and the start's boxes.

For each failed problem of an evaluation (paper's criterion), the record's `first_collision` names the segment
of the returned candidate where the mesh check first found contact. This script sorts the failures into
  start   the first collision within the first `--edge` segments (leaving the start),
  goal    within the last `--edge` segments (reaching the goal configuration),
  middle  anywhere else,
  self    a self-collision first,
  limits  no collision, only outside the joint limits,
and, for every problem of the sets, computes the overlap volume of the robot's link boxes (the AABBs the costs
use) with the obstacles' at the start configuration: if the boxes already overlap at the pinned start, the
swept-volume guide cannot tell a safe way out from an unsafe one. Success is reported by that start overlap,
and by the start's mesh clearance: the distance from the moving robot's meshes to the nearest obstacle at the
start configuration (`check.MeshChecker.env_clearance`, capped at `--cap`), in fixed bins, with how many of the
failures that collide leaving the start fall in each bin, how many of them collide in the very first segment,
and how many with the start's nearest pair (robot geom and obstacle) or its nearest obstacle.

With --against OTHER (another run of the same sets, e.g. the unguided chain) it also counts, on the problems
both runs scored, how each of OTHER's failure zones fares here ("start -> solved": OTHER failed leaving the
start, this run solved it).

Usage: python experiments/failure_anatomy.py FOLDER [--sets hybrid,global,both] [--testsets DIR]
       [--waypoints 50] [--edge 3] [--cap 0.05] [--out PNG] [--json OUT] [--against OTHER]
       (FOLDER and OTHER hold <set>/ evaluation folders)
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ZONES = ("start", "middle", "goal", "self", "limits")
OVERLAP_BINS = ("clear", "low", "mid", "high")
#: Mesh clearance bins at the start (m): under 2 mm (touching, or penetrating by the narrow phases' margin),
#: 2-10 mm, 10-25 mm and 25 mm or more.
CLEARANCE_EDGES_M = (0.002, 0.010, 0.025)
CLEARANCE_BINS = ("<2mm", "2-10mm", "10-25mm", ">=25mm")


def overlap_edges(values) -> tuple[float, float]:
    """Tercile edges of the positive start overlaps (the bins low / mid / high; zero is "clear")."""
    pos = np.asarray([v for v in values if v > 0], float)
    if pos.size == 0:
        return (0.0, 0.0)
    lo, hi = np.quantile(pos, [1 / 3, 2 / 3])
    return float(lo), float(hi)


def overlap_bin(v: float, edges: tuple[float, float]) -> str:
    if v <= 0:
        return "clear"
    return "low" if v <= edges[0] else "mid" if v <= edges[1] else "high"


def clearance_bin(v: float) -> str:
    """The CLEARANCE_BINS label of a start clearance in m."""
    return CLEARANCE_BINS[int(np.searchsorted(CLEARANCE_EDGES_M, v, side="right"))]


def zone(rec: dict, waypoints: int = 50, edge: int = 3) -> str | None:
    """The failure zone of one record (None for a success or an errored record)."""
    if rec.get("error") or rec.get("success_paper"):
        return None
    fc = rec.get("first_collision")
    if not fc:
        return "limits"
    if fc.get("kind") == "self":
        return "self"
    w = int(fc["waypoint"])  # the segment w -> w + 1 of waypoints 0 .. waypoints - 1
    if w < edge:
        return "start"
    if w >= waypoints - 1 - edge:
        return "goal"
    return "middle"


def transitions(records_a: list[dict], records_b: list[dict], waypoints: int = 50, edge: int = 3) -> dict:
    """On the problems both runs scored (matched by digest): {"B zone -> A zone": count} where either failed
    ("solved" for a success), e.g. how many of B's start failures A solves."""
    za = {r["digest"]: zone(r, waypoints, edge) for r in records_a if not r.get("error")}
    zb = {r["digest"]: zone(r, waypoints, edge) for r in records_b if not r.get("error")}
    out: dict = {}
    for d in sorted(set(za) & set(zb)):
        if za[d] or zb[d]:
            k = f"{zb[d] or 'solved'} -> {za[d] or 'solved'}"
            out[k] = out.get(k, 0) + 1
    return {"n": len(set(za) & set(zb)), "counts": dict(sorted(out.items(), key=lambda kv: -kv[1]))}


def start_overlaps(problems, obstacle_frame: str = "world") -> np.ndarray:
    """Overlap volume (m^3) of the robot's link boxes with the raw obstacle AABBs at each problem's start
    (obstacle_frame "oriented": with each obstacle's own box, as `planner.config_intersection_volume` has it)."""
    import jax
    import jax.numpy as jnp

    from socdiff_jax import costs
    from socdiff_jax.planner import config_intersection_volume
    from socdiff_jax.robot import geometry
    from socdiff_jax.robot.kinematics import load_robot
    from socdiff_jax.scene import io

    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    iv = jax.jit(lambda q, ob: config_intersection_volume(robot, boxes, q, ob, obstacle_frame))
    frames = obstacle_frame == "oriented"
    out = np.zeros(len(problems))
    for i, spec in enumerate(problems):
        p = io.to_problem(spec)
        ob = costs.compact_obstacles(costs.obstacle_aabbs(p.scene, frames), multiple=16)  # three shapes, three compiles
        out[i] = float(iv(jnp.asarray(spec.start, jnp.float32), ob))
    return out


def start_clearances(problems, cap: float = 0.05) -> tuple[np.ndarray, list]:
    """Mesh clearance (m, capped at `cap`) between the moving robot and the obstacles at each problem's start,
    and the nearest (robot geom, obstacle) pair of each (None when nothing is within `cap`)."""
    from socdiff_jax.check import MeshChecker
    from socdiff_jax.scene import io

    got = [MeshChecker(io.to_problem(spec).scene).env_clearance(np.asarray(spec.start, np.float64), cap)
           for spec in problems]
    return np.array([d for d, _ in got]), [p for _, p in got]


def set_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments set_paths reads: FOLDER (of <set>/ evaluation folders), --sets and --testsets (v2 by default)."""
    ap.add_argument("folder", type=pathlib.Path)
    ap.add_argument("--sets", default="hybrid,global,both")
    ap.add_argument("--testsets", type=pathlib.Path, default=ROOT / "data" / "testsets" / "v2")
    return ap


def set_records(ap: argparse.ArgumentParser, a: argparse.Namespace, trajectories: bool):
    """Yield (set name, record, its test-set problem) for every scored record of a.folder's sets (set_arguments'
    namespace); with trajectories=True only records that keep their chosen trajectory. Prints each set's count."""
    from socdiff_jax import evaluate as ev

    for s, d, set_file in set_paths(ap, a.folder, a.sets, a.testsets):
        recs = [r for r in ev.read_results(d) if not r.get("error") and (not trajectories or r.get("trajectory") is not None)]
        specs = {p.extra["testset_row"]: p for p in ev.load_testset(set_file)}
        print(f"{s}: {len(recs)} {'records with a trajectory' if trajectories else 'scored records'}")
        for r in recs:
            yield s, r, specs[r["index"]]


def set_paths(ap: argparse.ArgumentParser, folder: pathlib.Path, sets: str, testsets: pathlib.Path) -> list:
    """[(set name, its evaluation folder, its test-set file)] for the comma-separated `sets`; an argparse error
    (exit 2) for a missing folder or test set."""
    out = []
    for s in [x for x in sets.split(",") if x]:
        d, set_file = folder / s, testsets / f"{s}.h5"
        if not d.is_dir():
            ap.error(f"{d}: not a folder")
        if not set_file.is_file():
            ap.error(f"{set_file}: no such test set")
        out.append((s, d, set_file))
    return out


def _pct(d: dict) -> dict:
    return {k: {"solved": v[0], "n": v[1], "pct": 100.0 * v[0] / v[1]} for k, v in d.items()}


def anatomy(records: list[dict], overlaps: dict, waypoints: int, edge: int, edges: tuple[float, float],
            clearances: dict | None = None, nearest: dict | None = None) -> dict:
    """Failure zones overall and by scene type; success by start overlap bin (`overlap_bin`) and scene type;
    with `clearances` ({index: m}) also success by start clearance bin (`clearance_bin`) per scene type and
    over all ("all"), and the start-zone failures per clearance bin; with `nearest` ({index: (robot geom,
    obstacle) or None}) also how many start failures first collide in segment 0 and with that pair or obstacle."""
    fails = {z: 0 for z in ZONES}
    by_scene: dict = {}
    by_overlap: dict = {}
    by_clear: dict = {}
    start_fails = {b: 0 for b in CLEARANCE_BINS}
    start_how = {"n": 0, "first_segment": 0, "nearest_pair": 0, "nearest_obstacle": 0}
    for r in records:
        if r.get("error"):
            continue
        z = zone(r, waypoints, edge)
        st = r["scene_type"]
        if z is not None:
            fails[z] += 1
            by_scene.setdefault(st, {q: 0 for q in ZONES})[z] += 1
        key = overlap_bin(overlaps[r["index"]], edges)
        cell = by_overlap.setdefault(st, {}).setdefault(key, [0, 0])
        cell[0] += bool(r.get("success_paper"))
        cell[1] += 1
        if clearances is not None:
            cb = clearance_bin(clearances[r["index"]])
            for group in (st, "all"):
                c = by_clear.setdefault(group, {}).setdefault(cb, [0, 0])
                c[0] += bool(r.get("success_paper"))
                c[1] += 1
            start_fails[cb] += z == "start"
        if nearest is not None and z == "start":
            fc, near = r["first_collision"], nearest[r["index"]]
            start_how["n"] += 1
            start_how["first_segment"] += int(fc["waypoint"]) == 0
            start_how["nearest_pair"] += near is not None and set(near) == set(fc["pair"])
            start_how["nearest_obstacle"] += near is not None and near[1] in fc["pair"]
    out = {"failures": fails, "failures_by_scene": by_scene, "overlap_edges_m3": list(edges),
           "success_by_start_overlap": {st: _pct(d) for st, d in by_overlap.items()}}
    if clearances is not None:
        out |= {"clearance_edges_m": list(CLEARANCE_EDGES_M),
                "success_by_start_clearance": {g: _pct({b: d[b] for b in CLEARANCE_BINS if b in d})
                                               for g, d in by_clear.items()},
                "start_failures_by_clearance": start_fails}
    if nearest is not None:
        out["start_failures_how"] = start_how
    return out


def draw(per_set: dict, pooled: dict, out: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = pooled.get("success_by_start_clearance")
    fig, axes = plt.subplots(1, 3 if sc else 2, figsize=(16 if sc else 11, 4.2))
    a, b = axes[0], axes[1]
    sets = list(per_set)
    bottom = np.zeros(len(sets))
    for z in ZONES:
        v = np.array([per_set[s]["failures"][z] for s in sets], float)
        a.bar(sets, v, bottom=bottom, label=z)
        bottom += v
    a.set_ylabel("failed problems")
    a.set_title("first collision of the returned candidate")
    a.legend(fontsize=8)
    so = pooled["success_by_start_overlap"]
    scenes = sorted(so)
    x = np.arange(len(scenes))
    e = pooled["overlap_edges_m3"]
    labels = {"clear": "no overlap", "low": f"<= {e[0] * 1e6:.0f} cm^3", "mid": f"<= {e[1] * 1e6:.0f} cm^3",
              "high": f"> {e[1] * 1e6:.0f} cm^3"}
    wdt = 0.8 / len(OVERLAP_BINS)
    for j, k in enumerate(OVERLAP_BINS):
        pct = [so[s].get(k, {}).get("pct", np.nan) for s in scenes]
        n = [so[s].get(k, {}).get("n", 0) for s in scenes]
        bars = b.bar(x + (j - (len(OVERLAP_BINS) - 1) / 2) * wdt, pct, wdt, label=labels[k])
        for r, m in zip(bars, n):
            b.annotate(f"{m}", (r.get_x() + r.get_width() / 2, r.get_height()), ha="center", va="bottom", fontsize=6)
    b.set_xticks(x, scenes)
    b.set_ylim(50, 103)  # the axis starts at 50: the differences are a few points
    b.set_ylabel("success, paper's criterion (%)")
    b.set_title("by link-box overlap at the start (sets pooled; n above bars)")
    b.legend(fontsize=8, loc="lower left")
    if sc:
        c = axes[2]
        groups = sorted(g for g in sc if g != "all") + ["all"]
        x = np.arange(len(groups))
        wdt = 0.8 / len(CLEARANCE_BINS)
        for j, k in enumerate(CLEARANCE_BINS):
            pct = [sc[g].get(k, {}).get("pct", np.nan) for g in groups]
            n = [sc[g].get(k, {}).get("n", 0) for g in groups]
            bars = c.bar(x + (j - (len(CLEARANCE_BINS) - 1) / 2) * wdt, pct, wdt, label=k)
            for r, m in zip(bars, n):
                c.annotate(f"{m}", (r.get_x() + r.get_width() / 2, r.get_height()), ha="center", va="bottom",
                           fontsize=6)
        c.set_xticks(x, groups)
        c.set_ylim(50, 103)
        c.set_ylabel("success, paper's criterion (%)")
        c.set_title("by mesh clearance at the start (sets pooled)")
        c.legend(fontsize=8, loc="lower left", title="clearance", title_fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = set_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--waypoints", type=int, default=50)
    ap.add_argument("--edge", type=int, default=3, help="segments at each end counted as start / goal")
    ap.add_argument("--cap", type=float, default=0.05, help="start clearance cap (m); 0 skips the clearance")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="figure (PNG)")
    ap.add_argument("--json", type=pathlib.Path, default=None)
    ap.add_argument("--against", type=pathlib.Path, default=None,
                    help="another run's folder (e.g. the unguided chain): zone transitions on the problems both scored")
    a = ap.parse_args(argv)
    if a.waypoints < 2 or not 0 < a.edge < a.waypoints // 2:
        ap.error("--waypoints must be >= 2 and 0 < --edge < waypoints / 2")
    if a.cap < 0 or (a.cap and a.cap <= CLEARANCE_EDGES_M[-1]):
        ap.error(f"--cap must be 0 (no clearance) or above the last bin edge {CLEARANCE_EDGES_M[-1]} m")
    from socdiff_jax import evaluate as ev
    from socdiff_jax.provenance import provenance

    per_set, all_recs, all_ov, all_cl, all_near, against = {}, [], {}, {}, {}, {}
    for s, d, set_file in set_paths(ap, a.folder, a.sets, a.testsets):
        recs = ev.read_results(d)
        probs = ev.load_testset(set_file)
        done = {r["index"] for r in recs}
        rows = [p for p in probs if p.extra["testset_row"] in done]
        ids = [p.extra["testset_row"] for p in rows]
        ov = dict(zip(ids, start_overlaps(rows)))
        cl = near = None
        if a.cap:
            dist, pairs = start_clearances(rows, a.cap)
            cl, near = dict(zip(ids, dist)), dict(zip(ids, pairs))
        per_set[s] = (recs, ov, cl, near)
        if a.against is not None:
            if not (a.against / s).is_dir():
                ap.error(f"{a.against / s}: not a folder")
            against[s] = transitions(recs, ev.read_results(a.against / s), a.waypoints, a.edge)
            print(f"{s} against {a.against} on {against[s]['n']} shared problems (theirs -> ours): "
                  + ", ".join(f"{k} {v}" for k, v in against[s]["counts"].items()))
        all_recs += [dict(r, index=(s, r["index"])) for r in recs]
        all_ov.update({(s, i): v for i, v in ov.items()})
        all_cl.update({(s, i): v for i, v in (cl or {}).items()})
        all_near.update({(s, i): v for i, v in (near or {}).items()})
    edges = overlap_edges(all_ov.values())
    for s, (recs, ov, cl, near) in per_set.items():
        per_set[s] = anatomy(recs, ov, a.waypoints, a.edge, edges, cl, near)
        f = per_set[s]["failures"]
        print(f"{s}: {sum(f.values())} failures of {len(recs)}: " + ", ".join(f"{z} {f[z]}" for z in ZONES))
    pooled = anatomy(all_recs, all_ov, a.waypoints, a.edge, edges, *((all_cl, all_near) if a.cap else (None, None)))
    for st, d in sorted(pooled["success_by_start_overlap"].items()):
        print(f"{st}: " + ", ".join(f"{k} {d[k]['pct']:.1f}% of {d[k]['n']}" for k in OVERLAP_BINS if k in d))
    for g, d in sorted(pooled.get("success_by_start_clearance", {}).items()):
        print(f"clearance {g}: " + ", ".join(f"{k} {d[k]['pct']:.1f}% of {d[k]['n']}" for k in CLEARANCE_BINS if k in d))
    if a.cap:
        print("start failures by clearance: " + ", ".join(f"{k} {v}" for k, v in pooled["start_failures_by_clearance"].items()))
        print("start failures: " + ", ".join(f"{k} {v}" for k, v in pooled["start_failures_how"].items()))
    cmd = "python experiments/failure_anatomy.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if a.out:
        draw(per_set, pooled, a.out, f"{a.folder.parent.name}/{a.folder.name}: failures (paper's criterion) "
             f"and start overlap; edge {a.edge} segments of {a.waypoints - 1}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({**provenance(), "folder": str(a.folder), "waypoints": a.waypoints,
                                      "edge": a.edge, "clearance_cap_m": a.cap or None, "sets": per_set, "pooled": pooled, "command": cmd,
                                      **({"against": str(a.against), "transitions": against} if against else {})},
                                     indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
