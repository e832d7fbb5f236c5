"""Batch evaluation with the report's FK on the device (JAX, as before session 32) against the host's numpy FK.

Usage: python benchmarks/ab_report_fk.py --set data/testsets/v2/global.h5 --out benchmarks/results/ab_fk_X.json
    [--model DIR] [--n 16] [--k 500] [--steps 32] [--P 8] [--repeats 2] [--bucket 16] [--ik-device default|cpu]

`evaluate` scores chunk c's records (`check_problem`: the mesh check, the final gripper pose) after chunk c+1's
chain is dispatched. Until session 32 that pose came from a jitted JAX FK on the default device, so the first record
of each chunk waited for chunk c+1's whole chain before the loop could launch chunk c+2 (NOTES row 28). One compiled
planner plans the same n problems (spread over the set) with `check.report.right_gripper_pose` as it was (JAX,
rebuilt here) and as it is (numpy, float64), alternated `repeats` times after a cold pass: wall time of each pass,
and every record's verdicts, which must agree (the two FKs differ by about 1e-6 m).
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile

import jax
import numpy as np

from socdiff_jax import evaluate as ev
from socdiff_jax.check import report
from socdiff_jax.provenance import provenance

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import ab_common  # benchmarks/, beside this script

VERDICTS = ("success_paper", "success_mpinets", "in_target_volume", "within_1cm", "within_15deg", "collision_free")


def jax_right_gripper_pose():
    """The report's FK before session 32: a jitted float32 JAX FK on the default device."""
    from socdiff_jax.robot import kinematics

    robot = kinematics.load_robot()
    fk = jax.jit(lambda q: kinematics.frame_pose(robot, q, "right_gripper"))
    return lambda q: np.asarray(fk(np.asarray(q, np.float32)), np.float64)


def passes(p, problems, P: int, repeats: int, bucket: int) -> list[dict]:
    """A cold pass, then `repeats` alternations of a pass with the device FK and one with the host FK."""
    forms = {"device_fk": jax_right_gripper_pose(), "host_fk": report.right_gripper_pose}
    rows = []
    try:
        with tempfile.TemporaryDirectory() as d:
            rows.append({"variant": "cold", "wall_s": ab_common.timed_pass(p, problems, pathlib.Path(d) / "cold", P,
                                                                           bucket)[0]})
            for rep in range(repeats):
                for name, fk in forms.items():
                    report.right_gripper_pose = fk
                    wall, recs = ab_common.timed_pass(p, problems, pathlib.Path(d) / f"{name}{rep}", P, bucket)
                    rows.append({"variant": name, "rep": rep, "wall_s": wall, "problems_per_s": len(problems) / wall,
                                 "verdicts": [[bool(r[k]) for k in VERDICTS] for r in recs],
                                 "position_error_m": [r["position_error_m"] for r in recs]})
                    print(json.dumps({k: v for k, v in rows[-1].items() if k in ("variant", "rep", "wall_s",
                                                                                  "problems_per_s")}), flush=True)
    finally:
        report.right_gripper_pose = forms["host_fk"]
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ab_common.add_batch_args(ap, repeats=2)
    a = ab_common.parse_batch_args(ap, argv)
    p = ab_common.batch_planner(a)
    problems = ev.load_problems(a.set, a.n, select="spread")
    rows = passes(p, problems, a.P, a.repeats, a.bucket)
    warm = [r for r in rows if r["variant"] != "cold"]
    same = len({json.dumps(r["verdicts"]) for r in warm}) == 1
    pos = np.array([r["position_error_m"] for r in warm], float)
    med = {v: float(np.median([r["wall_s"] for r in warm if r["variant"] == v])) for v in ("device_fk", "host_fk")}
    res = dict(provenance(), set=a.set, n=len(problems), k=a.k, chain_steps=a.steps or int(p.schedule.T), P=a.P,
               repeats=a.repeats, bucket=a.bucket, kernel=a.kernel, kernel_slice=a.kernel_slice, ik_device=a.ik_device,
               cores=os.cpu_count(), rows=rows, same_verdicts_every_pass=same,
               position_error_max_abs_diff_m=float(np.max(np.abs(pos - pos[0]))), median_wall_s=med,
               speedup_host_fk=med["device_fk"] / med["host_fk"])
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1, default=str))
    print(json.dumps({k: res[k] for k in ("same_verdicts_every_pass", "position_error_max_abs_diff_m", "median_wall_s",
                                          "speedup_host_fk")}))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
