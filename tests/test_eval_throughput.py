"""benchmarks/eval_throughput.py: throughput of n processes sharing one GPU against one, from the records."""
import json

import pytest
import script_module  # tests/script_module.py

from socdiff_jax.evaluate import RESULT_FORMAT, write_chunk


def _load():
    return script_module.load("benchmarks/eval_throughput.py")


def _rec(i, total, worker=None, compiled=False):
    r = {"format": RESULT_FORMAT, "index": i, "chunk": i, "compiled": compiled,
         "timings": {"ik": 0.1 * total, "chain": 0.8 * total, "check": 0.1 * total, "total": total}}
    if worker is not None:
        r["worker"] = list(worker)
    return r


def test_group_stats_against_hand_computed():
    mod = _load()
    lone = [_rec(0, 30.0, compiled=True)] + [_rec(i, 0.5) for i in range(1, 5)]
    # three workers, each plan 1.2 s beside the others; worker 2 also compiled once (10 s)
    shared = [_rec(10 + i, 1.2, worker=(i % 3, 3)) for i in range(6)] + [_rec(20, 10.0, worker=(2, 3), compiled=True)]
    g = mod.group_stats(lone + shared)
    assert set(g) == {1, 3}
    assert g[1]["mean_s"]["total"] == pytest.approx(0.5)  # the compiling plan is left out
    assert g[1]["steady_problems_per_s"] == pytest.approx(2.0)
    assert g[1]["busy_problems_per_s"] == pytest.approx(5 / 32.0)
    assert g[3]["mean_s"]["chain"] == pytest.approx(0.96)
    assert g[3]["steady_problems_per_s"] == pytest.approx(3 / 1.2)
    assert g[3]["steady_ratio_to_1"] == pytest.approx(1.25)
    assert g[3]["busy_problems_per_s"] == pytest.approx(7 / 12.4)  # worker 2: 1.2 + 1.2 + 10
    assert g[3]["chain_ratio_to_1"] == pytest.approx(0.96 / 0.4)
    assert g[3]["workers_seen"] == 3 and g[3]["compiled"] == 1


def test_main_writes_json_and_rejects_a_non_folder(tmp_path):
    mod = _load()
    d = tmp_path / "off" / "both"
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps({"format": "socdiff.evaluation_run/1", "chunk": 1, "meta": {"k": 500},
                                            "calls": [{"date": "d", "card": "c", "commit": "x"}]}))
    for i, t in enumerate([0.4, 0.6]):
        write_chunk(d, i, [_rec(i, t)])
    out = tmp_path / "t.json"
    assert mod.main([str(d), "--out", str(out)]) == 0
    got = json.loads(out.read_text())["folders"][str(d)]
    assert got["by_workers"]["1"]["steady_problems_per_s"] == pytest.approx(2.0)
    assert "steady_ratio_to_1" in got["by_workers"]["1"]
    with pytest.raises(SystemExit):
        mod.main([str(tmp_path), "--out", str(out)])
