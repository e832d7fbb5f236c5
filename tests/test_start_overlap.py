"""experiments/start_overlap.py: the per-group counts of what the box costs see at the start, by hand."""
import pytest
import script_module  # tests/script_module.py

so = script_module.load("experiments/start_overlap.py")


def _row(group, iv0, iv1, grad1=1.0, clear1=None):
    r = {"group": group, "iv0_cm3": iv0, "iv1_cm3": iv1, "grad1": grad1, "worse1": iv1 > iv0}
    if clear1 is not None:
        r["clear1_m"] = clear1
    return r


def test_counts_by_group():
    rows = [
        _row("first", 10.0, 4.0, clear1=-0.02),  # start overlapping, waypoint 1 penetrates, boxes say better: blind
        _row("first", 10.0, 12.0, clear1=-0.01),  # the boxes see waypoint 1 overlap more: not blind
        _row("first", 0.0, 0.0, grad1=0.0, clear1=-0.03),  # no overlap at the start: not blind either
        _row("solved", 2.0, 0.0, grad1=0.0),  # no clearances joined for this group
    ]
    res = so.summarise(rows)
    f = res["first"]
    assert (f["n"], f["start_overlaps"], f["worse1"], f["grad1_zero"]) == (3, 2, 1, 1)
    assert (f["iv0_cm3_median"], f["iv1_cm3_median"], f["grad1_median"]) == (10.0, 4.0, 1.0)
    assert (f["with_clearance"], f["penetrates1"], f["blind"]) == (3, 3, 1)
    s = res["solved"]
    assert (s["n"], s["start_overlaps"], s["worse1"]) == (1, 1, 0) and "blind" not in s
    assert res["other"] == {"n": 0}


def test_a_missing_first_segment_file_is_named(tmp_path):
    (tmp_path / "f" / "both").mkdir(parents=True)
    with pytest.raises(SystemExit):
        so.main([str(tmp_path / "f"), "--sets", "both", "--first-segment", str(tmp_path / "nope.json")])


def test_success_by_start_overlap_bins():
    rows = [{"set": "both", "iv0_cm3": 0.0, "solved": True}, {"set": "both", "iv0_cm3": 0.0, "solved": False},
            {"set": "both", "iv0_cm3": 1000.0, "solved": True},  # the 0-1 L bin includes its upper edge
            {"set": "global", "iv0_cm3": 20000.0, "solved": False}, {"set": "global", "iv0_cm3": 5000.0, "solved": True}]
    res = so.by_start_overlap(rows)
    assert list(res) == ["both", "global", "all"]
    assert [(b["n"], b["solved"]) for b in res["both"]] == [(2, 1), (1, 1), (0, 0), (0, 0)]
    assert [b["pct"] for b in res["all"]] == [50.0, 100.0, 100.0, 0.0]
    assert [b["bin"] for b in res["all"]] == ["none (0)", "0-1 L", "1-10 L", "> 10 L"]


def test_paired_by_bin_counts_discordant_pairs():
    rows = [{"set": "both", "index": 0, "iv0_cm3": 0.0, "solved": True},
            {"set": "both", "index": 1, "iv0_cm3": 20000.0, "solved": True},
            {"set": "both", "index": 2, "iv0_cm3": 20000.0, "solved": False},
            {"set": "both", "index": 3, "iv0_cm3": 20000.0, "solved": True}]  # not scored by the other run
    other = {("both", 0): True, ("both", 1): False, ("both", 2): True}
    none, small, _, big = so.paired_by_bin(rows, other)
    assert (none["n"], none["pct"], none["other_pct"], none["only_this"], none["only_other"]) == (1, 100.0, 100.0, 0, 0)
    assert small["n"] == 0 and small["pct"] is None
    assert (big["n"], big["pct"], big["other_pct"], big["only_this"], big["only_other"]) == (2, 50.0, 50.0, 1, 1)
    assert big["mcnemar_p"] == 1.0


def test_bloat_of_axis_aligned_and_rotated_boxes():
    import numpy as np

    from socdiff_jax.scene.types import Scene

    def scene(quat):
        return Scene(cuboid_center=np.zeros((1, 3), np.float32), cuboid_dims=np.array([[1.0, 1.0, 1.0]], np.float32),
                     cuboid_quat=np.array([quat], np.float32), cuboid_mask=np.array([True]),
                     cylinder_center=np.zeros((1, 3), np.float32), cylinder_radius=np.zeros(1, np.float32),
                     cylinder_height=np.zeros(1, np.float32), cylinder_quat=np.array([[1.0, 0, 0, 0]], np.float32),
                     cylinder_mask=np.array([False]))

    assert so.aabb_bloat(scene([1.0, 0, 0, 0])) == pytest.approx(1.0)
    c, s = np.cos(np.pi / 8), np.sin(np.pi / 8)  # 45 degrees about z: the unit cube's AABB is sqrt(2) x sqrt(2) x 1
    assert so.aabb_bloat(scene([c, 0, 0, s])) == pytest.approx(2.0, rel=1e-5)
    rows = [{"set": "both", "iv0_cm3": 0.0, "solved": True, "bloat": 1.0},
            {"set": "both", "iv0_cm3": 0.0, "solved": True, "bloat": 3.0}]
    assert so.by_start_overlap(rows)["all"][0]["bloat_median"] == 2.0
