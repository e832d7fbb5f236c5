"""experiments/record_agreement.py: hand-counted agreement of two runs' records, same chunk only."""
import json

import pytest
import script_module

agr = script_module.load("experiments/record_agreement.py")


def _rec(d, chunk, ok, start, cand, cost):
    return {"digest": d, "chunk": chunk, "success_paper": ok, "start_step": start, "candidate_index": cand,
            "cost": cost}


def test_agreement_counts_by_hand():
    a = {"p": _rec("p", 0, True, 200, 3, 1.0), "q": _rec("q", 0, True, 210, 4, 2.0),
         "r": _rec("r", 1, False, 220, 5, 4.0), "s": _rec("s", 2, True, 230, 6, 1.0)}
    b = {"p": _rec("p", 0, True, 200, 3, 1.0), "q": _rec("q", 0, False, 211, 9, 3.0),
         "r": _rec("r", 1, False, 220, 7, 2.0), "s": _rec("s", 3, True, 230, 6, 1.0)}  # s: another chunk
    r = agr.agreement(a, b)
    assert (r["n"], r["other_chunk"], r["same_start_step"], r["same_verdict"], r["same_candidate"],
            r["same_cost_bits"]) == (3, 1, 2, 2, 1, 1)
    assert (r["start_step_abs_diff_median"], r["start_step_abs_diff_p90"]) == (0, 0)  # 0, 1, 0: p90 of 3 is the 2nd
    assert r["cost_rel_diff_median"] == pytest.approx(1 / 3) and r["cost_rel_diff_max"] == pytest.approx(1.0)
    assert (r["success_a"], r["success_b"], r["only_a"], r["only_b"]) == (2, 1, 1, 0)


def test_main_writes_both_files_and_refuses_disjoint_runs(tmp_path):
    from socdiff_jax import evaluate as ev

    for name, cost in (("a", 1.0), ("b", 1.5)):
        folder = tmp_path / name / "global"
        folder.mkdir(parents=True)
        (folder / "results_0000.jsonl").write_text(json.dumps(
            {"format": ev.RESULT_FORMAT, "index": 0, "error": None, **_rec("x", 0, True, 200, 1, cost)}) + "\n")
    assert agr.main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "o")]) == 0
    r = json.loads((tmp_path / "o" / "agreement.json").read_text())
    assert r["all"]["n"] == 1 and r["all"]["same_cost_bits"] == 0 and "| all | 1 | 1 | 0 / 0 | 1 | 1 | 0 |" in (
        tmp_path / "o" / "agreement.md").read_text()
    with pytest.raises(SystemExit):
        agr.main([str(tmp_path / "a"), str(tmp_path / "nothing"), "--out", str(tmp_path / "o2")])
