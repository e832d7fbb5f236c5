"""experiments/retry_subset.py --select unscored and experiments/join_folders.py: a folder's rest planned at
another chunk size, joined back over the full set."""
import json
import pathlib

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev
from socdiff_jax.scene import io

ROOT = pathlib.Path(__file__).resolve().parents[1]
sub = script_module.load("experiments/retry_subset.py")
jf = script_module.load("experiments/join_folders.py")
pt = script_module.load("experiments/paper_tables.py")

META = {"variant": "ensemble+rad", "set": "global", "k": 500, "interleave": True, "obstacle_bucket": 48}
PLANNER = {"guidance.w": 0.1, "guidance.mode": "ensemble"}


def _rec(i, digest, ok, scene="cubby", *, error=None, chunk=None):
    return {"format": ev.RESULT_FORMAT, "index": i, "digest": digest, "chunk": i if chunk is None else chunk,
            "scene_type": scene, "problem_type": "x", "error": error, "success_paper": ok, "success_mpinets": ok,
            "planner_success": ok, "plan_time_s": 1.0}


def _folder(path, recs, *, chunk, card, meta=None, planner=None):
    path.mkdir(parents=True)
    for c in sorted({r["chunk"] for r in recs}):
        ev.write_chunk(path, c, [r for r in recs if r["chunk"] == c])
    run = {"format": ev.RUN_FORMAT, "chunk": chunk, "meta": meta or META, "planner": planner or PLANNER,
           "calls": [{"card": card, "commit": "c", "date": "2026-12-25"}]}
    (path / "run.json").write_text(json.dumps(run))
    return path


@pytest.fixture
def full(tmp_path):
    """A 4-problem 'global' set and its digests."""
    src = tmp_path / "ts"
    src.mkdir()
    specs = ev.load_problems(ROOT / "data/testsets/pilot/global.h5", 4)
    io.save_problem_set(specs, src / "global.h5")
    return src, [ev.problem_digest(s) for s in specs]


def test_rest_planned_elsewhere_joins_back_over_the_full_set(tmp_path, full):
    src, d = full
    head = _folder(tmp_path / "head" / "global", [_rec(0, d[0], True), _rec(2, d[2], False)], chunk=1, card="H100")
    # the rest: problems 1 and 3, in the set's order, as a test set of their own
    out = tmp_path / "tail_set"
    assert sub.main(["--ref", str(tmp_path / "head"), "--testsets", str(src), "--sets", "global", "--out", str(out),
                     "--select", "unscored"]) == 0
    assert [ev.problem_digest(s) for s in ev.load_problems(out / "global.h5")] == [d[1], d[3]]
    m = json.loads((out / "manifest.json").read_text())["sets"]["global"]
    assert (m["select"], m["problems"], m["of"], m["scored_in_ref"], [r["index"] for r in m["rows"]]) == (
        "unscored", 2, 4, 2, [1, 3])
    # planned in chunks of 8 on another card from another file (uncompared), indices of the subset file
    tail = _folder(tmp_path / "tail" / "global", [_rec(0, d[1], True, chunk=0), _rec(1, d[3], True, chunk=0)],
                   chunk=8, card="H200", meta={**META, "set_file": "elsewhere.h5"})
    joined = tmp_path / "joined" / "ensemble+rad" / "global"
    assert jf.main(["--head", str(head), "--tail", str(tail), "--set", str(src / "global.h5"),
                    "--out", str(joined)]) == 0
    recs = ev.read_results(joined)
    assert [(r["index"], r["digest"], r["joined"]["part"]) for r in recs] == [
        (0, d[0], "head"), (1, d[1], "tail"), (2, d[2], "head"), (3, d[3], "tail")]
    s = json.loads((joined / "summary.json").read_text())
    assert (s["problems_done"], s["problems_total"], s["overall"]["success_paper_pct"]) == (4, 4, 75.0)
    assert ev.folder_cards(joined) == ["H100", "H200"]
    run = pt.read_summary(joined / "summary.json", "ensemble+rad", "global", tmp_path / "joined", "variant")
    assert (run.n, run.total, run.card) == (4, 4, "H100, H200")
    # evaluate never plans into a joined folder: its chunk is none
    with pytest.raises(ValueError, match="would mix runs"):
        ev._run_manifest(joined, 8, META, True)


def test_join_refuses_what_would_mix_or_lose_records(tmp_path, full):
    src, d = full
    head = _folder(tmp_path / "h" / "global", [_rec(0, d[0], True), _rec(1, d[1], False, error="boom")],
                   chunk=1, card="H100")
    args = lambda tail, out: ["--head", str(head), "--tail", str(tail), "--set", str(src / "global.h5"),
                              "--out", str(tmp_path / out)]
    # the head's error is planned again by the tail and replaced by it
    ok = _folder(tmp_path / "t1" / "global", [_rec(0, d[1], True, chunk=0)], chunk=8, card="H200")
    assert jf.main(args(ok, "o1")) == 0
    assert [(r["index"], r["error"]) for r in ev.read_results(tmp_path / "o1")] == [(0, None), (1, None)]
    both = _folder(tmp_path / "t2" / "global", [_rec(0, d[0], True, chunk=0)], chunk=8, card="H200")
    with pytest.raises(SystemExit, match="scored in both"):
        jf.main(args(both, "o2"))
    other_w = _folder(tmp_path / "t3" / "global", [_rec(0, d[2], True, chunk=0)], chunk=8, card="H200",
                      planner={**PLANNER, "guidance.w": 0.008333})
    with pytest.raises(SystemExit, match="other planner settings"):
        jf.main(args(other_w, "o3"))
    other_k = _folder(tmp_path / "t4" / "global", [_rec(0, d[2], True, chunk=0)], chunk=8, card="H200",
                      meta={**META, "obstacle_bucket": 16})
    with pytest.raises(SystemExit, match="other runs"):
        jf.main(args(other_k, "o4"))
    stranger = _folder(tmp_path / "t5" / "global", [_rec(0, "feedfacefeedface", True, chunk=0)], chunk=8, card="H200")
    with pytest.raises(SystemExit, match="is not in"):
        jf.main(args(stranger, "o5"))
    with pytest.raises(SystemExit):
        jf.main(["--head", str(head), "--tail", str(ok), "--set", str(src / "global.h5"), "--out", str(head)])


def test_ref_set_takes_one_set_from_another_folder(tmp_path, full):
    src, d = full
    io.save_problem_set(ev.load_problems(src / "global.h5"), src / "both.h5")
    _folder(tmp_path / "a" / "global", [_rec(0, d[0], True)], chunk=1, card="H100")
    _folder(tmp_path / "b" / "both", [_rec(0, d[0], True), _rec(1, d[1], True)], chunk=1, card="H100")
    out = tmp_path / "rest"
    assert sub.main(["--ref", str(tmp_path / "a"), "--testsets", str(src), "--sets", "global", "--out", str(out),
                     "--select", "unscored"]) == 0
    assert sub.main(["--ref", str(tmp_path / "a"), "--ref-set", f"both={tmp_path / 'b'}", "--testsets", str(src),
                     "--sets", "both", "--out", str(out), "--select", "unscored"]) == 0
    m = json.loads((out / "manifest.json").read_text())["sets"]
    assert {k: [r["index"] for r in v["rows"]] for k, v in m.items()} == {"global": [1, 2, 3], "both": [2, 3]}
