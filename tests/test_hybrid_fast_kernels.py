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
