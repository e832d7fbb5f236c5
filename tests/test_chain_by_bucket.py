"""experiments/chain_by_bucket.py: records grouped by their scene's obstacle bucket, compiles left out."""
import pathlib

import pytest
import script_module  # tests/script_module.py

cbb = script_module.load("experiments/chain_by_bucket.py")
V2 = pathlib.Path(__file__).resolve().parents[1] / "data" / "testsets" / "v2"


def _rec(i, chain, compiled=False, error=None):
    return {"index": i, "compiled": compiled, "error": error, "timings": {"chain": chain}}


def test_groups_by_bucket_and_skips_compiles_and_errors():
    buckets = {0: 16, 1: 16, 2: 32, 3: 48, 4: 48}
    recs = [_rec(0, 1.0), _rec(1, 3.0), _rec(2, 2.0), _rec(3, 4.0), _rec(4, 90.0, compiled=True),
            _rec(4, 50.0, error="boom")]
    g = cbb.group(recs, buckets)
    assert g == {16: [1.0, 3.0], 32: [2.0], 48: [4.0]}
    s = cbb.summarise(g)
    assert s["buckets"]["16"] == {"n": 2, "median_s": 2.0, "mean_s": 2.0}
    assert s["n"] == 4 and s["mix_mean_s"] == pytest.approx(2.5)
    assert s["top_bucket"] == 48 and s["padding_ratio"] == pytest.approx(4.0 / 2.5)  # top mean 4.0 / mix mean 2.5


def test_unknown_row_is_an_error():
    with pytest.raises(ValueError, match="record index 7"):
        cbb.group([_rec(7, 1.0)], {0: 16})


@pytest.mark.skipif(not (V2 / "global.h5").is_file(), reason="v2 test sets not in this checkout")
def test_buckets_of_the_shipped_set_are_multiples_that_cover_each_scene():
    from socdiff_jax import evaluate as ev

    probs = ev.load_testset(V2 / "global.h5")
    b = cbb.buckets_of(V2 / "global.h5", 16)
    assert len(b) == len(probs)
    for p in probs[:200]:
        n = p.num_cuboids + p.num_cylinders
        k = b[p.extra["testset_row"]]
        assert k % 16 == 0 and n <= k < n + 16
