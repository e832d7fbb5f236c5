"""experiments/figure1_start_steps.py: start-step histograms per family, never-started problems counted."""
import json

import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk

fig1 = script_module.load("experiments/figure1_start_steps.py")


def test_counts_never_started_and_draws_starts_below_150(tmp_path, capsys):
    both = tmp_path / "both"
    both.mkdir()
    steps = {"dresser": [0, 0, 12], "tabletop": [227, 90, 0, 5]}
    i = 0
    for fam, ss in steps.items():
        for s in ss:
            write_chunk(both, i, [{"format": RESULT_FORMAT, "index": i, "digest": f"d{i}", "chunk": i,
                                   "scene_type": fam, "start_step": s, "error": None}])
            i += 1
    (both / "summary.json").write_text(json.dumps({"card": "cpu: test", "meta": {"variant": "dynamic+peak:0.05"}}))
    out = tmp_path / "fig.png"
    assert fig1.main([str(tmp_path), "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert got["dresser"] == {"n": 3, "never_started": 2, "mean": 4.0, "min": 0, "max": 12}
    assert got["tabletop"]["never_started"] == 1 and got["tabletop"]["n"] == 4
