"""`socdiff data verify`: stored solutions re-checked against their own stored obstacles."""
import json

import h5py
import numpy as np

from socdiff_jax.data import verify
from socdiff_jax.robot import panda
from socdiff_jax.scene.io import right_gripper_pose

H, NC, NY = 50, 4, 2


def _write(path, hand_box_rows, hybrid=(True, True)):
    """Two rows, both storing the neutral configuration held still; rows in hand_box_rows get a
    box around the hand (so their solutions collide), the others a box far away."""
    n = 2
    hand, _ = right_gripper_pose(panda.NEUTRAL)
    traj = np.tile(np.asarray(panda.NEUTRAL, np.float32), (n, H, 1))
    cc = np.zeros((n, NC, 3), np.float32)
    cd = np.zeros((n, NC, 3), np.float32)
    cq = np.tile(np.float32([1, 0, 0, 0]), (n, NC, 1))
    for r in range(n):
        cc[r, 0] = hand if r in hand_box_rows else (3.0, 3.0, 3.0)
        cd[r, 0] = (0.12, 0.12, 0.12)
    with h5py.File(path, "w") as f:
        f["global_solutions"], f["global_success"] = traj, np.array([True, True])
        f["hybrid_solutions"], f["hybrid_success"] = traj, np.array(hybrid)
        f["cuboid_centers"], f["cuboid_dims"], f["cuboid_quaternions"] = cc, cd, cq
        f["cylinder_centers"] = np.zeros((n, NY, 3), np.float32)
        f["cylinder_radii"] = np.zeros((n, NY, 1), np.float32)
        f["cylinder_heights"] = np.zeros((n, NY, 1), np.float32)
        f["cylinder_quaternions"] = np.tile(np.float32([1, 0, 0, 0]), (n, NY, 1))


def test_verify_finds_the_colliding_row_only(tmp_path):
    p = tmp_path / "shard.h5"
    _write(p, hand_box_rows={1})
    rep = verify.verify_file(p)
    assert (rep.global_checked, rep.hybrid_checked) == (2, 2)
    assert rep.bad_global == (1,) and rep.bad_hybrid == (1,) and not rep.ok
    assert all(pair is not None and any(name.startswith("obstacle") or "cuboid" in name for name in pair)
               for _, _, pair in rep.failures), rep.failures
    clean = verify.write_clean(p, tmp_path / "clean.h5", rep)
    with h5py.File(clean) as f:
        assert f["global_success"][()].tolist() == [True, False]
        assert f["hybrid_success"][()].tolist() == [True, False]
    assert verify.verify_file(clean).ok  # cleared rows are not checked again


def test_verify_skips_unsolved_and_passes_clean_data(tmp_path):
    p = tmp_path / "shard.h5"
    _write(p, hand_box_rows=set(), hybrid=(False, True))
    rep = verify.verify_file(p)
    assert rep.ok and (rep.global_checked, rep.hybrid_checked) == (2, 1)


def test_cli_verify_exit_codes(tmp_path, capsys):
    from socdiff_jax.cli import main

    good, bad = tmp_path / "good.h5", tmp_path / "bad.h5"
    _write(good, hand_box_rows=set())
    _write(bad, hand_box_rows={0})
    assert main(["data", "verify", str(good)]) == 0
    assert main(["data", "verify", str(bad), "--report", str(tmp_path / "r.json"),
                 "--clean", str(tmp_path / "c.h5")]) == 1
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["global_failed"] == 1 and out["hybrid_failed"] == 1
    assert json.loads((tmp_path / "r.json").read_text())["reports"][0]["bad_global"] == [0]
    assert main(["data", "verify", str(tmp_path / "missing.h5")]) != 0


def test_cli_verify_bad_inputs_exit_3(tmp_path):
    from socdiff_jax.cli import main

    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["something"] = np.zeros(3)
    assert main(["data", "verify", str(tmp_path / "missing.h5")]) == 3
    assert main(["data", "verify", str(junk)]) == 3
    assert main(["data", "verify", str(other)]) == 3
    assert main(["data", "verify", str(tmp_path)]) == 3  # a folder without shards
