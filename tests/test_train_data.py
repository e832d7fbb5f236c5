"""Training-data loading: unsolved rows (success flag False) never reach training."""
import h5py
import numpy as np

from socdiff_jax.train import load_trajectories


def test_hdf5_rows_filtered_by_success_flags(tmp_path):
    rng = np.random.default_rng(0)
    g = rng.normal(size=(5, 50, 7)).astype(np.float32)
    h = rng.normal(size=(5, 50, 7)).astype(np.float32)
    g_ok = np.array([1, 0, 1, 1, 0], bool)
    h_ok = np.array([0, 0, 1, 0, 0], bool)
    g[~g_ok] = 0.0
    h[~h_ok] = 0.0
    path = tmp_path / "d.h5"
    with h5py.File(path, "w") as f:
        f["global_solutions"], f["global_success"] = g, g_ok
        f["hybrid_solutions"], f["hybrid_success"] = h, h_ok
    both = load_trajectories(path, key="all")
    np.testing.assert_array_equal(both, np.concatenate([h[h_ok], g[g_ok]]))
    np.testing.assert_array_equal(load_trajectories(path, key="global_solutions"), g[g_ok])
    assert not np.any(np.all(both == 0.0, axis=(1, 2)))


def test_hdf5_without_flags_keeps_every_row(tmp_path):
    g = np.arange(2 * 50 * 7, dtype=np.float32).reshape(2, 50, 7)
    path = tmp_path / "m.h5"
    with h5py.File(path, "w") as f:
        f["global_solutions"] = g
    np.testing.assert_array_equal(load_trajectories(path), g)
