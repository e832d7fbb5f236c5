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
