"""Bit-for-bit checks of the planned hybrid expert's fast kernels against the code they replace (#6).

1. `hybrid_planned._GripperJacobian` against `hybrid_expert.gripper_error_and_jacobian` (random
   configurations and targets: far, near, tiny and near-pi rotation errors);
2. `ArmRepulsion` (`_penalty_and_grad_tail`) against `_penalty_and_grad` (configurations near and
   in the obstacles of generated scenes);
3. `_geodesic_ok_ctx` / `_se3_ok_ctx` (context buffer, `_free`) against `GripperChecker.geodesic_ok` /
   `state_ok` (random states in generated scenes, free and colliding).

Usage: JAX_PLATFORMS=cpu python benchmarks/check_hybrid_kernels.py [--n 20000]; exit status 1 on a mismatch.
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    a = ap.parse_args(argv)
    from socdiff_jax.data import generate
    from socdiff_jax.data import hybrid_planned as hp
    from socdiff_jax.data.hybrid_expert import (
        _axis_angle,
        _gripper_T,
        gripper_error_and_jacobian,
    )
    from socdiff_jax.robot import panda

    rng = np.random.default_rng(0)
    lo, hi = panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1]
    bad = 0

    jac = hp._GripperJacobian()
    mism = 0
    for n in range(a.n):
        q = rng.uniform(lo, hi)
        T = _gripper_T(q[None])[0]
        kind = n % 4
        if kind == 0:
            pt, Rt = rng.uniform(-1, 1, 3), _axis_angle(rng.uniform(-2, 2, 3))
        elif kind == 1:
            pt, Rt = T[:3, 3] + rng.normal(0, 0.01, 3), _axis_angle(rng.normal(0, 0.03, 3)) @ T[:3, :3]
        elif kind == 2:
            pt, Rt = T[:3, 3], _axis_angle(rng.normal(0, 1e-8, 3)) @ T[:3, :3]
        else:
            ax = rng.normal(size=3)
            ax /= np.linalg.norm(ax)
            pt, Rt = T[:3, 3], _axis_angle(ax * (np.pi - abs(rng.normal(0, 3e-5)))) @ T[:3, :3]
        e0, J0 = gripper_error_and_jacobian(q, pt, Rt, 1e-6)
        e1, J1 = jac(q, pt, Rt, 1e-6)
        mism += not (np.array_equal(e0, e1) and np.array_equal(J0, J1))
    print(f"gripper error and Jacobian: {mism} of {a.n} differ")
    bad += mism

    scenes = []
    for fam, seed in (("tabletop", 0), ("cubby", 1), ("dresser", 3)):
        cfg = generate.GenerationConfig(scenes=(fam,), n=10, seed=seed, hybrid_expert="planned")
        for i in range(3):
            try:
                scenes.append((fam, generate.make_problem(cfg, i)[3]))
            except Exception as exc:  # noqa: BLE001 - generate.py counts these as failures too
                print(f"  {fam} {i}: problem generation failed ({exc!r:.80})")

    mism = total = pos = 0
    per = max(1, a.n // (4 * len(scenes)))
    for fam, prob in scenes:
        rep = hp.ArmRepulsion(prob.obstacles, hp.HybridPlannedConfig.repulsion_margin)
        assert rep._tail
        for _ in range(per):
            q = np.clip(prob.start + rng.normal(0, 0.6, 7), lo, hi)
            p1, g1 = rep(q)
            g0 = np.zeros(7)
            p0 = hp._penalty_and_grad(q, 1e-5, rep.tables, rep.sframe, rep.env, rep.scenter, rep.srad, rep.cub,
                                      rep.cyl, rep.margin, rep._frames, rep._world, g0)
            mism += not (p0 == p1 and np.array_equal(g0, g1))
            total += 1
            pos += p0 > 0
    print(f"arm repulsion: {mism} of {total} differ ({pos} with a positive penalty)")
    bad += mism

    mism = total = free = collide = 0
    for fam, prob in scenes:
        for margin in (0.01, 0.0):
            ch = hp.GripperChecker(prob.obstacles, margin)
            params = np.concatenate([[-1.2, -1.2, -0.2], [1.2, 1.2, 1.4], hp._shoulder(),
                                     [0.79, 0.25 * rng.uniform(0.5, 1)]]).astype(np.float64)
            R0 = _axis_angle(rng.uniform(-2, 2, 3))
            dr = rng.uniform(-2, 2, 3)
            theta = float(np.linalg.norm(dr))
            k, L = dr / theta, max(theta * 0.2, 1e-3)
            buf_g = ch.context(params, R0, k, theta, L)
            buf_s = ch.context(params)
            for _ in range(per):
                if rng.uniform() < 0.5 and len(ch.cub):  # near an obstacle: touching, in, just out
                    c = ch.cub[rng.integers(len(ch.cub)), :3]
                    x, y, z = (float(v) for v in c + rng.normal(0, 0.12, 3))
                else:
                    x, y, z = (float(v) for v in rng.uniform([-0.2, -0.9, -0.1], [1.0, 0.9, 1.2]))
                u = float(rng.uniform(0, L))
                g0 = ch.geodesic_ok(x, y, z, u / L, R0, k, theta, params)
                g1 = hp._geodesic_ok_ctx(x, y, z, u, buf_g)
                qw, qx, qy, qz = (float(v) for v in rng.normal(size=4))
                s0 = ch.state_ok(x, y, z, qw, qx, qy, qz, params)
                s1 = hp._se3_ok_ctx(x, y, z, qw, qx, qy, qz, buf_s)
                mism += (g0 != g1) + (s0 != s1)
                total += 2
                free += g0 + s0
                # the collision part alone, where the workspace rules pass
                T = np.eye(4)
                T[:3, :3], T[:3, 3] = R0, (x, y, z)
                world = np.zeros_like(ch.local)
                hp._place(T, ch.local, world)
                c0 = hp._min_clearance(world, ch.rad, ch.cub, ch.cyl, 1e-9) > 0.0
                *_, gloc, gR, skip = hp._ctx_views(buf_s)
                gx, gy, gz = (T[:3, :3] @ gloc + T[:3, 3])
                c1 = hp._free(world, ch.rad, ch.cub, ch.cyl, gx, gy, gz, gR, skip)
                mism += c0 != c1
                total += 1
                collide += not c0
    print(f"gripper state checks: {mism} of {total} differ ({free} free states; {collide} colliding poses)")
    bad += mism
    return int(bad > 0)


if __name__ == "__main__":
    raise SystemExit(main())
