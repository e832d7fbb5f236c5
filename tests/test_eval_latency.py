"""benchmarks/eval_latency.py: latency rows from an evaluation's own records, by chunk range."""
import json

import numpy as np
import pytest
import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk


def _load():
    return script_module.load("benchmarks/eval_latency.py")


def _record(chunk, total, *, compiled=False, scene="tabletop", ok=True, worker=None):
    extra = {"worker": worker} if worker else {}
    return {**extra, "format": RESULT_FORMAT, "index": chunk, "chunk": chunk, "compiled": compiled, "scene_type": scene, "success_paper": ok,
            "start_step": 230, "timings": {"ik": 0.1 * total, "chain": 0.8 * total, "check": 0.1 * total,
                                           "total": total}}


def _write_set(root, name, totals, compiled=(), concurrent=()):
    d = root / "dynamic" / name
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({"meta": {"set": name, "k": 500}}))
    (d / "summary.json").write_text(json.dumps({"card": "Fake GPU", "commit": "abc1234", "date": "2026-01-01"}))
    for c, t in enumerate(totals):
        rec = _record(c, t, compiled=c in compiled, scene="dresser" if c % 2 else "tabletop", ok=c != 3,
                      worker=[c % 2, 2] if c in concurrent else None)
        write_chunk(d, c, [rec])


def test_chunk_range_and_compiles_left_out(tmp_path):
    mod = _load()
    _write_set(tmp_path, "both", [9.0, 1.0, 2.0, 3.0, 4.0, 50.0, 7.0], compiled=(4,), concurrent=(5,))
    out = tmp_path / "lat.json"
    assert mod.main([str(tmp_path), "--from-chunk", "both=1", "--to-chunk", "both=6", "--label", "x",
                     "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    s = d["sets"]["both"]
    # chunks 1-5; chunk 4 compiled, chunk 5 planned beside another worker
    assert s["records"] == 5 and s["compiled_excluded"] == 1 and s["concurrent_excluded"] == 1
    assert s["card"] == "Fake GPU" and s["eval_commit"] == "abc1234"
    tot = s["parts_s"]["total"]
    assert tot["n"] == 3 and tot["median"] == pytest.approx(2.0) and tot["mean"] == pytest.approx(2.0)
    assert s["parts_s"]["chain"]["median"] == pytest.approx(1.6)
    assert s["total_s_by_scene"]["dresser"]["median"] == pytest.approx(np.median([1.0, 3.0]))
    assert s["chain_s_by_outcome"]["failed"]["n"] == 1  # chunk 3
    assert d["all"]["parts_s"]["total"]["n"] == 3


def test_bad_range_spec_is_a_clear_error(tmp_path):
    mod = _load()
    _write_set(tmp_path, "both", [1.0])
    with pytest.raises(SystemExit, match="SET=CHUNK"):
        mod.main([str(tmp_path), "--from-chunk", "both", "--out", str(tmp_path / "o.json")])
    with pytest.raises(SystemExit, match="not a folder"):
        mod.main([str(tmp_path), "--variant", "nope", "--out", str(tmp_path / "o.json")])
