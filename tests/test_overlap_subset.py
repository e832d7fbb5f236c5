"""experiments/overlap_subset.py: the problems whose start the obstacle boxes overlap, as a test set."""
import json
import pathlib

import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_writes_the_overlapping_problems_with_their_source_digests(tmp_path):
    sub = script_module.load("experiments/overlap_subset.py")
    out = tmp_path / "ovl"
    assert sub.main(["--testsets", str(ROOT / "data/testsets/pilot"), "--sets", "global", "--above-litres", "1",
                     "--out", str(out)]) == 0
    m = json.loads((out / "manifest.json").read_text())["sets"]["global"]
    src = ev.load_problems(ROOT / "data/testsets/pilot/global.h5")
    back = ev.load_problems(out / "global.h5")
    assert 0 < m["problems"] == len(back) < m["of"] == len(src)
    assert [r["digest"] for r in m["rows"]] == [ev.problem_digest(s) for s in back]
    assert [ev.problem_digest(src[r["index"]]) for r in m["rows"]] == [r["digest"] for r in m["rows"]]
    assert all(r["world_litres"] > 1 for r in m["rows"])
    world = sub.start_overlaps(src)  # every problem left out starts at or below the threshold
    kept = {r["index"] for r in m["rows"]}
    assert all(world[i] <= sub.LITRE for i in range(len(src)) if i not in kept)
