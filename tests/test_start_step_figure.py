"""experiments/start_step_figure.py: Table 2's paired points, checked against counts done by hand."""
import json
import pathlib

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

ss = script_module.load("experiments/start_step_figure.py")


def _folder(root: pathlib.Path, solved: dict, steps: dict | None = None) -> pathlib.Path:
    """An evaluation folder of one set: {digest: solved} (and {digest: start_step}) as evaluate's records."""
    (root / "both").mkdir(parents=True)
    lines = [json.dumps({"format": ev.RESULT_FORMAT, "index": i, "digest": d, "error": None, "success_paper": s,
                         "success_mpinets": s, "start_step": (steps or {}).get(d)})
             for i, (d, s) in enumerate(solved.items())]
    (root / "both" / "results_0000.jsonl").write_text("\n".join(lines) + "\n")
    return root


def test_points_are_paired_with_the_readings_dynamic_start(tmp_path):
    # fixed 32 scored a-e, dynamic a-d plus f, unguided a-f: the reading's common problems are a-d
    f32 = _folder(tmp_path / "f32", {"a": True, "b": True, "c": True, "d": False, "e": False})
    dyn = _folder(tmp_path / "dyn", {"a": False, "b": False, "c": True, "d": True, "f": True},
                  {"a": 200, "b": 210, "c": 220, "d": 230, "f": 10})
    off = _folder(tmp_path / "off", {"a": False, "b": True, "c": False, "d": False, "e": True, "f": True})
    # a second reading of its own, without a dynamic start: no pairing, its own n
    g = _folder(tmp_path / "g", {"a": True, "z": True})
    out = tmp_path / "out"
    assert ss.main(["--point", "r", "32", str(f32), "--point", "r", "dynamic", str(dyn), "--point", "r", "unguided",
                    str(off), "--point", "other", "64", str(g), "--out", str(out)]) == 0
    whole = json.loads((out / "start_step.json").read_text())
    assert whole["command"].startswith("python experiments/start_step_figure.py --point r 32 ")  # to redraw it
    assert list(whole["readings"]) == ["r", "other"]
    r = whole["readings"]["r"]
    assert r["n"] == 4
    (p32,) = r["points"]
    assert (p32["step"], p32["pct"]) == (32, 75.0)
    assert p32["vs_dynamic"] == {"only_fixed": 2, "only_dynamic": 1, "mcnemar_p": 1.0}
    assert r["dynamic"]["pct"] == 50.0
    assert r["dynamic"]["start_step_median"] == 215.0  # a-d only: f's step 10 is not a common problem
    assert r["dynamic"]["start_step_p05_p95"] == pytest.approx([201.5, 228.5])
    assert r["unguided"]["pct"] == 25.0
    other = whole["readings"]["other"]
    assert other["n"] == 2 and other["dynamic"] is None and "vs_dynamic" not in other["points"][0]
    assert whole["paper_table2_both"]["32"] == 90.88  # drawn apart, labelled as the paper's
    md = (out / "start_step.md").read_text()
    assert "| fixed 32 | 75.0 |" in md and "2 / 1 (p 1)" in md and "not ours" in md
    assert (out / "start_step.png").stat().st_size > 1000


def test_bad_inputs_are_named(tmp_path):
    f = _folder(tmp_path / "f", {"a": True})
    with pytest.raises(SystemExit):
        ss.main(["--point", "r", "0", str(f), "--out", str(tmp_path / "o")])  # a start step is >= 1
    with pytest.raises(SystemExit):
        ss.main(["--point", "r", "late", str(f), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match="no such evaluation folder"):
        ss.main(["--point", "r", "32", str(tmp_path / "missing"), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match="more than one dynamic"):
        ss.main(["--point", "r", "dynamic", str(f), "--point", "r", "dynamic", str(f), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match="given twice"):
        ss.main(["--point", "r", "32", str(f), "--point", "r", "32", str(f), "--out", str(tmp_path / "o")])
    g = _folder(tmp_path / "g", {"z": True})
    with pytest.raises(SystemExit, match="share no problem"):
        ss.main(["--point", "r", "32", str(f), "--point", "r", "64", str(g), "--out", str(tmp_path / "o")])


def test_a_shorter_unguided_run_does_not_shrink_the_pairing(tmp_path):
    # fixed and dynamic scored a-d, unguided only a and b: the points stay on a-d, the line on a-b with its own n
    f32 = _folder(tmp_path / "f32", {"a": True, "b": True, "c": True, "d": False})
    dyn = _folder(tmp_path / "dyn", {"a": True, "b": False, "c": True, "d": True}, {d: 230 for d in "abcd"})
    off = _folder(tmp_path / "off", {"a": False, "b": True, "x": True})
    out = tmp_path / "out"
    assert ss.main(["--point", "r", "32", str(f32), "--point", "r", "dynamic", str(dyn), "--point", "r", "unguided",
                    str(off), "--out", str(out)]) == 0
    r = json.loads((out / "start_step.json").read_text())["readings"]["r"]
    assert r["n"] == 4 and r["points"][0]["pct"] == 75.0 and r["dynamic"]["pct"] == 75.0
    assert (r["unguided"]["n"], r["unguided"]["pct"]) == (2, 50.0)
    assert "| unguided (on 2 of these) | 50.0 |" in (out / "start_step.md").read_text()
    lone = _folder(tmp_path / "lone", {"y": True})
    with pytest.raises(SystemExit, match="unguided folder shares no problem"):
        ss.main(["--point", "r", "32", str(f32), "--point", "r", "unguided", str(lone), "--out", str(tmp_path / "o")])
