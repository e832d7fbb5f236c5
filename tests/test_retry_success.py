"""experiments/retry_subset.py and retry_success.py: a second try measured on the first attempt's failures alone."""
import json
import pathlib

import pytest
import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk

rs = script_module.load("experiments/retry_success.py")


def _rec(i, scene, ok, *, planner=None, t=1.0):
    return {"format": RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": i, "scene_type": scene, "error": None,
            "success_paper": ok, "planner_success": ok if planner is None else planner, "plan_time_s": t}


def _folder(root, set_name, recs):
    path = root / set_name
    path.mkdir(parents=True)
    for r in recs:
        write_chunk(path, r["chunk"], [r])
    return root


def test_policy_adds_the_retry_successes_on_the_first_attempts_failures(tmp_path):
    ref = _folder(tmp_path / "ref", "both", [
        _rec(0, "cubby", True), _rec(1, "cubby", False), _rec(2, "dresser", False), _rec(3, "dresser", False),
        _rec(4, "dresser", True), _rec(5, "dresser", False, planner=True)])  # d5: the planner passed it, the paper not
    quarter = _folder(tmp_path / "quarter", "both", [
        _rec(1, "cubby", False, t=2.0), _rec(2, "dresser", True, t=3.0), _rec(3, "dresser", True, t=5.0),
        _rec(0, "cubby", False)])  # d0 solved first: its retry record is never read
    again = _folder(tmp_path / "again", "both", [_rec(1, "cubby", True), _rec(2, "dresser", False),
                                                 _rec(3, "dresser", False)])
    out = tmp_path / "out"
    assert rs.main(["--ref", str(ref), "--retry", f"w/4={quarter}", "--retry", f"w={again}", "--out", str(out)]) == 0
    res = json.loads((out / "retry.json").read_text())["sets"]["both"]
    q, w = res["policies"]["w/4"], res["policies"]["w"]
    assert (q["all"]["n"], q["all"]["ref_solved"], q["all"]["retried"], q["all"]["retry_solved"],
            q["all"]["policy_solved"]) == (6, 2, 3, 2, 4)
    assert q["dresser"]["policy_pct"] == pytest.approx(75.0) and q["dresser"]["retry_median_plan_s"] == 4.0
    assert q["all"]["retried_pct"] == pytest.approx(50.0)
    assert (w["cubby"]["policy_solved"], w["dresser"]["policy_solved"]) == (2, 1)
    (p,) = res["pairs"]
    assert (p["a"], p["b"], p["n"], p["only_a"], p["only_b"]) == ("w/4", "w", 3, 2, 1)
    md = (out / "retry.md").read_text()
    assert "| w/4 | dresser | 4 | 25.0 | 75.0 | 2 | 2 | 50.0 | 4.00 |" in md


def test_an_unfinished_retry_run_or_bad_options_are_clear_errors(tmp_path):
    ref = _folder(tmp_path / "ref", "both", [_rec(0, "cubby", False), _rec(1, "cubby", False)])
    part = _folder(tmp_path / "part", "both", [_rec(0, "cubby", True)])
    with pytest.raises(SystemExit, match="1 of the reference's 2 planner failures have no retry record"):
        rs.main(["--ref", str(ref), "--retry", f"a={part}", "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit):
        rs.main(["--ref", str(ref), "--retry", str(part), "--out", str(tmp_path / "o")])  # no LABEL=
    with pytest.raises(SystemExit):
        rs.main(["--ref", str(ref), "--retry", f"a={part}", "--retry", f"a={part}", "--out", str(tmp_path / "o")])
    # --partial: the policy on the problems the retry scored (d0 only)
    assert rs.main(["--ref", str(ref), "--retry", f"a={part}", "--partial", "--out", str(tmp_path / "p")]) == 0
    row = json.loads((tmp_path / "p" / "retry.json").read_text())["sets"]["both"]["policies"]["a"]["all"]
    assert (row["n"], row["retried"], row["policy_solved"]) == (1, 1, 1)
    # a label repeated takes each set from the folder that holds it, and refuses two for one set
    other = _folder(tmp_path / "other", "global", [_rec(0, "cubby", True)])
    _folder(tmp_path / "ref", "global", [_rec(0, "cubby", False)])
    assert rs.main(["--ref", str(ref), "--retry", f"a={part}", "--retry", f"a={other}", "--partial",
                    "--out", str(tmp_path / "q")]) == 0
    assert set(json.loads((tmp_path / "q" / "retry.json").read_text())["sets"]) == {"both", "global"}
    _folder(tmp_path / "other", "both", [_rec(0, "cubby", True)])
    with pytest.raises(SystemExit, match="all hold both/"):
        rs.main(["--ref", str(ref), "--retry", f"a={part}", "--retry", f"a={other}", "--out", str(tmp_path / "r")])
    assert rs.main(["--ref", str(ref), "--retry", f"a={tmp_path / 'none'}", "--out", str(tmp_path / "o")]) == 2


def test_retry_subset_writes_the_reference_failures_with_their_digests(tmp_path):
    sub = script_module.load("experiments/retry_subset.py")
    from socdiff_jax import evaluate as ev
    from socdiff_jax.scene import io

    src = tmp_path / "ts"
    src.mkdir()
    specs = ev.load_problems(pathlib.Path(__file__).resolve().parents[1] / "data/testsets/pilot/global.h5", 3)
    io.save_problem_set(specs, src / "global.h5")
    digests = [ev.problem_digest(s) for s in specs]
    ref = tmp_path / "ref"
    (ref / "global").mkdir(parents=True)
    for i, (d, ok) in enumerate(zip(digests, (True, False, False))):
        write_chunk(ref / "global", i, [{"format": RESULT_FORMAT, "index": i, "digest": d, "chunk": i, "error": None,
                                        "scene_type": specs[i].scene_type, "planner_success": ok, "success_paper": ok}])
    # a problem that stopped with an error is neither scored nor a failure to retry (its digest is no set's)
    write_chunk(ref / "global", 3, [{"format": RESULT_FORMAT, "index": 3, "digest": "zz", "chunk": 3, "error": "boom",
                                    "scene_type": "cubby", "planner_success": False, "success_paper": False}])
    out = tmp_path / "retry"
    assert sub.main(["--ref", str(ref), "--testsets", str(src), "--sets", "global", "--out", str(out)]) == 0
    back = ev.load_problems(out / "global.h5")
    assert [ev.problem_digest(s) for s in back] == digests[1:]
    m = json.loads((out / "manifest.json").read_text())["sets"]["global"]
    assert (m["problems"], m["of"], m["scored_in_ref"], [r["index"] for r in m["rows"]]) == (2, 3, 3, [1, 2])
    with pytest.raises(SystemExit):
        sub.main(["--ref", str(tmp_path / "nope"), "--testsets", str(src), "--sets", "global", "--out", str(out)])
