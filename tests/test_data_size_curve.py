"""experiments/data_size_curve.py: sizes beyond the pool are refused before any training."""
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
import data_size_curve as DS


def test_sizes_beyond_the_pool_are_refused(tmp_path):
    rng = np.random.default_rng(0)
    trajs = rng.uniform(-1, 1, (30, 50, 7)).astype(np.float16)
    np.savez(tmp_path / "d.npz", global_solutions=trajs, hybrid_solutions=trajs[:0])
    args = ["--data", str(tmp_path / "d.npz"), "--heldout", "10", "--out", str(tmp_path / "o")]
    assert DS.main(args + ["--sizes", "21"]) == 2  # pool = 30 - 10 = 20
    assert DS.main(args + ["--sizes", "-1"]) == 2
    assert not (tmp_path / "o" / "data_size.json").exists()
