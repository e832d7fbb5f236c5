"""experiments/ablation_breakdown.py: a variant against the reference on the same problems, by family."""
import json

import pytest
import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk

ab = script_module.load("experiments/ablation_breakdown.py")


def _rec(i, fam, ok, *, limits=True, self_free=True, checked=1):
    return {"format": RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": i, "scene_type": fam,
            "success_paper": ok, "collision_free": ok, "self_collision_free": self_free,
            "within_joint_limits": limits, "num_checked": checked, "start_step": 32}


def _folder(path, recs):
    path.mkdir(parents=True)
    for r in recs:
        write_chunk(path, r["chunk"], [r])


def test_pairs_by_digest_and_counts_per_family(tmp_path):
    ref = [_rec(0, "dresser", False, limits=False, self_free=False, checked=500), _rec(1, "dresser", True),
           _rec(2, "tabletop", True), _rec(3, "tabletop", True)]  # problem 3: the variant has not planned it
    var = [_rec(0, "dresser", True, checked=20), _rec(1, "dresser", True, checked=3), _rec(2, "tabletop", False)]
    _folder(tmp_path / "ref" / "both", ref)
    _folder(tmp_path / "abl" / "fixed:32" / "both", var)
    assert ab.main(["--ref", str(tmp_path / "ref"), "--root", str(tmp_path / "abl"), "--set", "both"]) == 0
    d = json.loads((tmp_path / "abl" / "breakdown_both.json").read_text())["variants"]["fixed:32"]
    assert d["all"]["n"] == 3 and d["dresser"]["n"] == 2 and d["tabletop"]["n"] == 1
    assert d["dresser"]["variant"]["success_paper"] == 2 and d["dresser"]["reference"]["success_paper"] == 1
    assert d["dresser"]["reference"]["within_joint_limits"] == 1 and d["dresser"]["reference"]["self_collision_free"] == 1
    assert d["dresser"]["variant"]["median_num_checked"] == pytest.approx(11.5)
    assert d["tabletop"]["variant"]["success_paper"] == 0 and d["tabletop"]["reference"]["success_paper"] == 1
    md = (tmp_path / "abl" / "breakdown_both.md").read_text()
    assert "| `fixed:32` | dresser | 2 | 2 / 1 |" in md


def test_missing_folders_are_clear_errors(tmp_path):
    with pytest.raises(SystemExit, match="not an evaluation folder"):
        ab.main(["--ref", str(tmp_path / "nope"), "--root", str(tmp_path), "--set", "both"])
    _folder(tmp_path / "ref" / "both", [_rec(0, "cubby", True)])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no <variant>/both/"):
        ab.main(["--ref", str(tmp_path / "ref"), "--root", str(tmp_path / "empty"), "--set", "both"])
