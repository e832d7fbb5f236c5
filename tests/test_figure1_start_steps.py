"""experiments/figure1_start_steps.py: start-step histograms per family, never-started problems counted."""
import json

import pytest
import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, read_results, write_chunk

fig1 = script_module.load("experiments/figure1_start_steps.py")


def _records(folder, steps, variant="dynamic+rad"):
    """One set's records, a start step each, scene type by scene type, and its summary.json."""
    folder.mkdir(parents=True)
    i = 0
    for fam, ss in steps.items():
        for s in ss:
            write_chunk(folder, i, [{"format": RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": i,
                                     "scene_type": fam, "start_step": s, "error": None}])
            i += 1
    (folder / "summary.json").write_text(json.dumps({"card": "cpu: test", "meta": {"variant": variant}}))


def test_counts_never_started_and_draws_starts_below_150(tmp_path, capsys):
    _records(tmp_path / "both", {"dresser": [0, 0, 12], "tabletop": [227, 90, 0, 5]}, variant="dynamic+peak:0.05")
    out = tmp_path / "fig.png"
    assert fig1.main([str(tmp_path), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["dresser"] == {"n": 3, "never_started": 2, "mean": 4.0, "min": 0, "max": 12}
    assert got["tabletop"]["never_started"] == 1 and got["tabletop"]["n"] == 4


def test_each_set_from_the_first_folder_holding_it(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _records(a / "hybrid", {"cubby": [230, 234]})
    _records(b / "hybrid", {"cubby": [10]})  # shadowed by a's hybrid
    _records(b / "both", {"dresser": [220, 0]})
    out, js = tmp_path / "fig.png", tmp_path / "fig.json"
    assert fig1.main([str(a), str(b), "--set", "hybrid", "--set", "both", "--out", str(out), "--json", str(js)]) == 0
    doc = json.loads(js.read_text())
    assert doc["sets"]["hybrid"]["folder"] == str(a) and doc["sets"]["both"]["folder"] == str(b)
    assert doc["sets"]["hybrid"]["all"] == {"n": 2, "never_started": 0, "mean": 232.0, "min": 230, "max": 234,
                                            "std": 2.0}
    assert doc["sets"]["both"]["by_scene_type"]["dresser"]["never_started"] == 1
    assert set(doc["pooled_by_scene_type"]) == {"cubby", "dresser"}
    assert "--set hybrid" in doc["command"] and out.stat().st_size > 1000


def test_a_set_no_folder_holds_is_an_error(tmp_path):
    _records(tmp_path / "a" / "hybrid", {"cubby": [230]})
    with pytest.raises(SystemExit, match="global"):
        fig1.main([str(tmp_path / "a"), "--set", "global", "--out", str(tmp_path / "f.png")])


def test_success_by_start_step_bins(tmp_path):
    d = tmp_path / "both"
    d.mkdir()
    recs = [(227, False), (227, True), (235, True), (250, True), (100, True)]
    write_chunk(d, 0, [{"format": RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": 0, "scene_type": "cubby",
                        "start_step": s, "success_paper": ok, "error": None} for i, (s, ok) in enumerate(recs)])
    got = fig1.success_by_start(read_results(d))
    assert got["[227,228)"] == {"n": 2, "solved": 1, "pct": 50.0}
    assert got["[0,227)"]["n"] == 1 and got["[240,257)"]["solved"] == 1 and got["[228,240)"]["pct"] == 100.0
