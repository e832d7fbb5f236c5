"""ab_select_pool.py: two SelectPool implementations on the same jobs, answers compared to this process's."""
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))

import ab_select_pool


def test_ab_select_pool_against_the_committed_pool(tmp_path):
    out = tmp_path / "ab.json"
    assert ab_select_pool.main(["--out", str(out), "--old-commit", "HEAD", "--workers", "1", "--jobs", "3",
                                "--k", "6", "--rounds", "1"]) == 0
    res = json.loads(out.read_text())
    assert res["same_answers"] and len(res["checked"]) == 3
    assert len(res["seconds"]["old"]) == len(res["seconds"]["new"]) == 1 and res["new_over_old"] > 0
    assert "old_select" in sys.modules and sys.modules["old_select"].SelectPool is not None
