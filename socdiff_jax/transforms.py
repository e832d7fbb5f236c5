"""Small rigid-transform helpers shared by every stage (quaternions are w, x, y, z).

Each function works on numpy or jax arrays alike (``xp`` is picked from the input),
so numpy-side scene generation and jitted JAX code share one definition.
"""
from __future__ import annotations

import numpy as np


def _xp(*arrays):
    for a in arrays:
        if type(a).__module__.startswith("jax"):
            import jax.numpy as jnp

            return jnp
    return np


def quat_to_rotmat(quat_wxyz):
    """(…, 4) unit quaternion (w, x, y, z) -> (…, 3, 3) rotation matrix."""
    xp = _xp(quat_wxyz)
    q = quat_wxyz / xp.linalg.norm(quat_wxyz, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def rotmat_to_quat(R):
    """(…, 3, 3) rotation matrix -> (…, 4) quaternion (w, x, y, z), w >= 0 (numpy only)."""
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    out = np.empty((R.shape[0], 4))
    for i, m in enumerate(R):
        tr = np.trace(m)
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        q = np.asarray(q)
        out[i] = q if q[0] >= 0 else -q
    return out.reshape(*batch, 4)


def rpy_to_rotmat(rpy):
    """URDF roll-pitch-yaw (fixed axes x, y, z) -> rotation matrix, (…, 3) -> (…, 3, 3)."""
    xp = _xp(rpy)
    r, p, y = rpy[..., 0], rpy[..., 1], rpy[..., 2]
    cr, sr, cp, sp, cy, sy = xp.cos(r), xp.sin(r), xp.cos(p), xp.sin(p), xp.cos(y), xp.sin(y)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return xp.stack([xp.stack(row, axis=-1) for row in rows], axis=-2)


def make_transform(R, t):
    """Rotation (…, 3, 3) and translation (…, 3) -> homogeneous (…, 4, 4)."""
    xp = _xp(R, t)
    top = xp.concatenate([R, t[..., :, None]], axis=-1)
    bottom = xp.broadcast_to(xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def axis_angle_to_rotmat(axis, angle):
    """Rodrigues: unit axis (3,) and angle (…) -> (…, 3, 3)."""
    xp = _xp(axis, angle)
    axis = xp.asarray(axis)
    x, y, z = axis[0], axis[1], axis[2]
    c, s = xp.cos(angle), xp.sin(angle)
    C = 1 - c
    rows = [
        [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
        [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
        [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_angle_between(R1, R2):
    """Geodesic angle (rad) between rotation matrices (…, 3, 3)."""
    xp = _xp(R1, R2)
    tr = xp.einsum("...ij,...ij->...", R1, R2)
    return xp.arccos(xp.clip((tr - 1.0) / 2.0, -1.0, 1.0))


# Geometry in float32 must not go through TF32: JAX lets float32 dots on recent NVIDIA GPUs round
# their inputs to TF32 (10-bit mantissa) unless told otherwise, which would move FK positions by up
# to about a millimetre (an estimate) and change J between code paths. Every jnp dot of the
# geometry uses these.
def mm(a, b):
    """a @ b at full float32 precision (jnp arrays; matmul semantics)."""
    import jax
    import jax.numpy as jnp

    return jnp.matmul(a, b, precision=jax.lax.Precision.HIGHEST)


def einsum(spec: str, *operands):
    """jnp.einsum at full float32 precision."""
    import jax
    import jax.numpy as jnp

    return jnp.einsum(spec, *operands, precision=jax.lax.Precision.HIGHEST)


# The FK and the box AABBs run on K x H configurations at every guided step. Written as dots, each
# 4x4 product is a batched matrix multiply: on a GPU a library call (or a dot kernel) per product,
# and twice that in the gradient. Written as broadcast multiply-adds they are elementwise work that
# XLA fuses with its neighbours, forward and backward, in exact float32 (no TF32 question either).
def small_mm(a, b):
    """a @ b for small matrices (..., n, k) @ (..., k, m) -> (..., n, m) as float32 multiply-adds (no dot)."""
    import jax.numpy as jnp

    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def small_matvec(A, v):
    """A v for small matrices (..., n, k), (..., k) -> (..., n) as multiply-adds (no dot); numpy in, numpy out."""
    return _xp(A, v).sum(A * v[..., None, :], axis=-1)
