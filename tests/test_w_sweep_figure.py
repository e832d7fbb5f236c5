"""experiments/w_sweep_figure.py: paired success against w, checked against counts done by hand."""
import json
import pathlib

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

ws = script_module.load("experiments/w_sweep_figure.py")


def _folder(root: pathlib.Path, solved: dict) -> pathlib.Path:
    """An evaluation folder of one set: {digest: solved} as evaluate's records."""
    (root / "both").mkdir(parents=True)
    lines = [json.dumps({"format": ev.RESULT_FORMAT, "index": i, "digest": d, "error": None, "success_paper": s,
                         "success_mpinets": s})
             for i, (d, s) in enumerate(solved.items())]
    (root / "both" / "results_0000.jsonl").write_text("\n".join(lines) + "\n")
    return root


def test_points_are_paired_on_the_common_problems(tmp_path):
    # w = 0.1 scored a-e, w = 0.01 scored a-d plus f, unguided a-f: the K's common problems are a-d
    hi = _folder(tmp_path / "hi", {"a": False, "b": False, "c": True, "d": True, "e": True})
    lo = _folder(tmp_path / "lo", {"a": True, "b": True, "c": True, "d": True, "f": False})
    off = _folder(tmp_path / "off", {"a": True, "b": False, "c": False, "d": True, "e": True, "f": True})
    out = tmp_path / "out"
    assert ws.main(["--point", "8", "0.1", str(hi), "--point", "8", "0.01", str(lo), "--ref", "8", "unguided", str(off),
                    "--out", str(out)]) == 0
    whole = json.loads((out / "w_sweep.json").read_text())
    assert whole["command"].startswith("python experiments/w_sweep_figure.py --point 8 0.1 ")  # to redraw it
    doc = whole["by_k"]["8"]
    assert doc["n"] == 4
    low, high = doc["points"]  # sorted by w
    assert (low["w"], low["pct"], high["w"], high["pct"]) == (0.01, 100.0, 0.1, 50.0)
    assert doc["refs"][0]["pct"] == 50.0
    assert low["against"]["unguided"] == {"only_point": 2, "only_ref": 0, "mcnemar_p": 0.5}
    assert high["against"]["unguided"] == {"only_point": 1, "only_ref": 1, "mcnemar_p": 1.0}
    lo95, hi95 = low["ci95"]
    assert 50.0 < lo95 < 100.0 and hi95 == pytest.approx(100.0)
    assert (out / "w_sweep.png").stat().st_size > 1000
    assert "| 0.01 | 100.0 |" in (out / "w_sweep.md").read_text()


def test_bad_inputs_are_named(tmp_path):
    f = _folder(tmp_path / "f", {"a": True})
    with pytest.raises(SystemExit):
        ws.main(["--point", "8", "0", str(f), "--out", str(tmp_path / "o")])  # w must be > 0 on a log axis
    with pytest.raises(SystemExit, match="no such evaluation folder"):
        ws.main(["--point", "8", "0.1", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    g = _folder(tmp_path / "g", {"z": True})
    with pytest.raises(SystemExit, match="share no problem"):
        ws.main(["--point", "8", "0.1", str(f), "--point", "8", "0.2", str(g), "--out", str(tmp_path / "o")])
