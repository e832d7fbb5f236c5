"""experiments/table1_figure.py: Table 1's cells of ours as a figure, checked against hand-computed intervals."""
import json

import pytest
import script_module  # tests/script_module.py

t1 = script_module.load("experiments/table1_figure.py")


def _tables(path, rows):
    path.write_text(json.dumps({"commit": "abc", "metric": "success_paper_pct",
                                "tables": {"table1": {"rows": rows}}}))
    return path


def _cell(pct, n, total):
    return {"value_pct": pct, "n": n, "total": total, "complete": n >= total}


def test_rows_with_results_are_drawn_with_wilson_intervals(tmp_path):
    rows = [{"method": "Ours", "variant": "d", "ours": {"global": _cell(75.0, 4, 4), "both": None, "hybrid": None}},
            {"method": "never run", "variant": "x", "ours": {"global": None, "both": None, "hybrid": None}},
            {"method": "EDMP", "variant": "e", "paper_pct": {"global": 75.93},
             "ours": {"global": None, "both": _cell(50.0, 10, 1800), "hybrid": {"n": 0, "value_pct": None}}}]
    out = tmp_path / "out"
    assert t1.main(["--tables", str(_tables(tmp_path / "t.json", rows)), "--out", str(out)]) == 0
    doc = json.loads((out / "table1.json").read_text())
    assert [r["variant"] for r in doc["rows"]] == ["d", "e"]  # the unrun row is left out
    c = doc["rows"][0]["cells"]["global"]
    # Wilson, k = 3 of n = 4, z = 1.96: centre 1.2302 / 1.9604 = 0.6275, half-width 1.96 x 0.3270 / 1.9604 = 0.3269
    assert c["ci95"] == pytest.approx([30.06, 95.44], abs=0.02) and c["complete"]
    e = doc["rows"][1]["cells"]
    assert set(e) == {"both"} and not e["both"]["complete"]
    md = (out / "table1.md").read_text()
    assert "| EDMP | `e` | not run | 50.0% (23.7-76.3; n 10 of 1800) | not run |" in md
    assert "75.93" not in md  # the paper's numbers stay in the tables
    assert (out / "table1.png").stat().st_size > 0
    assert doc["tables_commit"] == "abc" and doc["command"].startswith("python experiments/table1_figure.py")


def test_bad_tables_files_are_clear_errors(tmp_path):
    with pytest.raises(SystemExit):
        t1.main(["--tables", str(tmp_path / "none.json"), "--out", str(tmp_path / "o")])
    (tmp_path / "x.json").write_text(json.dumps({"tables": {}}))
    with pytest.raises(SystemExit):
        t1.main(["--tables", str(tmp_path / "x.json"), "--out", str(tmp_path / "o")])
    empty = [{"method": "m", "variant": "v", "ours": {"global": None}}]
    with pytest.raises(SystemExit):
        t1.main(["--tables", str(_tables(tmp_path / "e.json", empty)), "--out", str(tmp_path / "o")])
