"""bench_plan.py's throughput comparison: each run's problems against the first run's, problem by problem."""
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_plan


def _row(P, chain, outcomes):
    return {"P": P, "batch_chain": chain,
            "outcomes": [{"index": i, "success": s, "start_step": t, "chosen": c} for i, s, t, c in outcomes]}


def test_agreement_counts_problem_by_problem_against_the_first_row_of_the_same_p():
    ref = _row(8, "while", [(0, True, 230, 5), (1, False, 200, 0), (2, True, 240, 7)])
    other = _row(8, "lockstep", [(2, True, 241, 7), (0, True, 230, 9), (5, True, 100, 1)])  # 5: not in ref
    single = _row(1, "auto", [(0, False, 1, 1)])  # other keys: compared with itself only
    a = bench_plan.agreement([ref, single, other])
    assert a[1]["problems"] == 1 and a[1]["against"] == "auto" and a[1]["same_verdict"] == 1
    a = [a[0], a[2]]
    assert a[0] == {"P": 8, "batch_chain": "while", "against": "while", "problems": 3, "same_start_step": 3, "start_step_max_abs_diff": 0,
                    "same_verdict": 3, "same_chosen": 3, "successes": 2, "successes_ref": 2}
    assert a[1] == {"P": 8, "batch_chain": "lockstep", "against": "while", "problems": 2, "same_start_step": 1,
                    "start_step_max_abs_diff": 1, "same_verdict": 2, "same_chosen": 1, "successes": 2,
                    "successes_ref": 2}
    assert bench_plan.agreement([]) == []
