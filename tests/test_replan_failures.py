"""experiments/replan_failures.py: seed a folder without the failures, then read the re-plans against the originals."""
import json

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

rf = script_module.load("experiments/replan_failures.py")


def _rec(i, ok, cand=3, cost=1.5, fc=None, **extra):
    return {"format": ev.RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": i, "error": None, "success_paper": ok,
            "success_mpinets": ok, "candidate_index": cand, "cost": cost, "first_collision": fc, **extra}


FC = {"waypoint": 1, "position": 1.5, "pair": ["cuboid0", "panda_hand"], "kind": "env"}


def _folder(root, recs):
    d = root / "both"
    for r in recs:
        ev.write_chunk(d, r["chunk"], [r])
    (d / "run.json").write_text(json.dumps({"meta": {"set": "both"}}))
    (d / "summary.json").write_text(json.dumps({"problems_total": 10, "problems_done": len(recs), "meta": {"set": "both"}}))
    return root


def test_seed_keeps_the_solved_records_and_the_resume_sees_the_rest_missing(tmp_path):
    orig = [_rec(0, True), _rec(1, False, fc=FC), _rec(2, True), dict(_rec(3, False), error="boom")]
    src = _folder(tmp_path / "src", orig)
    assert rf.main(["seed", str(src), str(tmp_path / "dst"), "--sets", "both"]) == 0
    got = ev.read_results(tmp_path / "dst" / "both")
    assert [r["index"] for r in got] == [0, 2] and got == [orig[0], orig[2]]
    assert ev.read_packed(tmp_path / "dst" / "both").keys() == {0, 2}  # chunks 1 and 3 are for the resume
    assert (tmp_path / "dst" / "both" / "run.json").read_text() == (src / "both" / "run.json").read_text()
    summ = json.loads((tmp_path / "dst" / "both" / "summary.json").read_text())
    assert summ["problems_done"] == 2 and summ["problems_total"] == 10 and summ["meta"] == {"set": "both"}
    ss = script_module.load("benchmarks/device/set_shares.py")
    assert ss.remaining_of("both", [tmp_path / "dst"], 1800) == 8  # what the call's set limits read
    with pytest.raises(SystemExit):  # a second seed into the same folder would merge with the first
        rf.main(["seed", str(src), str(tmp_path / "dst"), "--sets", "both"])


def test_compare_takes_waypoint_verdicts_only_from_reproduced_replans(tmp_path):
    orig = [_rec(0, True), _rec(1, False, fc=FC), _rec(2, False, fc=FC), _rec(3, False, fc=FC), _rec(4, True)]
    orig[4]["success_mpinets"] = False  # solved, but misses the goal
    new = [_rec(1, False, fc=FC, success_paper_waypoints=True, success_mpinets_waypoints=True),  # reproduced
           _rec(2, True, cand=7, success_paper_waypoints=True, success_mpinets_waypoints=True)]  # another draw
    # problem 3 was not re-planned (missing)
    c = rf.compare_set(orig, new, 1e-5)
    assert (c["replanned"], c["reproduced"], c["not_reproduced"], c["missing"]) == (2, 1, 1, 1)
    assert c["main_pct"]["success_paper"] == 40.0 and c["main_pct"]["success_mpinets"] == 20.0
    # paper: 2 solved + 1 reproduced free at the waypoints = 60%; up to 2 unknown more
    assert c["waypoints_pct_low"]["success_paper"] == 60.0 and c["waypoints_pct_high"]["success_paper"] == 100.0
    assert c["waypoints_pct_low"]["success_mpinets"] == 40.0
    assert rf.same(orig[1], dict(new[0], cost=1.5 + 1e-7), 1e-5) and not rf.same(orig[1], dict(new[0], cost=1.6), 1e-5)


def test_compare_estimates_unknown_failures_from_the_redraws_that_fail_again(tmp_path):
    # 10 problems: 4 solved; 6 failures, none reproduced (another cand): 4 re-plans fail again, 1 of them free at the
    # waypoints; 1 re-plan succeeds (not counted in the share); 1 failure not re-planned.
    other = {"cand": 9, "fc": FC}
    orig = [_rec(i, True) for i in range(4)] + [_rec(i, False, fc=FC) for i in range(4, 10)]
    new = [_rec(4, False, success_paper_waypoints=True, success_mpinets_waypoints=False, **other)]
    new += [_rec(i, False, success_paper_waypoints=False, success_mpinets_waypoints=False, **other) for i in (5, 6, 7)]
    new += [_rec(8, True, cand=9, success_paper_waypoints=True, success_mpinets_waypoints=True)]
    c = rf.compare_set(orig, new, 1e-5)
    assert (c["reproduced"], c["not_reproduced"], c["missing"]) == (0, 5, 1)
    assert c["redraw"] == {"failed_again": 4, "failed_again_pass_waypoints": {"success_paper": 1, "success_mpinets": 0}}
    # 4 solved + 6 unknown x 1/4 = 5.5 of 10; M-pi-nets: none of those failing again passes
    assert c["waypoints_pct_est"]["success_paper"] == pytest.approx(55.0)
    assert c["waypoints_pct_est"]["success_mpinets"] == pytest.approx(40.0)
    assert c["waypoints_pct_low"]["success_paper"] <= 55.0 <= c["waypoints_pct_high"]["success_paper"]


def test_compare_writes_a_table(tmp_path):
    orig = _folder(tmp_path / "o", [_rec(0, True), _rec(1, False, fc=FC)])
    new = _folder(tmp_path / "n", [_rec(1, False, fc=FC, success_paper_waypoints=False, success_mpinets_waypoints=False)])
    assert rf.main(["compare", str(orig), str(new), "--out", str(tmp_path / "out"), "--sets", "both"]) == 0
    md = (tmp_path / "out" / "waypoints.md").read_text()
    assert "| both | 2 | 1 | 1 | 0 | 0 | 0 / 0 | 50.0 | 50.0 | - | 50.0 | 50.0 | - |" in md
    assert json.loads((tmp_path / "out" / "waypoints.json").read_text())["sets"]["both"]["reproduced"] == 1


def test_add_missing_writes_only_problems_the_original_never_scored(tmp_path):
    orig = _folder(tmp_path / "o", [_rec(0, True), _rec(1, False, fc=FC)])
    new = _folder(tmp_path / "n", [_rec(0, True), _rec(1, True, cand=9), _rec(2, True)])  # a re-plan and a new one
    assert rf.main(["add-missing", str(orig), str(new), "--sets", "both"]) == 0
    got = {r["index"]: r for r in ev.read_results(orig / "both")}
    assert sorted(got) == [0, 1, 2] and got[1]["success_paper"] is False and got[2]["success_paper"] is True
    summ = json.loads((orig / "both" / "summary.json").read_text())  # summarised again over all three
    assert summ["problems_done"] == 3 and summ["problems_total"] == 10 and summ["meta"] == {"set": "both"}
    assert summ["overall"]["success_paper_pct"] == pytest.approx(200 / 3)
    assert summ["added_records"][0]["n"] == 1
