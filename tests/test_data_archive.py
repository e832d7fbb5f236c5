"""The compact trajectory archive: round trip within half a quantisation step, groups kept, bad input refused."""
import numpy as np
import pytest

from socdiff_jax.data import archive


def _smooth(n, seed):
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, 50)[None, :, None]
    a, b = rng.uniform(-2.8, 2.8, (2, n, 1, 7))
    return a + (b - a) * (3 * s**2 - 2 * s**3) + 0.05 * np.sin(6 * np.pi * s) * rng.normal(size=(n, 1, 7))


def test_round_trip_within_half_a_step(tmp_path):
    g, h = _smooth(40, 0), _smooth(25, 1)
    p = archive.save(tmp_path / "a.npz", {"global_solutions": g, "hybrid_solutions": h}, step=1e-3)
    out = archive.load(p)
    assert list(out) == ["global_solutions", "hybrid_solutions"]
    assert out["global_solutions"].shape == (40, 50, 7) and out["hybrid_solutions"].shape == (25, 50, 7)
    assert np.abs(out["global_solutions"] - g).max() <= 5e-4 + 1e-6
    assert np.abs(out["hybrid_solutions"] - h).max() <= 5e-4 + 1e-6
    # smaller than float16 of the same trajectories
    assert p.stat().st_size < 0.6 * (g.size + h.size) * 2


def test_bad_input_is_refused(tmp_path):
    with pytest.raises(ValueError, match="NaN"):
        archive.encode({"a": np.full((1, 50, 7), np.nan)})
    with pytest.raises(ValueError, match="int16"):
        archive.encode({"a": _smooth(2, 0) * 100}, step=1e-4)
    with pytest.raises(ValueError, match="one H and D"):
        archive.encode({"a": np.zeros((1, 50, 7)), "b": np.zeros((1, 40, 7))})
    bad = tmp_path / "bad.npz"
    np.savez(bad, format=np.asarray("something else"))
    with pytest.raises(ValueError, match="cannot read"):
        archive.load(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="cannot read"):
        archive.load(junk)


def test_load_trajectories_reads_both_kinds(tmp_path):
    g = _smooth(3, 2)
    plain = tmp_path / "plain.npz"
    np.savez(plain, global_solutions=g.astype(np.float16))
    packed = archive.save(tmp_path / "packed.npz", {"global_solutions": g})
    a, b = archive.load_trajectories(plain), archive.load_trajectories(packed)
    assert list(a) == list(b) == ["global_solutions"]
    np.testing.assert_array_equal(a["global_solutions"], g.astype(np.float16))
    assert np.abs(b["global_solutions"] - g).max() <= 5e-4 + 1e-6


def test_labels_round_trip_per_group_and_old_archives_have_none(tmp_path):
    g, h = _smooth(4, 3), _smooth(2, 4)
    labels = {"scene_type": {"global_solutions": ["dresser", "cubby", "dresser", "tabletop"],
                             "hybrid_solutions": ["cubby", "merged_cubby"]}}
    p = archive.save(tmp_path / "l.npz", {"global_solutions": g, "hybrid_solutions": h}, labels=labels)
    back = archive.load_labels(p)
    assert list(back) == ["scene_type"]
    for k, v in labels["scene_type"].items():
        assert back["scene_type"][k].tolist() == v
    # the trajectories read as without labels
    out = archive.load(p)
    assert out["hybrid_solutions"].shape == (2, 50, 7) and np.abs(out["global_solutions"] - g).max() <= 5e-4 + 1e-6
    assert archive.load_labels(archive.save(tmp_path / "n.npz", {"global_solutions": g})) == {}
    with pytest.raises(ValueError, match="expected"):
        archive.encode({"global_solutions": g}, labels={"scene_type": {"global_solutions": ["a"]}})
    with pytest.raises(ValueError, match="cover exactly"):
        archive.encode({"global_solutions": g, "hybrid_solutions": h},
                       labels={"scene_type": {"global_solutions": ["a"] * 4}})
