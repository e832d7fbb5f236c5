"""benchmarks/ab_check_workers.py: one compiled planner, checks here and in workers, alternated, same choices."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np
from script_module import load
from tiny_model import tiny_loaded_model

from socdiff_jax import guidance, planner
from socdiff_jax.robot import panda
from socdiff_jax.scene import io

ab = load("benchmarks/ab_check_workers.py")


def _spec(box_x, goal_offset):
    goal = panda.NEUTRAL.copy()
    goal[0] += goal_offset
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(),
        goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=goal,
        target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])),
        cuboid_centers=np.array([[box_x, 0.3, 0.45]]), cuboid_dims=np.array([[0.15, 0.15, 0.15]]),
        cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))


def test_alternated_passes_share_the_compiled_chain_and_choose_alike():
    cfg = planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=4, clip_x0=True, w=0.5, start=8), horizon=8,
                                check_workers=1)
    p = planner.Planner(cfg=cfg, model=tiny_loaded_model(8, 8))
    q = p.with_host(check_workers=0)  # what ab_check_workers.main builds
    specs = [_spec(x, g) for x, g in ((0.45, 0.6), (0.35, -0.5), (0.6, 0.9), (0.5, 0.3))]
    try:
        rows = ab.passes(p, q, specs, P=2, repeats=1, bucket=8)
        assert p._pool is not None and q._pool is None  # the pool variant used workers, the other none
    finally:
        p.close()
    assert [r["variant"] for r in rows] == ["cold", "workers", "here"]
    # one compile in all: q's chains are p's jitted functions, and the two share one trace count
    assert p.trace_count == q.trace_count == 1 and q._chain_batch_jit is p._chain_batch_jit
    warm = rows[1:]
    assert warm[0]["chosen"] == warm[1]["chosen"] and len(warm[0]["chosen"]) == 4
    assert all(r["wall_s"] > 0 and r["check_s_sum"] > 0 for r in warm)


def test_report_fk_passes_agree_and_restore_the_host_fk():
    from socdiff_jax.check import report

    fk = load("benchmarks/ab_report_fk.py")
    host = report.right_gripper_pose
    cfg = planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=4, clip_x0=True, w=0.5, start=8), horizon=8)
    p = planner.Planner(cfg=cfg, model=tiny_loaded_model(8, 8))
    specs = [_spec(x, g) for x, g in ((0.45, 0.6), (0.35, -0.5), (0.6, 0.9), (0.5, 0.3))]
    rows = fk.passes(p, specs, P=2, repeats=1, bucket=8)
    assert report.right_gripper_pose is host  # put back
    assert [r["variant"] for r in rows] == ["cold", "device_fk", "host_fk"]
    a, b = rows[1], rows[2]
    assert a["verdicts"] == b["verdicts"] and len(a["verdicts"]) == 4
    np.testing.assert_allclose(a["position_error_m"], b["position_error_m"], atol=2e-6)
    q = panda.NEUTRAL.copy()
    np.testing.assert_allclose(fk.jax_right_gripper_pose()(q), host(q), atol=2e-6)  # the old FK, rebuilt


def test_kernel_skip_passes_plan_alike_with_and_without_the_skip():
    """benchmarks/ab_kernel_skip.py: two planners (the interpreted kernel, its gradient pass in full and skipping
    dead blocks), a cold pass each and alternated warm ones, the same choices on every problem."""
    from socdiff_jax import costs

    skip = load("benchmarks/ab_kernel_skip.py")
    planners = {}
    for name, s in (("full", False), ("skip_dead", True)):
        cfg = planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=4, clip_x0=True, w=0.5, start=8), horizon=8,
                                    costs=costs.CostConfig(kernel="interpret", kernel_skip_dead=s), check_workers=0)
        planners[name] = planner.Planner(cfg=cfg, model=tiny_loaded_model(8, 8))
    specs = [_spec(x, g) for x, g in ((0.45, 0.6), (0.35, -0.5))]
    rows = skip.passes(planners, specs, P=2, repeats=1, bucket=8)
    assert [(r["variant"], bool(r.get("cold"))) for r in rows] == [("full", True), ("skip_dead", True),
                                                                 ("full", False), ("skip_dead", False)]
    warm = rows[2:]
    assert warm[0]["choices"] == warm[1]["choices"] and len(warm[0]["choices"]) == 2
    np.testing.assert_allclose(warm[0]["costs"], warm[1]["costs"], rtol=1e-5)
    assert all(r["wall_s"] > 0 for r in warm)
