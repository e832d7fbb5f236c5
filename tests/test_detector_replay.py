"""experiments/detector_replay.py: recorded U prefixes replay to their recorded starts."""
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
import detector_replay as DR

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance as G


def _record(index, scene, u_from_T):
    cfg = G.GuidanceConfig()
    s = G.replay_start(u_from_T, cfg, DR.T)
    return {"format": ev.RESULT_FORMAT, "index": index, "scene_type": scene, "start_step": s, "u_prefix": [float(x) for x in u_from_T[: DR.T - s + 1]]}


def test_replay_counts_flat_curves_and_agrees_with_records(tmp_path):
    rising = np.concatenate([np.ones(5), np.linspace(1, 400, 60), np.full(DR.T - 65, 400.0)])
    recs = [_record(0, "dresser", np.ones(DR.T)), _record(1, "tabletop", rising)]
    d = tmp_path / "eval" / "global"
    d.mkdir(parents=True)
    (d / "results_0000.jsonl").write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    out = tmp_path / "out"
    assert DR.main(["--eval", str(tmp_path / "eval"), "--out", str(out)]) == 0
    res = json.loads((out / "replay.json").read_text())
    assert res["n"] == 2 and res["default"]["replay_equals_recorded"] == 2
    assert res["flat_until_start"] == 1 and res["flat_starts"] == [227]
    assert res["by_scene_type"]["dresser"]["flat_until_start"] == 1
    row = next(r for r in res["grid"] if r["gamma"] == 0.9 and r["epsilon_rel"] == 5e-3)
    assert row["replayed"] == 2 and row["needs_rerun"] == 0 and row["start_if_U_is_flat"] == 227
    slow = next(r for r in res["grid"] if r["gamma"] == 0.95 and r["epsilon_rel"] == 1e-3)
    assert slow["needs_rerun"] >= 1  # fires after the recorded starts: not replayable


def test_no_curves_is_an_error(tmp_path):
    (tmp_path / "e").mkdir()
    assert DR.main(["--eval", str(tmp_path / "e"), "--out", str(tmp_path / "o")]) == 3
