"""Cross-validate MeshChecker (MuJoCo) against pybullet closest points on random scenes.

Both engines load pybullet_data's Panda URDF (fingers at 0.025 m) and collide the
convex hulls of its collision meshes. A configuration is in environment collision if
any link but link0 penetrates an obstacle (distance < 0), and in self-collision if an
allowed link pair (M-pi-nets filter, `mujoco_model.EXCLUDED_SELF_PAIRS`) penetrates.
Every disagreement is listed with both engines' signed distance to contact.

Usage: python experiments/crossval_pybullet.py [--scenes 20 --configs 500 --seed 0]
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import time

import mujoco
import numpy as np
import pybullet as pb
from tqdm import tqdm

from socdiff_jax.provenance import commit, cpu_name as machine
from socdiff_jax.check import MeshChecker
from socdiff_jax.check.mujoco_model import EXCLUDED_SELF_PAIRS, obstacle_arrays
from socdiff_jax.check.random_scenes import random_configs, random_scene
from socdiff_jax.robot import panda

OUT = pathlib.Path(__file__).parent / "results" / "crossval_pybullet.json"
#: pybullet's convex mesh shapes carry a collision margin (changeDynamics(collisionMargin=0)
#: does not remove it): its mesh-mesh distances sit 1.98 mm (p10-p90 1.97-1.99 mm) below
#: MuJoCo's exact hull distances, mesh-box/cylinder ones 0.77 mm (0.58-0.99 mm). The
#: compensated comparison adds these offsets to pybullet's distances; raw agreement is
#: reported too.
PB_OFFSET_M = {"env": 0.00077, "self": 0.00198}


class PybulletScene:
    """pybullet world with the Panda and a scene's obstacles (DIRECT mode)."""

    def __init__(self, scene):
        self.cid = pb.connect(pb.DIRECT)
        c = self.cid
        self.robot = pb.loadURDF(str(panda.urdf_path()), useFixedBase=True, physicsClientId=c)
        self.link_name = {-1: "panda_link0"}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=c)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=c)
            self.link_name[j] = info[12].decode()
        self.index = {v: k for k, v in self.link_name.items()}
        excluded = {frozenset(p) for p in EXCLUDED_SELF_PAIRS}
        links = [l for l in panda.COLLISION_LINKS]
        self.self_pairs = [(self.index[a], self.index[b]) for i, a in enumerate(links) for b in links[i + 1:]
                           if frozenset((a, b)) not in excluded]
        self.obstacles = []
        obs = obstacle_arrays(scene)
        for cen, d, q in obs["cuboids"]:
            s = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(d / 2).tolist(), physicsClientId=c)
            self.obstacles.append(pb.createMultiBody(0, s, basePosition=cen.tolist(),
                                                     baseOrientation=[q[1], q[2], q[3], q[0]], physicsClientId=c))
        for cen, r, h, q in obs["cylinders"]:
            s = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=h, physicsClientId=c)
            self.obstacles.append(pb.createMultiBody(0, s, basePosition=cen.tolist(),
                                                     baseOrientation=[q[1], q[2], q[3], q[0]], physicsClientId=c))

    def set(self, q):
        for j in range(7):
            pb.resetJointState(self.robot, j, q[j], physicsClientId=self.cid)
        for name in ("panda_leftfinger", "panda_rightfinger"):
            pb.resetJointState(self.robot, self.index[name], panda.FINGER_OPENING, physicsClientId=self.cid)

    def distances(self, q, query: float = 0.0):
        """(min env distance, env pair, min self distance, self pair) among points within `query`."""
        self.set(q)
        env, env_pair = np.inf, None
        for b in self.obstacles:
            for pt in pb.getClosestPoints(self.robot, b, query, physicsClientId=self.cid):
                if pt[3] != -1 and pt[8] < env:  # link0 (base, index -1) is ignored
                    env, env_pair = pt[8], (self.link_name[pt[3]], f"obstacle{b}")
        slf, slf_pair = np.inf, None
        for a, b in self.self_pairs:
            for pt in pb.getClosestPoints(self.robot, self.robot, query, linkIndexA=a, linkIndexB=b,
                                          physicsClientId=self.cid):
                if pt[8] < slf:
                    slf, slf_pair = pt[8], (self.link_name[a], self.link_name[b])
        return env, env_pair, slf, slf_pair

    def close(self):
        pb.disconnect(self.cid)


def mujoco_min_distance(checker: MeshChecker, q, kind: str, distmax: float = 0.1) -> float:
    """Smallest signed distance (mj_geomDistance) over env or allowed self geom pairs."""
    m, d = checker.model, checker.data
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    obstacle = m.geom_bodyid == 0
    excluded = {frozenset(p) for p in EXCLUDED_SELF_PAIRS}
    names = checker.geom_names
    best = np.inf
    fromto = np.zeros(6)
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            if kind == "env":
                if obstacle[g1] == obstacle[g2]:
                    continue
                robot_g = g2 if obstacle[g1] else g1
                if names[robot_g] == "panda_link0":
                    continue
            else:
                if obstacle[g1] or obstacle[g2] or frozenset((names[g1], names[g2])) in excluded:
                    continue
                if m.body_weldid[m.geom_bodyid[g1]] == m.body_weldid[m.geom_bodyid[g2]]:
                    continue
            best = min(best, mujoco.mj_geomDistance(m, d, g1, g2, distmax, fromto))
    return float(best)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--configs", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n_total = 0
    raw_dis_env = raw_dis_self = raw_dis_cfg = 0
    env_coll_mj = self_coll_mj = 0
    disagreements = []
    t0 = time.time()
    for s in tqdm(range(args.scenes), desc="scenes"):
        scene = random_scene(rng, num_cuboids=int(rng.integers(3, 10)), num_cylinders=int(rng.integers(1, 5)))
        qs = random_configs(rng, args.configs)
        checker = MeshChecker(scene)
        rep = checker.config_report(qs)
        world = PybulletScene(scene)
        for i, q in enumerate(qs):
            # Query slightly above 0 so near-contacts within the offsets are returned too.
            env_d, env_pair, self_d, self_pair = world.distances(q, query=max(PB_OFFSET_M.values()))
            raw_env_free, raw_self_free = not env_d < 0, not self_d < 0
            raw_dis_env += bool(rep["env_free"][i]) != raw_env_free
            raw_dis_self += bool(rep["self_free"][i]) != raw_self_free
            raw_dis_cfg += bool(rep["env_free"][i]) != raw_env_free or bool(rep["self_free"][i]) != raw_self_free
            pb_env_free = not env_d + PB_OFFSET_M["env"] < 0
            pb_self_free = not self_d + PB_OFFSET_M["self"] < 0
            n_total += 1
            env_coll_mj += not rep["env_free"][i]
            self_coll_mj += not rep["self_free"][i]
            for kind, mine, ref, pair_mj, pair_pb in (
                ("env", rep["env_free"][i], pb_env_free, rep["env_pair"][i], env_pair),
                ("self", rep["self_free"][i], pb_self_free, rep["self_pair"][i], self_pair),
            ):
                if bool(mine) == bool(ref):
                    continue
                pb_d = world.distances(q, query=0.1)[0 if kind == "env" else 2]
                disagreements.append({
                    "scene": s, "config": i, "kind": kind, "q": [float(v) for v in q],
                    "mujoco_free": bool(mine), "pybullet_free": bool(ref),
                    "mujoco_distance_m": mujoco_min_distance(checker, q, kind),
                    "pybullet_distance_m": float(pb_d),
                    "pybullet_distance_compensated_m": float(pb_d + PB_OFFSET_M[kind]),
                    "mujoco_pair": list(pair_mj) if pair_mj else None,
                    "pybullet_pair": list(pair_pb) if pair_pb else None,
                })
        world.close()
    env_dis = sum(d["kind"] == "env" for d in disagreements)
    self_dis = sum(d["kind"] == "self" for d in disagreements)
    both = len({(d["scene"], d["config"]) for d in disagreements})
    result = {
        "machine": machine(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": commit(),
        "num_scenes": args.scenes,
        "num_configurations": n_total,
        "seed": args.seed,
        "mujoco_env_collision_rate": env_coll_mj / n_total,
        "mujoco_self_collision_rate": self_coll_mj / n_total,
        "env_agreement": 1 - env_dis / n_total,
        "self_agreement": 1 - self_dis / n_total,
        "config_agreement": 1 - both / n_total,
        "num_disagreements": len(disagreements),
        "pybullet_offsets_m": PB_OFFSET_M,
        "raw_env_agreement": 1 - raw_dis_env / n_total,
        "raw_self_agreement": 1 - raw_dis_self / n_total,
        "raw_config_agreement": 1 - raw_dis_cfg / n_total,
        "max_abs_distance_at_disagreement_m": max(
            [min(abs(d["mujoco_distance_m"]), abs(d["pybullet_distance_m"])) for d in disagreements], default=0.0),
        "seconds": time.time() - t0,
        "disagreements": disagreements,
    }
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "disagreements"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
