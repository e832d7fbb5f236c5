"""bench_costs.py --frames: the obstacles' frames are timed beside the world boxes, with each program's memory."""
import json
import pathlib
import sys

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_costs


def test_fixture_orientations_are_rotations():
    _, obs = bench_costs.fixture(2, 4, 6)
    R = np.asarray(obs.rot, np.float64)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(obs.half) * 2, np.asarray(obs.hi - obs.lo), rtol=1e-6)


def test_frames_run_beside_the_world_boxes_and_record_memory(tmp_path):
    out = tmp_path / "c.json"
    assert bench_costs.main(["--K", "3", "--H", "6", "--B", "4", "--frames", "world,oriented", "--repeats", "1",
                             "--tag", "t", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["tag"] == "t" and d["shape"]["frames"] == ["world", "oriented"]
    for frame in ("world", "oriented"):
        r = d["results"][f"value_and_grad_paper/{frame}"]  # one K, B and kernel: the case's name and its frame
        assert r["median_s"] > 0 and r["temp_bytes"] > 0  # the CPU backend gives a memory analysis
    with pytest.raises(SystemExit):
        bench_costs.main(["--frames", "local", "--out", str(out)])


def test_single_guide_is_timed_beside_the_onehot_pick_and_agrees(tmp_path):
    out = tmp_path / "s.json"
    assert bench_costs.main(["--K", "4", "--H", "8", "--B", "6", "--single", "1", "--repeats", "1", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    for name in ("value_and_grad_single_guide_1", "value_and_grad_single_guide_1_onehot"):
        assert d["results"][name]["median_s"] > 0
    chk = d["checks"]["single_guide_1/xla/K4/B6"]
    assert chk["samples_with_guide_overlap"] > 0  # guide 1 sees overlaps, so the agreement can fail
    assert chk["max_rel_cost_diff"] < 1e-5 and chk["max_grad_diff_over_max_grad"] < 1e-5
    with pytest.raises(SystemExit):
        bench_costs.main(["--single", "12", "--out", str(out)])
