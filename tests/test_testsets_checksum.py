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
