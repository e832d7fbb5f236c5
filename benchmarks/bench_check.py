"""Time the collision checkers: MuJoCo CPU per 50-waypoint trajectory, the numba sphere
checker per configuration, and (on a GPU, or with --mjx) MJX on K x H = 500 x 50 with
full and simplified hulls.

Usage: python benchmarks/bench_check.py [--mjx] [--K 500 --H 50]
Saves benchmarks/results/bench_check.json (bench_check_<backend>.json for MJX runs).
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import time

import numpy as np

from socdiff_jax.provenance import commit, cpu_name, machine
from socdiff_jax.check import MeshChecker, SphereChecker
from socdiff_jax.check.random_scenes import random_configs, random_scene
from socdiff_jax.robot import panda
from timing import time_calls

RESULTS = pathlib.Path(__file__).parent / "results"

#: CPU seconds of the process per timed call (median), keyed like the wall-clock numbers:
#: on a shared, overloaded machine these are the numbers to compare.
CPU_TIMES: dict = {}


def _median_time(fn, repeats: int, key: str | None = None) -> float:
    """Median wall-clock seconds of fn() after one warm-up call; its median CPU seconds go to CPU_TIMES[key]."""
    t = time_calls(fn, repeats, warmup=1)
    if key:
        CPU_TIMES[key] = t.cpu_median_s
    return t.median_s


def smooth_trajectory(rng, H: int = 50) -> np.ndarray:
    """A random straight joint-space path from NEUTRAL-ish to a random configuration (H, 7)."""
    q0 = panda.NEUTRAL + rng.uniform(0, 0.25, 7)
    q1 = random_configs(rng, 1)[0]
    return np.linspace(q0, q1, H)


def bench_cpu(rng) -> dict:
    scene = random_scene(rng, num_cuboids=20, num_cylinders=5)
    mesh = MeshChecker(scene)
    qs = random_configs(rng, 50)
    traj = smooth_trajectory(rng)
    out = {"scene": "20 random cuboids + 5 cylinders"}
    out["mujoco_50_configs_ms"] = 1e3 * _median_time(lambda: mesh.config_report(qs), 50, "mujoco_50_configs")
    out["mujoco_trajectory_50_waypoints_only_ms"] = 1e3 * _median_time(
        lambda: mesh.check_trajectory(traj, resolution_rad=1e9), 50, "mujoco_trajectory_50")
    rep = mesh.check_trajectory(traj)
    out["mujoco_trajectory_50_interpolated_ms"] = 1e3 * _median_time(lambda: mesh.check_trajectory(traj), 20)
    out["mujoco_trajectory_interpolated_configs"] = rep.num_checked
    simp = MeshChecker(scene, simplified=True)
    out["mujoco_simplified_50_configs_ms"] = 1e3 * _median_time(lambda: simp.config_report(qs), 50)
    sph = SphereChecker(scene)
    many = random_configs(rng, 5000)
    c = time.process_time()
    t = time.perf_counter()
    for q in many:
        sph.config_valid(q)
    out["spheres_per_config_single_call_us"] = 1e6 * (time.perf_counter() - t) / len(many)
    out["spheres_per_config_single_call_cpu_us"] = 1e6 * (time.process_time() - c) / len(many)
    out["spheres_per_config_batch_us"] = 1e6 * _median_time(lambda: sph.configs_valid(many), 5, "spheres_5000_configs_batch") / len(many)
    out["spheres_motion_valid_50_waypoint_path_us"] = 1e6 * _median_time(
        lambda: [sph.motion_valid(traj[i], traj[i + 1], 0.05) for i in range(len(traj) - 1)], 20)
    out["simplification"] = simplification_agreement(rng)
    out["sphere_vs_mesh"] = sphere_agreement(rng)
    out["cpu_seconds_median"] = dict(CPU_TIMES)
    out["spheres_count"] = sph.spheres.num_spheres
    out["spheres_self_pairs"] = len(sph.spheres.self_pairs)
    return out


def simplification_agreement(rng, scenes: int = 10, configs: int = 500) -> dict:
    """MuJoCo CPU: simplified hulls (maxhullvert) vs full hulls on random scenes/configs."""
    from socdiff_jax.check.mujoco_model import SIMPLIFIED_MAXHULLVERT

    env = slf = 0
    n = 0
    env_fp = env_fn = self_fp = self_fn = 0
    for _ in range(scenes):
        scene = random_scene(rng)
        qs = random_configs(rng, configs)
        a = MeshChecker(scene).config_report(qs)
        b = MeshChecker(scene, simplified=True).config_report(qs)
        env += np.sum(a["env_free"] == b["env_free"])
        slf += np.sum(a["self_free"] == b["self_free"])
        env_fn += np.sum(b["env_free"] & ~a["env_free"])  # simplified calls a colliding config free
        env_fp += np.sum(~b["env_free"] & a["env_free"])
        self_fn += np.sum(b["self_free"] & ~a["self_free"])
        self_fp += np.sum(~b["self_free"] & a["self_free"])
        n += len(qs)
    return {"maxhullvert": SIMPLIFIED_MAXHULLVERT, "configs": n, "env_agreement": env / n, "self_agreement": slf / n,
            "env_simplified_free_full_colliding": env_fn / n, "env_simplified_colliding_full_free": env_fp / n,
            "self_simplified_free_full_colliding": self_fn / n, "self_simplified_colliding_full_free": self_fp / n}


def sphere_agreement(rng, scenes: int = 10, configs: int = 400) -> dict:
    """Sphere checker vs MuJoCo mesh check: both error rates, env and self."""
    n = 0
    c = {"env_sphere_free_mesh_colliding": 0, "env_sphere_colliding_mesh_free": 0,
         "self_sphere_free_mesh_colliding": 0, "self_sphere_colliding_mesh_free": 0}
    mesh_env = mesh_self = 0
    for _ in range(scenes):
        scene = random_scene(rng)
        qs = random_configs(rng, configs)
        a = MeshChecker(scene).config_report(qs)
        b = SphereChecker(scene).config_report(qs)
        for k in ("env", "self"):
            c[f"{k}_sphere_free_mesh_colliding"] += int(np.sum(b[f"{k}_free"] & ~a[f"{k}_free"]))
            c[f"{k}_sphere_colliding_mesh_free"] += int(np.sum(~b[f"{k}_free"] & a[f"{k}_free"]))
        mesh_env += int(np.sum(~a["env_free"]))
        mesh_self += int(np.sum(~a["self_free"]))
        n += len(qs)
    out = {k: v / n for k, v in c.items()}
    out.update(configs=n, mesh_env_collision_rate=mesh_env / n, mesh_self_collision_rate=mesh_self / n)
    return out


def _time_mjx_variant(out, tag, scene, qs, simplified, self_pairs, batch_size, K, H, cuboids, cylinders, save):
    """Lower, compile, run and check one MJX variant, writing its times and agreement into out."""
    import jax

    from socdiff_jax.check import mjx as mjx_check

    ms = mjx_check.make_mjx_scene(scene, simplified=simplified, self_pairs=self_pairs)
    t = time.perf_counter()
    print(f"mjx {tag}: scene built ({cuboids} cuboids, {cylinders} cylinders), tracing for {K} x {H}"
          f"{f' in batches of {batch_size}' if batch_size else ''}", flush=True)
    lowered = mjx_check.mjx_check_batch_jit.lower(ms, qs, batch_size=batch_size)
    out[f"{tag}_lower_s"] = time.perf_counter() - t
    print(f"mjx {tag}: traced and lowered in {out[f'{tag}_lower_s']:.1f} s, compiling", flush=True)
    if save is not None:
        save(out)
    compiled = lowered.compile()
    out[f"{tag}_compile_s"] = time.perf_counter() - t - out[f"{tag}_lower_s"]
    print(f"mjx {tag}: compiled in {out[f'{tag}_compile_s']:.1f} s", flush=True)
    env, slf = compiled(ms, qs)
    env.block_until_ready()
    out[f"{tag}_compile_and_first_s"] = time.perf_counter() - t
    print(f"mjx {tag}: compile and first call {out[f'{tag}_compile_and_first_s']:.1f} s", flush=True)
    if save is not None:  # a call cut short keeps the compile time (session 5 lost a 220 s call to no output)
        save(out)
    out[f"{tag}_run_s"] = _median_time(lambda: compiled(ms, qs)[0].block_until_ready(), 5)
    stats = jax.devices()[0].memory_stats() if hasattr(jax.devices()[0], "memory_stats") else None
    if stats and "peak_bytes_in_use" in stats:
        out[f"{tag}_peak_gpu_bytes_process"] = int(stats["peak_bytes_in_use"])
    ref = MeshChecker(scene, simplified=simplified).config_report(np.asarray(qs).reshape(-1, 7))
    out[f"{tag}_env_agreement_with_mujoco_cpu"] = float(np.mean(np.asarray(env).reshape(-1) == ref["env_free"]))
    out[f"{tag}_self_agreement_with_mujoco_cpu"] = float(np.mean(np.asarray(slf).reshape(-1) == ref["self_free"]))
    if save is not None:
        save(out)


def bench_mjx(rng, K: int, H: int, save=None, cuboids: int = 20, cylinders: int = 5,
              variants=("simplified", "full")) -> dict:
    import jax
    import jax.numpy as jnp

    scene = random_scene(rng, num_cuboids=cuboids, num_cylinders=cylinders)
    qs = jnp.asarray(random_configs(rng, K * H).reshape(K, H, 7), jnp.float32)
    # cylinders are convex prisms in MJX (mesh-mesh colliders): they may dominate the compile
    out = {"backend": jax.default_backend(), "K": K, "H": H, "cuboids": cuboids, "cylinders": cylinders}
    for tag in variants:  # simplified first: it compiles faster, and a cut run keeps it
        spec, _, batch = tag.partition("@")  # e.g. "full:none@5000": 5,000 configurations per batch
        hulls, _, self_pairs = spec.partition(":")  # e.g. "simplified", "simplified:touching", "full"
        if hulls not in ("simplified", "full"):
            raise ValueError(f"MJX variant {tag!r}: hulls must be simplified or full (then :mpinets|touching|none, "
                             "then @BATCH)")
        batch_size = int(batch) if batch else None
        try:
            _time_mjx_variant(out, tag, scene, qs, hulls == "simplified", self_pairs or "mpinets", batch_size, K, H,
                              cuboids, cylinders, save)
        except Exception as e:  # noqa: BLE001 - e.g. out of GPU memory: record it and time the next variant
            out[f"{tag}_error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"
            print(f"mjx {tag}: failed: {out[f'{tag}_error']}", flush=True)
            if save is not None:
                save(out)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mjx", action="store_true", help="also time MJX even on CPU (slow compile)")
    ap.add_argument("--mjx-only", action="store_true", help="skip the CPU section (device runs)")
    ap.add_argument("--K", type=int, default=500)
    ap.add_argument("--H", type=int, default=50)
    ap.add_argument("--out", default=str(RESULTS), help="folder for the JSON result")
    ap.add_argument("--mjx-scene", default="20,5", help="MJX scene: cuboids,cylinders (random, seeded)")
    ap.add_argument("--mjx-variants", default="simplified,full",
                    help="hull sets to time, in order, each optionally :<self pairs> (mpinets, touching, none), "
                         "e.g. simplified,simplified:touching")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    result = {"machine": machine(), "cpu_machine": cpu_name(), "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "commit": commit(), "load_average_1min": os.getloadavg()[0]}
    if not args.mjx_only:
        result["cpu"] = bench_cpu(rng)
    name = "bench_check.json"
    try:
        import jax

        on_gpu = jax.default_backend() == "gpu"
    except Exception:  # noqa: BLE001
        on_gpu = False
    if on_gpu or args.mjx or args.mjx_only:
        import jax

        name = f"bench_check_{jax.default_backend()}.json"

        def save(part):
            result["mjx"] = part
            out = pathlib.Path(args.out)
            out.mkdir(parents=True, exist_ok=True)
            (out / name).write_text(json.dumps(result, indent=1))

        nc, ny = (int(x) for x in args.mjx_scene.split(","))
        result["mjx"] = bench_mjx(rng, args.K, args.H, save, cuboids=nc, cylinders=ny,
                                  variants=tuple(args.mjx_variants.split(",")))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / name).write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
