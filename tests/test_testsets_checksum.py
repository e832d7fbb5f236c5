"""The shipped pilot test sets still hash to their stored checksums."""
import pathlib

from socdiff_jax.data import testsets

PILOT = pathlib.Path(__file__).resolve().parents[1] / "data" / "testsets" / "pilot"


def test_pilot_testsets_match_their_checksums():
    result = testsets.verify_checksums(PILOT)
    assert set(result) == {"global", "both", "hybrid"}
    assert all(result.values()), result


def test_pilot_testsets_load_with_volumes():
    from socdiff_jax import evaluate

    specs = evaluate.load_testset(PILOT / "global.h5")
    assert len(specs) == 60
    assert {s.scene_type for s in specs} == {"tabletop", "cubby", "merged_cubby", "dresser"}
    # cubby / dresser problems carry their pocket or drawer volumes, not the default 5 cm cube
    assert any(s.negative_volumes for s in specs if s.scene_type in ("cubby", "dresser"))


V1 = PILOT.parent / "v1"


def test_v1_testsets_match_their_checksums_and_the_mix():
    import json

    assert testsets.verify_checksums(V1) == {"global": True, "both": True, "hybrid": True}
    card = json.loads((V1 / "testsets.json").read_text())
    assert card["size"] == 1800 and card["counts"] == testsets.scene_counts(1800)
    assert card["global"]["size"] == 1800  # the global expert filled every family
    for name in ("both", "hybrid"):  # the simplified hybrid expert falls short (reported, not padded)
        kept = sum(v["kept"] for v in card[name]["per_scene"].values())
        assert kept == card[name]["size"] < 1800


def test_v1_problems_are_the_pilot_problems_of_the_same_seed():
    """Problem i of a family is a pure function of (seed, family, i): rows with the same
    problem_index in the pilot (size 60) and v1 (size 1800) builds are identical."""
    import h5py
    import numpy as np

    with h5py.File(PILOT / "global.h5") as a, h5py.File(V1 / "global.h5") as b:
        sa, sb = a["scene_type"][()], b["scene_type"][()]
        pa, pb = a["problem_index"][()], b["problem_index"][()]
        matched = 0
        for fam in np.unique(sa):
            for i in np.flatnonzero(sa == fam):
                j = np.flatnonzero((sb == fam) & (pb == pa[i]))
                if len(j) == 0:
                    continue  # an expert solve near its time limit can differ between builds
                matched += 1
                for k in ("start", "goal_position", "cuboid_centers", "cuboid_dims", "global_solutions"):
                    np.testing.assert_array_equal(a[k][()][i], b[k][()][j[0]])
        assert matched >= 55  # of the pilot's 60
