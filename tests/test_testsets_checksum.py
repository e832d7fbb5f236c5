"""The shipped pilot test sets still hash to their stored checksums."""
import json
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


V2 = PILOT.parent / "v2"


def test_v2_testsets_are_full_match_their_checksums_and_read_with_solutions():
    import json

    import numpy as np

    assert testsets.verify_checksums(V2) == {"global": True, "both": True, "hybrid": True}
    card = json.loads((V2 / "testsets.json").read_text())
    assert card["hybrid_expert"] == "planned" and card["solutions"] == "archive"
    for name in ("global", "both", "hybrid"):  # the planned hybrid expert fills every family
        assert card[name]["size"] == 1800
        assert {f: v["kept"] for f, v in card[name]["per_scene"].items()} == testsets.scene_counts(1800)
    d = testsets.read_set(V2 / "both.h5")
    # both = solved by the global and the hybrid expert: each row carries both solutions, 50 x 7, finite
    assert d["global_solutions"].shape == d["hybrid_solutions"].shape == (1800, 50, 7)
    assert np.isfinite(d["global_solutions"]).all() and np.isfinite(d["hybrid_solutions"]).all()


def test_v2_problems_are_the_v1_problems_of_the_same_seed():
    """Same seed, same families: every problem v1 and v2 global both kept has the same obstacles, problem type
    and goal pose (to 1e-5, float32 rounding: the FK's products became multiply-adds between the two builds, session 6).
    A start that is an IK solution of a sampled pose (task-oriented and neutral-goal problems) can land in another
    IK branch after that change: measured, 73 of 1,793 matched problems; neutral starts never differ."""
    import h5py
    import numpy as np

    keys = ("scene_type", "problem_index", "problem_type", "start", "goal_position", "goal_quaternion",
            "cuboid_centers", "cuboid_dims", "cylinder_centers", "cylinder_radii")
    with h5py.File(V1 / "global.h5") as fa, h5py.File(V2 / "global.h5") as fb:
        a, b = ({k: f[k][()] for k in keys} for f in (fa, fb))
        neutral_start = json.loads(fa.attrs["problem_types"]).index("neutral_start")
    matched = same_start = 0
    for i in range(len(a["scene_type"])):
        j = np.flatnonzero((b["scene_type"] == a["scene_type"][i]) & (b["problem_index"] == a["problem_index"][i]))
        if len(j) == 0:
            continue
        matched, j = matched + 1, j[0]
        assert a["problem_type"][i] == b["problem_type"][j]
        for k in ("cuboid_centers", "cuboid_dims", "cylinder_centers", "cylinder_radii"):
            np.testing.assert_array_equal(a[k][i], b[k][j])
        np.testing.assert_allclose(a["goal_position"][i], b["goal_position"][j], atol=1e-5)
        qa, qb = a["goal_quaternion"][i], b["goal_quaternion"][j]  # q and -q are one rotation
        assert min(np.abs(qa - qb).max(), np.abs(qa + qb).max()) < 1e-5
        same = np.array_equal(a["start"][i], b["start"][j])
        assert same or a["problem_type"][i] != neutral_start
        same_start += same
    assert matched >= 1700 and same_start >= 0.95 * matched  # of v1's 1,800
