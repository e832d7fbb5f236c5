"""experiments/failure_anatomy.py: failures sorted by where they collide; the start's link-box overlap."""
import numpy as np
import pytest
import script_module  # tests/script_module.py

fa = script_module.load("experiments/failure_anatomy.py")


def _rec(i, ok, wp=None, kind="env", scene="dresser"):
    fc = None if wp is None else {"waypoint": wp, "position": wp + 0.5, "pair": ["cuboid0", "panda_hand"], "kind": kind}
    return {"index": i, "error": None, "success_paper": ok, "first_collision": fc, "scene_type": scene}


def test_zones_at_both_ends_middle_self_and_limits():
    z = lambda r: fa.zone(r, waypoints=50, edge=3)
    assert z(_rec(0, True)) is None
    assert [z(_rec(0, False, w)) for w in (0, 2, 3, 45, 46, 48)] == ["start", "start", "middle", "middle", "goal", "goal"]
    assert z(_rec(0, False, 20, kind="self")) == "self"
    assert z(_rec(0, False)) == "limits"
    assert z({"error": "boom", "success_paper": False}) is None


def test_anatomy_counts_and_overlap_bins():
    recs = [_rec(0, True), _rec(1, False, 0), _rec(2, False, 47, scene="cubby"), _rec(3, True, scene="cubby")]
    ov = {0: 0.0, 1: 5e-3, 2: 1e-4, 3: 0.0}
    edges = fa.overlap_edges(ov.values())
    assert edges[0] < edges[1] and fa.overlap_bin(0.0, edges) == "clear" and fa.overlap_bin(5e-3, edges) == "high"
    a = fa.anatomy(recs, ov, 50, 3, edges)
    assert a["failures"] == {"start": 1, "middle": 0, "goal": 1, "self": 0, "limits": 0}
    assert a["failures_by_scene"]["cubby"]["goal"] == 1
    d = a["success_by_start_overlap"]["dresser"]
    assert d["clear"] == {"solved": 1, "n": 1, "pct": 100.0} and d["high"]["solved"] == 0


def test_clearance_bins_and_start_failures():
    assert [fa.clearance_bin(v) for v in (-0.001, 0.0019, 0.002, 0.0099, 0.01, 0.03, 0.05)] == [
        "<2mm", "<2mm", "2-10mm", "2-10mm", "10-25mm", ">=25mm", ">=25mm"]
    recs = [_rec(0, True), _rec(1, False, 0), _rec(2, False, 47, scene="cubby"), _rec(3, True, scene="cubby")]
    ov = {0: 0.0, 1: 5e-3, 2: 1e-4, 3: 0.0}
    cl = {0: 0.04, 1: 0.001, 2: 0.001, 3: 0.015}
    a = fa.anatomy(recs, ov, 50, 3, fa.overlap_edges(ov.values()), cl)
    assert a["success_by_start_clearance"]["all"] == {"<2mm": {"solved": 0, "n": 2, "pct": 0.0},
                                                      "10-25mm": {"solved": 1, "n": 1, "pct": 100.0},
                                                      ">=25mm": {"solved": 1, "n": 1, "pct": 100.0}}
    assert a["success_by_start_clearance"]["cubby"]["<2mm"]["n"] == 1
    assert a["start_failures_by_clearance"] == {"<2mm": 1, "2-10mm": 0, "10-25mm": 0, ">=25mm": 0}  # the goal one not
    assert "success_by_start_clearance" not in fa.anatomy(recs, ov, 50, 3, fa.overlap_edges(ov.values()))
    near = {0: None, 1: ("panda_hand", "cuboid0"), 2: ("panda_link6", "cuboid3"), 3: None}
    how = fa.anatomy(recs, ov, 50, 3, fa.overlap_edges(ov.values()), cl, near)["start_failures_how"]
    assert how == {"n": 1, "first_segment": 1, "nearest_pair": 1, "nearest_obstacle": 1}  # record 1: segment 0, the pair
    near[1] = ("panda_link5", "cuboid0")  # the same obstacle, another link
    how = fa.anatomy(recs, ov, 50, 3, fa.overlap_edges(ov.values()), cl, near)["start_failures_how"]
    assert how["nearest_pair"] == 0 and how["nearest_obstacle"] == 1


def test_start_clearance_is_the_checkers():
    from socdiff_jax.check import MeshChecker
    from socdiff_jax.robot import panda
    from socdiff_jax.scene import io

    spec = io.ProblemSpec(scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(),
                          goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]),
                          goal_q=None, target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])),
                          cuboid_centers=np.array([[0.55, 0.0, 0.2]]), cuboid_dims=np.full((1, 3), 0.1),
                          cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))
    got, pairs = fa.start_clearances([spec], cap=0.3)
    want, pair = MeshChecker(io.to_problem(spec).scene).env_clearance(panda.NEUTRAL, 0.3)
    assert got.shape == (1,) and got[0] == want and 0 < want < 0.3 and pairs == [pair] and pair[1] == "cuboid0"


def test_start_overlap_against_numpy_boxes():
    from socdiff_jax.robot import geometry, panda
    from socdiff_jax.robot.kinematics import load_robot
    from socdiff_jax.scene import io

    robot = load_robot()
    lo, hi = (np.asarray(x, np.float64) for x in geometry.link_box_aabbs(robot, geometry.link_boxes(robot),
                                                                          np.asarray(panda.NEUTRAL, np.float32)))
    centre = 0.5 * (lo[3] + hi[3])  # a 10 cm cube at one link box's centre, and one 5 m away

    def spec(c):
        return io.ProblemSpec(scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(),
                              goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=None,
                              target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])),
                              cuboid_centers=c[None], cuboid_dims=np.full((1, 3), 0.1),
                              cuboid_quats=np.array([[1.0, 0.0, 0.0, 0.0]]))

    got = fa.start_overlaps([spec(centre), spec(centre + 5.0)])
    olo, ohi = centre - 0.05, centre + 0.05
    ref = np.sum(np.prod(np.clip(np.minimum(hi, ohi) - np.maximum(lo, olo), 0, None), axis=-1))
    assert got[0] == pytest.approx(ref, rel=1e-4) and ref > 0
    assert got[1] == 0.0


@pytest.mark.skipif(not (fa.ROOT / "data" / "testsets" / "v2" / "global.h5").is_file(), reason="v2 test sets absent")
def test_main_on_the_shipped_set_and_the_report_section(tmp_path, monkeypatch):
    import json

    from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk

    recs = [_rec(0, True), _rec(1, False, 1), _rec(2, False, 47), _rec(3, False, 20, kind="self")]
    folder = tmp_path / "eval" / "variant"
    for r in recs:
        write_chunk(folder / "global", r["index"], [{"format": RESULT_FORMAT, "digest": f"d{r['index']}",
                                                     "chunk": r["index"], **r}])
    res = tmp_path / "results"
    out = res / "failure_anatomy_x"
    assert fa.main([str(folder), "--sets", "global", "--out", str(out / "failure_anatomy.png"),
                    "--json", str(out / "failure_anatomy.json"), "--against", str(folder)]) == 0
    doc = json.loads((out / "failure_anatomy.json").read_text())
    assert doc["sets"]["global"]["failures"] == {"start": 1, "middle": 0, "goal": 1, "self": 1, "limits": 0}
    assert sum(v["n"] for v in doc["pooled"]["success_by_start_overlap"]["dresser"].values()) == 4
    assert sum(v["n"] for v in doc["pooled"]["success_by_start_clearance"]["all"].values()) == 4
    assert doc["clearance_cap_m"] == 0.05 and sum(doc["pooled"]["start_failures_by_clearance"].values()) == 1
    report = script_module.load("experiments/report.py")
    monkeypatch.setattr(report, "RES", res)
    monkeypatch.setattr(report, "ROOT", tmp_path)
    text = "\n".join(report.failure_anatomy_section())
    assert "| global | 3 | 1 | 0 | 1 | 1 | 0 |" in text and "failure_anatomy_x/failure_anatomy.png" in text
    assert "Success by the mesh clearance at the start" in text and "capped at 5 cm" in text
    assert "The 1 failures that collide leaving the start by that clearance: <2mm " in text
    assert "Of them, 0 first collide in the very first segment" in text  # record 1 collides in segment 1
    assert doc["transitions"]["global"] == {"n": 4, "counts": {"goal -> goal": 1, "self -> self": 1, "start -> start": 1}}
    assert "on global's 4 shared problems (its zone -> ours): start -> start 1, goal -> goal 1, self -> self 1." in text


def test_transitions_on_shared_problems_only():
    a = [dict(_rec(0, True), digest="p0"), dict(_rec(1, False, 0), digest="p1"), dict(_rec(2, True), digest="p2"),
         dict(_rec(9, False, 30), digest="only_a")]
    b = [dict(_rec(0, False, 1), digest="p0"), dict(_rec(1, False, 20), digest="p1"), dict(_rec(2, True), digest="p2")]
    t = fa.transitions(a, b)
    assert t == {"n": 3, "counts": {"start -> solved": 1, "middle -> start": 1}}

