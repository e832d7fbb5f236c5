"""experiments/split_halves.py: which half of a split-scale chain's K candidates solved, per scene type."""
import json

import pytest
import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk

sh = script_module.load("experiments/split_halves.py")


def _rec(i, scene, ok, index, *, k=10, checked=1, start=None):
    return {"format": RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": i, "scene_type": scene,
            "success_paper": ok, "candidate_index": index, "candidates": k, "num_checked": checked, "error": None,
            "start_step": start}


def _folder(path, recs):
    path.mkdir(parents=True)
    for r in recs:
        write_chunk(path, r["chunk"], [r])
    return path


def test_counts_each_half_and_pairs_with_the_reference(tmp_path):
    # K = 10: indices 0-4 are the first half (at w), 5-9 the second (at R w); index 5 is the first of the second
    split = _folder(tmp_path / "split", [_rec(0, "cubby", True, 4), _rec(1, "cubby", True, 5, checked=3),
                                         _rec(2, "dresser", True, 9), _rec(3, "dresser", False, 0, checked=10),
                                         _rec(4, "dresser", True, 7)])
    ref = _folder(tmp_path / "ref", [_rec(0, "cubby", True, 1), _rec(1, "cubby", True, 2),
                                     _rec(2, "dresser", False, 0, checked=10), _rec(3, "dresser", False, 0, checked=10),
                                     _rec(9, "dresser", True, 0)])  # d4 unplanned by ref, d9 by split
    out = tmp_path / "out"
    assert sh.main([str(split), "--ref", str(ref), "--out", str(out)]) == 0
    res = json.loads((out / "halves.json").read_text())["scenes"]
    assert res["cubby"] | {"paired": None} == {"n": 2, "solved": 2, "solved_first_half": 1, "solved_second_half": 1,
                                               "mean_checked": 2.0, "paired": None}
    assert (res["dresser"]["solved"], res["dresser"]["solved_first_half"], res["dresser"]["solved_second_half"]) == (2, 0, 2)
    p = res["dresser"]["paired"]
    assert (p["n"], p["split"], p["ref"], p["only_split"], p["only_ref"]) == (2, 1, 0, 1, 0)
    assert p["ref_mean_checked"] == 10.0 and p["p"] == pytest.approx(1.0)
    assert res["all"]["n"] == 5 and res["all"]["paired"]["n"] == 4 and res["all"]["paired"]["only_split"] == 1
    md = (out / "halves.md").read_text()
    assert "| dresser | 3 | 66.7 | 0 | 2 | 4.0 |" in md and "| dresser | 2 | 50.0 | 0.0 | 1 / 0 | 1 | 5.5 / 10.0 |" in md


def test_bad_input_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no such evaluation folder"):
        sh.main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    bad = _folder(tmp_path / "bad", [_rec(0, "cubby", True, 12)])  # index outside K = 10
    with pytest.raises(SystemExit, match="candidate_index"):
        sh.main([str(bad), "--out", str(tmp_path / "o")])
    a = _folder(tmp_path / "a", [_rec(0, "cubby", True, 1)])
    b = _folder(tmp_path / "b", [_rec(5, "cubby", True, 1)])
    with pytest.raises(SystemExit, match="share no problem"):
        sh.main([str(a), "--ref", str(b), "--out", str(tmp_path / "o")])


def test_also_pairs_each_run_and_the_figure_reads_the_common_problems(tmp_path):
    split = _folder(tmp_path / "split", [_rec(0, "cubby", True, 4, start=200), _rec(1, "cubby", False, 0, checked=10),
                                         _rec(2, "dresser", True, 9, start=230)])
    ref = _folder(tmp_path / "ref", [_rec(0, "cubby", True, 1), _rec(1, "cubby", True, 2),
                                     _rec(2, "dresser", False, 0, checked=10)])
    other = _folder(tmp_path / "other", [_rec(0, "cubby", False, 0, checked=10, start=200),
                                         _rec(2, "dresser", True, 7, start=231)])
    out = tmp_path / "out"
    assert sh.main([str(split), "--ref", str(ref), "--ref-label", "w", "--also", "w / 4", str(other),
                    "--out", str(out)]) == 0
    res = json.loads((out / "halves.json").read_text())
    (also,) = res["also"]
    assert also["label"] == "w / 4" and also["scenes"]["cubby"]["n"] == 1  # d1 unplanned by the other run
    assert (also["scenes"]["all"]["only_split"], also["scenes"]["all"]["only_ref"]) == (1, 0)
    # the other run's one success came from its second half (index 7 of K = 10), and the split solved it; one start
    # step agrees (a missing one agrees with nothing)
    a = also["scenes"]["all"]
    assert (a["ref_solved_by_half"], a["split_solved_of_ref_half"], a["same_start_step"]) == ([0, 1], [0, 1], 1)
    p = res["scenes"]["all"]["paired"]  # the reference: d0 and d1 solved from its first half, the split solved d0
    assert (p["ref_solved_by_half"], p["split_solved_of_ref_half"], p["same_start_step"]) == ([2, 0], [1, 0], 0)
    assert res["common"]["all"] == {"n": 2, "split": 100.0, "w": 50.0, "w / 4": 50.0}
    assert res["common"]["cubby"] == {"n": 1, "split": 100.0, "w": 100.0, "w / 4": 0.0}
    md = (out / "halves.md").read_text()
    assert "## Against w / 4" in md and "| all | 2 | 100.0 | 50.0 | 50.0 |" in md
    assert "| 0 of 0 / 1 of 1 | 1 |" in md
    assert (out / "halves.png").stat().st_size > 0
    old = _folder(tmp_path / "old", [{k: v for k, v in _rec(0, "cubby", True, 1).items() if k != "candidate_index"}])
    assert sh.main([str(split), "--ref", str(old), "--out", str(tmp_path / "o2")]) == 0  # an older reference
    p = json.loads((tmp_path / "o2" / "halves.json").read_text())["scenes"]["all"]["paired"]
    assert p["ref_solved_by_half"] is None and "| - |" in (tmp_path / "o2" / "halves.md").read_text()
    with pytest.raises(SystemExit, match="labels must differ"):
        sh.main([str(split), "--ref", str(ref), "--also", "reference", str(other), "--out", str(out)])
    with pytest.raises(SystemExit, match="--also needs --ref"):
        sh.main([str(split), "--also", "x", str(other), "--out", str(out)])
