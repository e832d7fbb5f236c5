"""The self-collision pair sets of the MuJoCo model (mujoco_model.SELF_PAIRS) against a sampled reference."""

import mujoco
import numpy as np
import pytest
import script_module  # tests/script_module.py

from socdiff_jax.check import mujoco_model
from socdiff_jax.check.random_scenes import make_scene
from socdiff_jax.robot import panda

scp = script_module.load("benchmarks/self_collision_pairs.py")


def _pairs(self_pairs: str, scene=None) -> set[tuple[str, str]]:
    m = mujoco_model.build_spec(scene, self_pairs=self_pairs).compile()
    return set(scp.candidate_pairs(m))


def test_pair_sets_differ_by_exactly_the_never_list():
    full, touching, none = _pairs("mpinets"), _pairs("touching"), _pairs("none")
    never = {tuple(sorted(p)) for p in mujoco_model.NEVER_TOUCHING_SELF_PAIRS}
    assert len(never) == len(mujoco_model.NEVER_TOUCHING_SELF_PAIRS)  # no duplicates
    assert never <= full  # every listed pair is one the M-pi-nets rules check
    assert touching == full - never
    robot = set(mujoco_model.ROBOT_LINKS)
    assert not {p for p in none if set(p) <= robot}  # "none": no robot-robot pair left
    assert len(full) == 39  # M-pi-nets' rules on pybullet's Panda (EXCLUDED_SELF_PAIRS' docstring)


def test_robot_vs_obstacle_pairs_kept_by_every_set():
    scene = make_scene(cuboids=[(np.array([0.5, 0.0, 0.3]), np.array([0.1, 0.1, 0.1]), np.array([1.0, 0, 0, 0]))])
    env = {s: {p for p in _pairs(s, scene) if "cuboid0" in p} for s in mujoco_model.SELF_PAIRS}
    assert env["mpinets"] == env["touching"] == env["none"] and len(env["none"]) == 10  # every link but link0


def test_never_list_does_not_touch_on_fresh_samples():
    # An independent draw (seed 12345, not the list's seed 0): any touching listed pair fails this.
    m = mujoco_model.robot_model()
    qs = np.random.default_rng(12345).uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (4000, 7))
    counts = scp.count_touching(m, qs, "test")
    assert sum(counts.values()) > 100  # the sample does reach self-contact (wrist folds)
    listed = [tuple(sorted(p)) for p in mujoco_model.NEVER_TOUCHING_SELF_PAIRS]
    assert not {p: counts[p] for p in listed if counts.get(p)}


def test_touching_model_gives_the_same_self_verdicts():
    full, touching = mujoco_model.robot_model(), mujoco_model.build_spec(None, self_pairs="touching").compile()
    qs = np.random.default_rng(7).uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (3000, 7))

    def self_free(m):
        d = mujoco.MjData(m)
        out = []
        for q in qs:
            d.qpos[:7] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            out.append(not any(c.dist < 0 for c in d.contact[:d.ncon]))
        return np.array(out)

    a, b = self_free(full), self_free(touching)
    assert 0.05 < 1 - a.mean() < 0.95  # both verdicts occur
    np.testing.assert_array_equal(a, b)


def test_bad_self_pairs_is_a_clear_error():
    with pytest.raises(ValueError, match="self_pairs must be one of"):
        mujoco_model.build_spec(None, self_pairs="some")
