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
    assert a[0] == {"P": 8, "batch_chain": "while", "against": "while", "sample_steps": 0, "check_workers": 0, "problems": 3, "same_start_step": 3, "start_step_max_abs_diff": 0,
                    "same_verdict": 3, "same_chosen": 3, "successes": 2, "successes_ref": 2}
    assert a[1] == {"P": 8, "batch_chain": "lockstep", "against": "while", "sample_steps": 0, "check_workers": 0, "problems": 2, "same_start_step": 1,
                    "start_step_max_abs_diff": 1, "same_verdict": 2, "same_chosen": 1, "successes": 2,
                    "successes_ref": 2}
    assert bench_plan.agreement([]) == []


def test_agreement_keeps_chain_lengths_apart():
    """A respaced chain (--sample-steps) draws other samples: it is compared with the first row of its own S."""
    full = dict(_row(8, "lockstep", [(0, True, 230, 5)]), sample_steps=0)
    short = dict(_row(8, "lockstep", [(0, False, 28, 3)]), sample_steps=32)
    short2 = dict(_row(8, "while", [(0, False, 28, 3)]), sample_steps=32)
    a = bench_plan.agreement([full, short, short2])
    assert [r["sample_steps"] for r in a] == [0, 32, 32]
    assert a[1]["against"] == "lockstep" and a[1]["same_chosen"] == 1 and a[1]["successes_ref"] == 0
    assert a[2]["against"] == "lockstep" and a[2]["same_start_step"] == 1


def test_planner_respaces_the_chain_and_scales_the_detector():
    from socdiff_jax import guidance
    from socdiff_jax import planner as planner_lib

    cfg = planner_lib.PlannerConfig(guidance=guidance.GuidanceConfig(K=8))
    p, c = bench_plan._planner(None, cfg, 0)
    T = int(p.schedule.T)
    assert c is cfg and c.guidance.sample_steps == 0
    p32, c32 = bench_plan._planner(None, cfg, 32)
    r = T / 32
    assert c32.guidance.sample_steps == 32 and p32.cfg.guidance.sample_steps == 32
    assert abs(c32.guidance.gamma - cfg.guidance.gamma ** r) < 1e-12
    assert abs(c32.guidance.epsilon_rel - cfg.guidance.epsilon_rel * r) < 1e-12
    _, cT = bench_plan._planner(None, cfg, T)  # S = T is the default chain
    assert cT.guidance.sample_steps == 0
    import pytest
    with pytest.raises(SystemExit, match="exceeds"):
        bench_plan._planner(None, cfg, T + 1)
    with pytest.raises(SystemExit, match=">= 2"):
        bench_plan._planner(None, cfg, 1)


def test_latency_parts_figure_reads_each_latency_entry(tmp_path):
    import json

    import plot_latency_parts

    lat = {"median_ik_s": 0.05, "median_chain_s": 0.5, "median_check_s": 0.02, "median_total_s": 0.571}
    res = {"card": "gpu: X", "date": "2026-12-24T00:00", "commit": "abc", "k": 500,
           "latency": [dict(lat), dict(lat, chain_steps=32, median_chain_s=0.06, ik_device="cpu")]}
    rows = plot_latency_parts.bars(res)
    assert [r["label"] for r in rows] == ["256 steps", "32 steps\nIK on cpu"]
    assert rows[1]["chain"] == 0.06 and rows[0]["total"] == 0.571
    f = tmp_path / "r.json"
    f.write_text(json.dumps(res))
    assert plot_latency_parts.main([str(f), "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 1000
    import pytest

    f.write_text(json.dumps({"throughput": []}))
    with pytest.raises(SystemExit, match="no latency"):
        plot_latency_parts.main([str(f)])
