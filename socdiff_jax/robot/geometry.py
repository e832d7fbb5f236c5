"""The Panda's nine collision boxes (EDMP's robot boxes) and their world AABBs.

Boxes are derived, not tabulated: each is the axis-aligned bounding box of a
collision mesh's vertices (pybullet_data ``meshes/collision/*.obj``) in a link
frame, placed at the mesh AABB centre. Layout follows EDMP (see
/work/shared/reference/edmp_costs.md, "Robot boxes"):

* link1 .. link7: one box each, in the link's own frame.
* hand: the hand mesh's box, expressed in the link7 frame (so it carries the
  hand's -45 deg yaw and a z offset of about 0.127 m).
* finger: one box covering both fingers, in the link7 frame, z offset about
  0.192 m; its y size is four times one finger mesh's y size, as EDMP used
  (that is larger than the true two-finger union, 0.103 m vs 0.106 m).

`link_box_poses` and `link_box_aabbs` are pure jnp functions of one configuration.
"""
from __future__ import annotations

import functools
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import transforms
from socdiff_jax.robot import panda
from socdiff_jax.robot.kinematics import Robot, forward_kinematics, parse_urdf_joints

#: Box names, in order (L = 9).
BOX_NAMES = ("link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand", "finger")
#: EDMP's factor on one finger's y size for the two-finger box.
FINGER_Y_FACTOR = 4.0


@struct.dataclass
class LinkBoxes:
    """Oriented boxes rigidly attached to robot frames.

    Attributes:
      frame: static, (L,) indices into `panda.FRAME_NAMES` of the frame each box hangs off.
      T_frame_box: (L, 4, 4) pose of each box centre in its frame.
      half_extents: (L, 3) half sizes along the box axes (m).
      names: static, (L,) box names (`BOX_NAMES`).
    """

    T_frame_box: jax.Array
    half_extents: jax.Array
    frame: tuple = struct.field(pytree_node=False)
    names: tuple = struct.field(pytree_node=False)

    @property
    def num_boxes(self) -> int:
        return len(self.names)


def read_obj_vertices(path) -> np.ndarray:
    """(N, 3) vertex positions of a Wavefront OBJ file ('v x y z' lines), float64."""
    verts = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                verts.append([float(x) for x in line.split()[1:4]])
    if not verts:
        raise ValueError(f"{path}: no vertices")
    return np.asarray(verts, dtype=np.float64)


def collision_origins(urdf_path=None) -> dict:
    """link name -> (4, 4) pose of its collision mesh in the link frame (URDF <collision><origin>)."""
    root = ET.parse(str(urdf_path or panda.urdf_path())).getroot()
    out = {}
    for link in root.findall("link"):
        col = link.find("collision")
        if col is None:
            continue
        org = col.find("origin")
        xyz = np.zeros(3) if org is None else np.array([float(v) for v in org.get("xyz", "0 0 0").split()])
        rpy = np.zeros(3) if org is None else np.array([float(v) for v in org.get("rpy", "0 0 0").split()])
        out[link.get("name")] = transforms.make_transform(transforms.rpy_to_rotmat(rpy), xyz)
    return out


def link_mesh_vertices(link: str) -> np.ndarray:
    """(N, 3) collision-mesh vertices of a link, in that link's frame (collision origin applied)."""
    v = read_obj_vertices(panda.collision_mesh_path(link))
    T = collision_origins()[link]
    return v @ T[:3, :3].T + T[:3, 3]


def _aabb_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points -> (centre (3,), half extents (3,)) of their axis-aligned box."""
    lo, hi = points.min(0), points.max(0)
    return (lo + hi) / 2, (hi - lo) / 2


def _fixed_chain(ancestor: str, frame: str) -> np.ndarray:
    """(4, 4) float64 pose of `frame` in `ancestor` through fixed joints of the URDF.

    Prismatic finger joints count as fixed at `panda.FINGER_OPENING`, as in `load_robot`.
    """
    joints = parse_urdf_joints(panda.urdf_path())
    T = np.eye(4)
    f = frame
    while f != ancestor:
        if f not in joints:
            raise ValueError(f"{ancestor} is not an ancestor of {frame}")
        parent, jtype, T_origin, axis, _ = joints[f]
        if jtype == "prismatic":
            T_origin = T_origin @ transforms.make_transform(np.eye(3), axis * panda.FINGER_OPENING)
        elif jtype != "fixed":
            raise ValueError(f"{frame} is not fixed to {ancestor} ({jtype} joint above {f})")
        T = T_origin @ T
        f = parent
    return T


@functools.lru_cache(maxsize=1)
def _box_tables() -> tuple[np.ndarray, np.ndarray, tuple]:
    """Box poses in their frames (L, 4, 4), half extents (L, 3), frame indices; float64."""
    T_boxes, halves, frames = [], [], []
    for i in range(1, 8):
        link = f"panda_link{i}"
        c, h = _aabb_box(link_mesh_vertices(link))
        T_boxes.append(transforms.make_transform(np.eye(3), c))
        halves.append(h)
        frames.append(panda.FRAME_INDEX[link])
    link7 = panda.FRAME_INDEX["panda_link7"]
    # Hand: mesh AABB in the hand frame, re-expressed in link7 (keeps the -45 deg yaw).
    T_7_hand = _fixed_chain("panda_link7", "panda_hand")
    c, h = _aabb_box(link_mesh_vertices("panda_hand"))
    T_boxes.append(T_7_hand @ transforms.make_transform(np.eye(3), c))
    halves.append(h)
    frames.append(link7)
    # Fingers: union of both finger meshes in the hand frame; y widened as EDMP did.
    pts = []
    for name in ("panda_leftfinger", "panda_rightfinger"):
        T_hand_f = _fixed_chain("panda_hand", name)
        v = link_mesh_vertices(name)
        pts.append(v @ T_hand_f[:3, :3].T + T_hand_f[:3, 3])
    c, h = _aabb_box(np.concatenate(pts))
    one_finger_y = np.ptp(read_obj_vertices(panda.collision_mesh_path("panda_leftfinger"))[:, 1])
    h[1] = max(h[1], FINGER_Y_FACTOR * one_finger_y / 2)
    T_boxes.append(T_7_hand @ transforms.make_transform(np.eye(3), c))
    halves.append(h)
    frames.append(link7)
    return np.stack(T_boxes), np.stack(halves), tuple(frames)


def link_boxes(robot: Robot) -> LinkBoxes:
    """The 9 robot boxes (link1..7, hand, fingers) derived from the collision meshes."""
    assert robot.frame_names == panda.FRAME_NAMES, robot.frame_names
    T, h, frames = _box_tables()
    dtype = robot.T_parent_origin.dtype
    return LinkBoxes(
        T_frame_box=jnp.asarray(T, dtype=dtype),
        half_extents=jnp.asarray(h, dtype=dtype),
        frame=frames,
        names=BOX_NAMES,
    )


def link_box_poses(robot: Robot, boxes: LinkBoxes, q: jax.Array) -> jax.Array:
    """World pose of each box centre for one configuration: q (7,) -> T_world_box (L, 4, 4)."""
    assert q.shape == (7,), q.shape
    return _box_poses(forward_kinematics(robot, q), boxes)


def _box_poses(T_world_frame: jax.Array, boxes: LinkBoxes) -> jax.Array:
    """World box poses (L, 4, 4) from every frame's world pose (F, 4, 4)."""
    # Static integer indices, not a gather with an index array: the gather's transpose is a
    # scatter-add, and boxes sharing a frame (the hand and fingers) make it collide, which
    # GPUs resolve with atomics in no fixed order (guided plans were not bit-reproducible).
    T_sel = jnp.stack([T_world_frame[int(f)] for f in boxes.frame])
    T_world_box = transforms.small_mm(T_sel, boxes.T_frame_box)
    assert T_world_box.shape == (boxes.num_boxes, 4, 4), T_world_box.shape
    return T_world_box


def box_aabbs(T_world_box: jax.Array, half_extents: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World AABBs of oriented boxes: (N, 4, 4), (N, 3) -> lo (N, 3), hi (N, 3)."""
    # Max over the 8 corners of +-R h along world axis i equals sum_j |R_ij| h_j: the
    # closed form avoids building corners. jnp.abs has gradient sign(0) = 0 at R_ij = 0,
    # where two corners tie; that is the average of their gradients, so no NaN or jump.
    R = T_world_box[..., :3, :3]
    centre = T_world_box[..., :3, 3]
    reach = transforms.small_matvec(jnp.abs(R), half_extents)
    return centre - reach, centre + reach


def link_box_aabbs(robot: Robot, boxes: LinkBoxes, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World AABBs of the robot boxes for one configuration: q (7,) -> lo (L, 3), hi (L, 3).

    The values are `box_aabbs(link_box_poses(...))`. The gradient with respect to q is the closed
    form of `_aabbs_bwd` (revolute-joint Jacobians from the forward pass's frames), not autodiff's
    transpose of the FK; `link_box_aabbs_autodiff` is the reference it is tested against.
    """
    static = (robot.joint_index, robot.parent, robot.frame_names, boxes.frame, boxes.names)
    lo, hi = _aabbs(static, q, robot.T_parent_origin, robot.axis, boxes.T_frame_box, boxes.half_extents)
    assert lo.shape == (boxes.num_boxes, 3), lo.shape
    return lo, hi


def link_box_aabbs_autodiff(robot: Robot, boxes: LinkBoxes, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`link_box_aabbs` with autodiff's gradient (the FK's transpose): the reference for tests."""
    return box_aabbs(link_box_poses(robot, boxes, q), boxes.half_extents)


def _unpack(static, Tpo, axis, Tfb, half) -> tuple[Robot, LinkBoxes]:
    joint_index, parent, frame_names, frame, names = static
    return (Robot(T_parent_origin=Tpo, axis=axis, joint_index=joint_index, parent=parent, frame_names=frame_names),
            LinkBoxes(T_frame_box=Tfb, half_extents=half, frame=frame, names=names))


@functools.lru_cache(maxsize=None)
def _joint_tables(static) -> tuple[tuple, np.ndarray]:
    """Static: the frame each revolute joint turns (J,), and (J, L) 1 where box l moves with joint j."""
    joint_index, parent, _, frame, _ = static
    J = max(joint_index) + 1
    joint_frame = tuple(joint_index.index(j) for j in range(J))
    moves = np.zeros((J, len(frame)), np.float32)
    for b, f in enumerate(frame):
        g = int(f)
        while g >= 0:
            if joint_index[g] >= 0:
                moves[joint_index[g], b] = 1.0
            g = parent[g]
    return joint_frame, moves


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _aabbs(static, q, Tpo, axis, Tfb, half):
    return link_box_aabbs_autodiff(*_unpack(static, Tpo, axis, Tfb, half), q)


def _aabbs_fwd(static, q, Tpo, axis, Tfb, half):
    robot, boxes = _unpack(static, Tpo, axis, Tfb, half)
    frames = forward_kinematics(robot, q)
    T_world_box = _box_poses(frames, boxes)
    out = box_aabbs(T_world_box, half)
    joint_frame, _ = _joint_tables(static)
    J_frames = jnp.stack([frames[f] for f in joint_frame])  # (J, 4, 4): the frames the joints turn
    return out, (J_frames, T_world_box, Tpo, axis, Tfb, half)


def _skew(w: jax.Array) -> jax.Array:
    """(..., 3) -> (..., 3, 3) with skew(w) v = w x v."""
    z = jnp.zeros_like(w[..., 0])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    return jnp.stack([jnp.stack([z, -zz, y], -1), jnp.stack([zz, z, -x], -1), jnp.stack([-y, x, z], -1)], -2)


def _aabbs_bwd(static, res, g):
    """dJ/dq from the cotangents (g_lo, g_hi) (L, 3), in closed form.

    A revolute joint j turns about the world axis w_j = R_f a_f through p_j = t_f (f: the frame it
    turns, read from the forward pass). Every box l downstream of it moves rigidly: its centre
    c_l by w_j x (c_l - p_j) and its rotation R_l by skew(w_j) R_l per radian. The AABB is
    c -+ |R| h, so its reach changes by sum_k sign(R_ik) (skew(w_j) R_l)_ik h_k (sign(0) = 0,
    as autodiff takes |x|'s derivative at 0). All elementwise: no transposed dots, no scatter.
    """
    J_frames, T_world_box, Tpo, axis, Tfb, half = res
    g_lo, g_hi = g
    joint_frame, moves = _joint_tables(static)
    a = jnp.stack([axis[f] for f in joint_frame])  # (J, 3) axes in their own frames
    w = transforms.small_matvec(J_frames[:, :3, :3], a)  # (J, 3) world axes
    p = J_frames[:, :3, 3]  # (J, 3)
    R, c = T_world_box[:, :3, :3], T_world_box[:, :3, 3]  # (L, 3, 3), (L, 3)
    dc = jnp.cross(w[:, None, :], c[None] - p[:, None])  # (J, L, 3)
    dR = transforms.small_mm(_skew(w)[:, None], R[None])  # (J, L, 3, 3)
    dreach = jnp.sum(jnp.sign(R)[None] * dR * half[None, :, None, :], axis=-1)  # (J, L, 3)
    per = jnp.sum((g_lo + g_hi)[None] * dc + (g_hi - g_lo)[None] * dreach, axis=-1)  # (J, L)
    gq = jnp.sum(jnp.asarray(moves, per.dtype) * per, axis=-1)
    return (gq.astype(J_frames.dtype), jnp.zeros_like(Tpo), jnp.zeros_like(axis), jnp.zeros_like(Tfb),
            jnp.zeros_like(half))


_aabbs.defvjp(_aabbs_fwd, _aabbs_bwd)
