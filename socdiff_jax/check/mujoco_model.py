"""Build the MuJoCo model of the Panda (pybullet_data URDF) plus a scene's obstacles.

The collision rules follow M-pi-nets:
- robot vs obstacles: every link except panda_link0 (link0 is welded to the world body,
  and MuJoCo never collides geoms of one weld, so link0-vs-obstacle contacts never arise);
- self-collision: every link pair except adjacent links and the link6-link8 pair. link8
  is massless and rigidly carries the hand and the (fixed) fingers, so link7, hand and
  both fingers form one weld whose mutual contacts MuJoCo never generates; link6 is
  excluded against all of them (link6-link7 adjacent, link6-link8 the M-pi-nets pair).
  Measured over 5000 random in-limit configurations: the adjacent pairs link1-2, 3-4,
  4-5, 5-6 overlap at every configuration (their meshes interpenetrate at the joints),
  link6 never touches link7/hand/fingers, and link5-link7 / link5-hand do touch when the
  wrist folds, so they stay checked.
MuJoCo collides meshes through their convex hulls (as pybullet does for OBJ meshes);
`simplified=True` caps each hull at `SIMPLIFIED_MAXHULLVERT` vertices for MJX.
"""
from __future__ import annotations

import functools

import mujoco
import numpy as np

from socdiff_jax.robot import panda

#: Hull vertex cap of the simplified model (MJX's convex collider scales with it).
SIMPLIFIED_MAXHULLVERT = 32
#: contype/conaffinity bits: robot geoms collide with robot and obstacles, obstacles with
#: the robot only (never with each other).
ROBOT_BIT, OBSTACLE_BIT = 1, 2

ROBOT_LINKS = panda.COLLISION_LINKS
#: Link pairs never checked (adjacent, plus link6 against the link7/link8/hand weld).
EXCLUDED_SELF_PAIRS = tuple(
    [(f"panda_link{i}", f"panda_link{i + 1}") for i in range(7)]
    + [("panda_link6", n) for n in ("panda_hand", "panda_leftfinger", "panda_rightfinger")]
    + [("panda_link7", n) for n in ("panda_hand", "panda_leftfinger", "panda_rightfinger")]
    + [("panda_hand", "panda_leftfinger"), ("panda_hand", "panda_rightfinger"),
       ("panda_leftfinger", "panda_rightfinger")]
)

#: Checked pairs never seen touching (MoveIt's "never in collision" test): 0 of 300,000 configurations drawn
#: uniformly in the joint limits and 0 of 200,000 expert waypoints, with the full and with the capped hulls
#: (`benchmarks/self_collision_pairs.py`, benchmarks/results/self_collision_pairs*_cpu_20261221.json). The MuJoCo
#: check keeps them (M-pi-nets' rules); MJX may skip them (`self_pairs="touching"`): it compiles one collision
#: function per mesh pair and has no broad phase. A sampled list, not a proof: a rare configuration could touch.
NEVER_TOUCHING_SELF_PAIRS = (
    ("panda_link0", "panda_link2"), ("panda_link0", "panda_link3"), ("panda_link0", "panda_link4"),
    ("panda_link1", "panda_link3"), ("panda_link1", "panda_link4"), ("panda_link2", "panda_link4"),
    ("panda_link3", "panda_link5"), ("panda_link3", "panda_link6"), ("panda_link3", "panda_link7"),
    ("panda_link3", "panda_hand"), ("panda_link3", "panda_leftfinger"), ("panda_link3", "panda_rightfinger"),
    ("panda_link4", "panda_link6"), ("panda_link4", "panda_link7"), ("panda_link4", "panda_hand"),
    ("panda_link4", "panda_leftfinger"), ("panda_link4", "panda_rightfinger"),
)
#: Which self-collision pairs a model checks: M-pi-nets' rules, those minus NEVER_TOUCHING_SELF_PAIRS, or none.
SELF_PAIRS = ("mpinets", "touching", "none")


def _robot_spec(simplified: bool, self_pairs: str = "mpinets") -> mujoco.MjSpec:
    if self_pairs not in SELF_PAIRS:
        raise ValueError(f"self_pairs must be one of {SELF_PAIRS}, got {self_pairs!r}")
    text = panda.urdf_path().read_text().replace("package://", "")
    spec = mujoco.MjSpec.from_string(text)
    spec.compiler.meshdir = str(panda.pybullet_panda_dir())
    spec.compiler.discardvisual = True
    spec.compiler.fusestatic = False  # keep link bodies (and their names) apart
    # Fingers are fixed at FINGER_OPENING: drop the slide joints (and the mimic equality).
    for joint_name, sign in (("panda_finger_joint1", 1.0), ("panda_finger_joint2", -1.0)):
        joint = spec.joint(joint_name)
        body = joint.parent
        body.pos = np.asarray(body.pos) + np.array([0.0, sign * panda.FINGER_OPENING, 0.0])
        spec.delete(joint)
    for eq in list(spec.equalities):
        spec.delete(eq)
    if simplified:
        for mesh in spec.meshes:
            mesh.maxhullvert = SIMPLIFIED_MAXHULLVERT
    for geom in spec.geoms:
        # robot-robot contacts need ROBOT_BIT in conaffinity; "none" leaves robot vs obstacles only
        geom.contype = ROBOT_BIT
        geom.conaffinity = OBSTACLE_BIT if self_pairs == "none" else ROBOT_BIT | OBSTACLE_BIT
        geom.margin, geom.gap = 0.0, 0.0
        geom.name = geom.parent.name  # one collision mesh per link
    for a, b in EXCLUDED_SELF_PAIRS + (NEVER_TOUCHING_SELF_PAIRS if self_pairs == "touching" else ()):
        spec.add_exclude(bodyname1=a, bodyname2=b)
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)  # rules are explicit
    return spec


@functools.lru_cache(maxsize=6)
def _robot_spec_template(simplified: bool, self_pairs: str) -> mujoco.MjSpec:
    """`_robot_spec`, parsed once: `build_spec` edits a copy (parsing the URDF took most of a scene spec's 1.5 ms)."""
    return _robot_spec(simplified, self_pairs)


def obstacle_arrays(scene) -> dict:
    """Masked-in obstacles of a Scene (or None) as numpy arrays (zero-volume dropped)."""
    out = {"cuboids": [], "cylinders": []}
    if scene is None:
        return out
    cm = np.asarray(scene.cuboid_mask, bool)
    for c, dm, qt in zip(np.asarray(scene.cuboid_center, float)[cm], np.asarray(scene.cuboid_dims, float)[cm],
                         np.asarray(scene.cuboid_quat, float)[cm]):
        if np.all(dm > 0):
            out["cuboids"].append((c, dm, qt / np.linalg.norm(qt)))
    ym = np.asarray(scene.cylinder_mask, bool)
    for c, r, h, qt in zip(np.asarray(scene.cylinder_center, float)[ym], np.asarray(scene.cylinder_radius, float)[ym],
                           np.asarray(scene.cylinder_height, float)[ym], np.asarray(scene.cylinder_quat, float)[ym]):
        if r > 0 and h > 0:
            out["cylinders"].append((c, float(r), float(h), qt / np.linalg.norm(qt)))
    return out


def build_spec(scene=None, *, simplified: bool = False, self_pairs: str = "mpinets",
               obstacles: dict | None = None) -> mujoco.MjSpec:
    """MjSpec of the Panda at the origin plus the scene's masked-in cuboids and cylinders.

    self_pairs: "mpinets" (every pair M-pi-nets checks, the default), "touching" (without
    NEVER_TOUCHING_SELF_PAIRS) or "none" (robot vs obstacles only).
    obstacles: instead of a scene, its `obstacle_arrays` (what a check worker process receives).
    """
    if scene is not None and obstacles is not None:
        raise ValueError("build_spec: give a scene or its obstacle arrays, not both")
    spec = _robot_spec_template(simplified, self_pairs).copy()
    obs = obstacle_arrays(scene) if obstacles is None else obstacles
    world = spec.worldbody
    for i, (c, dm, qt) in enumerate(obs["cuboids"]):
        world.add_geom(name=f"cuboid{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=dm / 2, pos=c, quat=qt,
                       contype=OBSTACLE_BIT, conaffinity=0, margin=0.0, gap=0.0)
    for i, (c, r, h, qt) in enumerate(obs["cylinders"]):
        # MuJoCo cylinder size = (radius, half-height).
        world.add_geom(name=f"cylinder{i}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, h / 2, 0.0], pos=c,
                       quat=qt, contype=OBSTACLE_BIT, conaffinity=0, margin=0.0, gap=0.0)
    return spec


def build_model(scene=None, *, simplified: bool = False, obstacles: dict | None = None) -> mujoco.MjModel:
    """Compiled MjModel (7 hinge joints, qpos = arm angles) for a scene (None: robot only) or its
    `obstacle_arrays`."""
    model = build_spec(scene, simplified=simplified, obstacles=obstacles).compile()
    assert model.nq == panda.DOF, model.nq
    return model


@functools.lru_cache(maxsize=2)
def robot_model(simplified: bool = False) -> mujoco.MjModel:
    """Cached robot-only model (self-collision checks, link mesh data)."""
    return build_model(None, simplified=simplified)


def geom_names(model: mujoco.MjModel) -> list[str]:
    """Name of every geom (robot geoms are named after their link)."""
    return [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom)]
