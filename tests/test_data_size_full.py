"""experiments/data_size_full.py: the full-recipe data-size rows from paired comparisons."""
import json

import pytest
import script_module  # tests/script_module.py

dsf = script_module.load("experiments/data_size_full.py")


def _pair(folder, sets):
    folder.mkdir(parents=True)
    doc = {"a_label": "small", "b_label": "large", "sets": {}}
    for s, (n, a, b, oa, ob, p) in sets.items():
        c = {"n": n, "a_pct": a, "b_pct": b, "only_a": oa, "only_b": ob, "mcnemar_p": p}
        doc["sets"][s] = {"success_paper": c, "success_mpinets": dict(c, a_pct=a - 1)}
    (folder / "paired.json").write_text(json.dumps(doc))
    return folder


def test_rows_table_and_figure(tmp_path):
    p1 = _pair(tmp_path / "p1", {"global": (100, 70.0, 80.0, 1, 11, 0.006), "both": (50, 96.0, 96.0, 0, 0, 1.0)})
    p2 = _pair(tmp_path / "p2", {"global": (200, 90.0, 89.5, 3, 2, 1.0)})
    out = tmp_path / "out"
    assert dsf.main(["--pair", str(p1), "1000", "10000", "v1", "--pair", str(p2), "10000", "20000", "v2",
                     "--note", "not nested", "--out", str(out)]) == 0
    doc = json.loads((out / "data_size_full.json").read_text())
    rows = doc["rows"]
    assert len(rows) == 6  # (2 + 1 sets) x 2 criteria
    g1 = next(r for r in rows if r["pair"] == "p1" and r["set"] == "global" and r["criterion"] == "success_paper")
    assert (g1["a_trajectories"], g1["b_trajectories"], g1["a_pct"], g1["b_pct"], g1["only_b"]) == (1000, 10000, 70.0, 80.0, 11)
    m = next(r for r in rows if r["pair"] == "p2" and r["criterion"] == "success_mpinets")
    assert m["a_pct"] == 89.0 and m["testsets"] == "v2"
    md = (out / "data_size_full.md").read_text()
    assert "| v1 | global | paper | 100 | 1,000 (small) | 70.0 | 10,000 (large) | 80.0 | 1 | 11 | 0.006 |" in md
    assert "- not nested" in md and (out / "data_size_full.png").stat().st_size > 0


def test_bad_size_is_an_error(tmp_path, capsys):
    p = _pair(tmp_path / "p", {"global": (10, 50.0, 60.0, 0, 1, 1.0)})
    with pytest.raises(SystemExit) as exc:
        dsf.main(["--pair", str(p), "10k", "20000", "v1", "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert "whole numbers" in capsys.readouterr().err
