"""The planned hybrid expert's fast kernels give the numbers of the code they replace, bit for bit
(benchmarks/check_hybrid_kernels.py: the follower's pose error and Jacobian against
hybrid_expert.gripper_error_and_jacobian, the arm repulsion's tail-reusing finite differences against
_penalty_and_grad, the OMPL callbacks' context-buffer checks against GripperChecker's)."""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import check_hybrid_kernels  # noqa: E402


def test_fast_kernels_match_their_references(capsys):
    assert check_hybrid_kernels.main(["--n", "400"]) == 0
    out = capsys.readouterr().out
    # every check ran and saw both branches (a check that tested nothing would pass vacuously)
    assert "0 of 400 differ" in out and "arm repulsion: 0 of" in out and "gripper state checks: 0 of" in out
    assert "(0 with a positive penalty)" not in out and "(0 free states" not in out and "0 colliding poses" not in out


def test_rotvec_near_pi_of_slightly_off_orthonormal_rotations():
    """A turn of pi (or just short of it) whose matrix is orthonormal only to about 1e-8, as the FK's are:
    arccos of the trace said pi - 2e-4 there and the general formula gave a vector of about 1e-3 rad."""
    import numpy as np

    from socdiff_jax.data.hybrid_expert import _axis_angle, _rotvec

    rng = np.random.default_rng(0)
    for n in range(600):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        short = [0.0, abs(rng.normal(0, 1e-4)), abs(rng.normal(0, 1e-2)), rng.uniform(0, 3.1)][n % 4]
        R = _axis_angle(axis * (np.pi - short)) + rng.normal(0, 1e-8, (3, 3))
        v = _rotvec(R)
        assert np.abs(_axis_angle(v) - R).max() < 1e-5, (n, short, v)
        if short == 0.0:
            assert abs(np.linalg.norm(v) - np.pi) < 1e-6 and abs(abs(v @ axis) - np.pi) < 1e-5


def test_solve_stops_a_planner_that_ignores_its_termination_condition(monkeypatch):
    """OMPL 2.0.1's AORRTC once ran past 1,000,000 checks against a 50,000-check budget and a 1 s limit, ignoring
    its termination condition. Here the condition never fires (patched), so only the checker's hard stop at twice
    the budget (ChecksExhausted, raised through OMPL) ends the solve; the planner's solution is kept."""
    import math

    from ompl import base as ob
    from ompl import geometric as og

    from socdiff_jax.data import hybrid_planned as hp

    cfg = hp.HybridPlannedConfig(check_budget=500, time_limit=60.0)
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0.0)
    bounds.setHigh(1.0)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    count = [0, math.inf]
    ss.setStateValidityChecker(hp._counted(lambda s: not (0.45 < s[0] < 0.55 and s[1] < 0.8))(count))  # a wall
    s0, s1 = space.allocState(), space.allocState()
    s0[0], s0[1], s1[0], s1[1] = 0.1, 0.1, 0.9, 0.9
    ss.setStartAndGoalStates(s0, s1)
    monkeypatch.setattr(ob, "plannerOrTerminationCondition",
                        lambda a, b: ob.PlannerTerminationCondition(lambda: False))
    assert hp._solve_quiet(ob, og, ss, ss.getSpaceInformation(), count, cfg) is True
    assert count[0] == 2 * cfg.check_budget + 1 and count[1] == math.inf  # stopped by the checker, limit reset
