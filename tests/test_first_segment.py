"""experiments/first_segment.py: the first segment's length against the others, grouped by outcome."""
import numpy as np
import pytest
import script_module  # tests/script_module.py

fs = script_module.load("experiments/first_segment.py")


def test_segment_stats_against_hand_computed_lengths():
    t = np.zeros((5, 7))
    t[1, 0] = 0.3          # segment 0: 0.3 rad along joint 0
    t[2, 0], t[2, 1] = 0.3, 0.1
    t[3, 0], t[3, 1] = 0.3, 0.2
    t[4, 0], t[4, 1] = 0.3, 0.3   # segments 1..3: 0.1 rad each
    s = fs.segment_stats(t)
    assert s["step0_rad"] == pytest.approx(0.3) and s["step0_max_joint_rad"] == pytest.approx(0.3)
    assert s["median_step_rad"] == pytest.approx(0.1) and s["ratio"] == pytest.approx(3.0)
    with pytest.raises(ValueError, match="H >= 3"):
        fs.segment_stats(np.zeros((2, 7)))


def test_groups_and_their_counts():
    fc = lambda w: {"waypoint": w, "position": w + 0.4, "pair": ["cuboid0", "panda_hand"], "kind": "env"}
    assert fs.group({"success_paper": True, "first_collision": None}) == "solved"
    assert fs.group({"success_paper": False, "first_collision": fc(0)}) == "first"
    assert fs.group({"success_paper": False, "first_collision": fc(3)}) == "other"
    assert fs.group({"success_paper": False, "first_collision": None}) == "other"  # limits only
    rows = [{"group": "first", "ratio": 4.0, "clear0_m": 0.004, "clear1_m": -0.001, "at": 0.4},
            {"group": "first", "ratio": 2.0, "clear0_m": 0.004, "clear1_m": 0.006, "at": 0.8},
            {"group": "solved", "ratio": 1.0, "clear0_m": 0.02, "clear1_m": 0.03}]
    a = fs.analyse(rows)
    assert a["first"]["n"] == 2 and a["first"]["ratio"]["median"] == pytest.approx(3.0)
    assert a["first"]["closer_at_1"] == 1 and a["first"]["waypoint1_penetrates"] == 1
    assert a["solved"]["closer_at_1"] == 0 and a["other"]["n"] == 0
