"""The first segment of returned trajectories: how far waypoint 1 sits from the pinned start, and where it goes.

Session 22's failure anatomy found that most failures that collide leaving the start do so in the very first
segment (waypoint 0 -> 1). This script reads evaluation records that keep their chosen trajectory
(`evaluate(save_trajectories=True)`, SOCDIFF_SAVE_TRAJ=1 on the device) and asks, per record:
  step0       the joint-space length of segment 0 (rad, L2 over the 7 joints) and its largest joint change,
  ratio       step0 over the median length of the trajectory's other segments (1 = an ordinary segment),
  ee0         the right_gripper's displacement along segment 0 (m),
  clear0/1    the mesh clearance of the moving robot to the nearest obstacle at waypoints 0 and 1
              (`check.MeshChecker.env_clearance`, capped at --cap; negative = penetration),
  at          for a first collision in segment 0, its fractional position along the segment,
grouped as "first" (failed, first collision in segment 0), "other" (failed elsewhere) and "solved".

It answers two questions: is waypoint 1 a jump (ratio >> 1, so the check's interpolation crosses space the
guide never saw), and does waypoint 1 move towards the obstacle (clear1 < clear0) or into it (clear1 < 0).

Usage: python experiments/first_segment.py FOLDER [--sets hybrid,global,both] [--testsets DIR] [--cap 0.05]
       [--json OUT] [--out PNG]    (FOLDER holds <set>/ evaluation folders whose records keep "trajectory")
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))
from failure_anatomy import (  # (the sets' records and problems, checked)
    set_arguments,
    set_records,
)

GROUPS = ("first", "other", "solved")


def group(rec: dict) -> str:
    """"solved" (paper's criterion), "first" (failed with the first collision in segment 0) or "other"."""
    if rec.get("success_paper"):
        return "solved"
    fc = rec.get("first_collision")
    return "first" if fc and int(fc["waypoint"]) == 0 else "other"


def segment_stats(traj: np.ndarray) -> dict:
    """(H, 7) trajectory -> segment 0's joint-space length (rad), largest joint change and its ratio to the
    median length of the other segments."""
    traj = np.asarray(traj, np.float64)
    if traj.ndim != 2 or traj.shape[0] < 3 or traj.shape[1] != 7:
        raise ValueError(f"segment_stats: trajectory must be (H >= 3, 7), got {traj.shape}")
    seg = np.linalg.norm(np.diff(traj, axis=0), axis=1)
    med = float(np.median(seg[1:]))
    return {"step0_rad": float(seg[0]), "step0_max_joint_rad": float(np.abs(traj[1] - traj[0]).max()),
            "median_step_rad": med, "ratio": float(seg[0] / med) if med > 0 else float("inf")}


def _summ(x) -> dict:
    x = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if x.size == 0:
        return {"n": 0}
    q = np.quantile(x, [0.1, 0.5, 0.9])
    return {"n": int(x.size), "p10": float(q[0]), "median": float(q[1]), "p90": float(q[2])}


def analyse(rows: list[dict]) -> dict:
    """Per-group summaries of the per-record rows (`main` builds them)."""
    out = {}
    for g in GROUPS:
        rs = [r for r in rows if r["group"] == g]
        d = {"n": len(rs)}
        for k in ("step0_rad", "step0_max_joint_rad", "median_step_rad", "ratio", "ee0_m", "clear0_m",
                  "clear1_m", "at"):
            d[k] = _summ([r.get(k) for r in rs])
        with_cl = [r for r in rs if r.get("clear0_m") is not None]
        if with_cl:
            d["closer_at_1"] = sum(r["clear1_m"] < r["clear0_m"] for r in with_cl)
            d["waypoint1_penetrates"] = sum(r["clear1_m"] < 0 for r in with_cl)
            d["start_penetrates"] = sum(r["clear0_m"] < 0 for r in with_cl)
        out[g] = d
    return out


def main(argv=None) -> int:
    ap = set_arguments(argparse.ArgumentParser(description=__doc__.splitlines()[0]))
    ap.add_argument("--cap", type=float, default=0.05, help="clearance cap (m); 0 skips the clearances")
    ap.add_argument("--json", type=pathlib.Path, default=None)
    ap.add_argument("--out", type=pathlib.Path, default=None, help="figure (PNG)")
    a = ap.parse_args(argv)
    if a.cap < 0:
        ap.error("--cap must be >= 0")
    import jax
    import jax.numpy as jnp

    from socdiff_jax.check import MeshChecker
    from socdiff_jax.provenance import provenance
    from socdiff_jax.robot.kinematics import frame_pose, load_robot
    from socdiff_jax.scene import io

    robot = load_robot()
    ee = jax.jit(lambda q: frame_pose(robot, q)[:3, 3])
    rows = []
    for s, r, spec in set_records(ap, a, trajectories=True):
        traj = np.asarray(r["trajectory"], np.float64)
        row = {"set": s, "index": r["index"], "scene_type": r["scene_type"], "group": group(r),
               **segment_stats(traj),
               "start_pinned_rad": float(np.abs(traj[0] - np.asarray(spec.start, np.float64)).max()),
               "ee0_m": float(np.linalg.norm(np.asarray(ee(jnp.asarray(traj[1], jnp.float32)))
                                             - np.asarray(ee(jnp.asarray(traj[0], jnp.float32)))))}
        fc = r.get("first_collision")
        if row["group"] == "first":
            row["at"] = float(fc["position"])
            row["pair"] = fc.get("pair")
        if a.cap:
            mc = MeshChecker(io.to_problem(spec).scene)
            row["clear0_m"], _ = mc.env_clearance(traj[0], a.cap)
            row["clear1_m"], _ = mc.env_clearance(traj[1], a.cap)
        rows.append(row)
    if not rows:
        ap.error(f"{a.folder}: no record keeps a trajectory (plan with save_trajectories=True)")
    res = analyse(rows)
    for g in GROUPS:
        d = res[g]
        if not d["n"]:
            continue
        line = (f"{g}: n {d['n']}, step0 {d['step0_rad']['median']:.3f} rad (median; segments "
                f"{d['median_step_rad']['median']:.3f}), ratio p10/50/90 {d['ratio']['p10']:.2f} / "
                f"{d['ratio']['median']:.2f} / {d['ratio']['p90']:.2f}, ee0 {100 * d['ee0_m']['median']:.1f} cm")
        if "closer_at_1" in d:
            line += (f"; waypoint 1 closer than the start {d['closer_at_1']}, penetrating {d['waypoint1_penetrates']}"
                     f", start penetrating {d['start_penetrates']}")
        if g == "first":
            line += f"; collision at {d['at']['median']:.2f} of the segment (median)"
        print(line)
    unpinned = [r for r in rows if r["start_pinned_rad"] > 1e-5]
    print(f"starts not pinned (> 1e-5 rad off): {len(unpinned)} of {len(rows)}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"folder": str(a.folder), "cap_m": a.cap, "groups": res,
                                      "unpinned": len(unpinned), "rows": rows, "provenance": provenance()},
                                     indent=1, default=str) + "\n")
        print(f"wrote {a.json}")
    if a.out:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(1, 2 if a.cap else 1, figsize=(10 if a.cap else 5, 3.6), squeeze=False)
        bins = np.linspace(0, max(4.0, float(np.quantile([r["ratio"] for r in rows], 0.98))), 30)
        for g in GROUPS:
            x = [r["ratio"] for r in rows if r["group"] == g]
            if x:
                ax[0, 0].hist(x, bins=bins, histtype="step", density=True, label=f"{g} ({len(x)})")
        ax[0, 0].set_xlabel("segment 0 length / median segment length")
        ax[0, 0].set_ylabel("density")
        ax[0, 0].legend()
        if a.cap:
            for g in GROUPS:
                x = [1000 * r["clear0_m"] for r in rows if r["group"] == g]
                y = [1000 * r["clear1_m"] for r in rows if r["group"] == g]
                if x:
                    ax[0, 1].scatter(x, y, s=8, alpha=0.6, label=g)
            lim = 1000 * a.cap
            ax[0, 1].plot([-5, lim], [-5, lim], "k:", lw=0.8)
            ax[0, 1].set_xlabel("clearance at the start (mm, capped)")
            ax[0, 1].set_ylabel("clearance at waypoint 1 (mm, capped)")
            ax[0, 1].legend()
        fig.suptitle(f"first segment: {a.folder.name}", fontsize=9)
        fig.tight_layout()
        a.out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.out, dpi=130)
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
