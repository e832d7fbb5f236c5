"""Test sets by M-pi-nets' rules, deterministic from a seed.

- global: problems solved by the global expert;
- hybrid: solved by the hybrid expert (v1: the simplified one), goal revised in hindsight;
- both: hybrid-solved (revised goal) and global-solved.

Each scene family's problems come from a generation run of that family alone (problem i is a
pure function of (seed, family, i)); the first `count` solved problems by index are kept, so
the set does not depend on the number of workers. A SHA-256 over the stored arrays goes to
`checksums.json`; `verify_checksums` recomputes it.
"""
from __future__ import annotations

import hashlib
import json
import os
import pathlib

import numpy as np

from socdiff_jax.data import generate as gen
from socdiff_jax.data.global_expert import GlobalExpertConfig

#: M-pi-nets' mix per 1800 problems.
MPINETS_MIX = {"tabletop": 600, "cubby": 300, "merged_cubby": 300, "dresser": 600}


def scene_counts(size: int, mix: dict | None = None) -> dict:
    """Problems per scene family for a test set of `size` (M-pi-nets' proportions, rounded)."""
    mix = mix or MPINETS_MIX
    total = sum(mix.values())
    counts = {s: int(round(size * c / total)) for s, c in mix.items()}
    first = next(iter(counts))
    counts[first] += size - sum(counts.values())
    return counts


def array_checksum(arrays: dict) -> str:
    """SHA-256 over arrays in key order (name, dtype, shape and bytes)."""
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


#: The expert solutions' arrays, which `solutions="archive"` keeps beside a set file instead of in it.
SOLUTION_KEYS = ("global_solutions", "hybrid_solutions")


def read_solutions(path, side) -> dict:
    """The expert solutions a set written with solutions="archive" keeps beside its file `path`
    (`side`: the file's `solutions_file` attribute): {global_solutions, hybrid_solutions}."""
    from socdiff_jax.data import archive

    return archive.load(pathlib.Path(path).with_name(str(side)))


def read_set(path) -> dict:
    """Every array of an HDF5 file (a test set, or a generation run's merged file), plus the expert
    solutions from the archive beside it when the set was written with solutions="archive"."""
    import h5py

    with h5py.File(path, "r") as f:
        arrays = {k: f[k][()] for k in f.keys()}
        side = f.attrs.get("solutions_file")
    if side:
        arrays.update(read_solutions(path, side))
    return arrays


#: Which problems each set keeps (masks in the generated data) and whether goals are revised.
RULES = {
    "global": ("global_success", False),
    "hybrid": ("hybrid_success", True),
    "both": ("both_success", True),
}


def _rule_masks(global_success: np.ndarray, hybrid_success: np.ndarray) -> dict:
    """{RULES' mask key: (N,) bool}: both is hybrid-solved and global-solved."""
    g, h = np.asarray(global_success, bool), np.asarray(hybrid_success, bool)
    return {"global_success": g, "hybrid_success": h, "both_success": g & h}


def _write_set(dest: pathlib.Path, arrays: dict, name: str, seed: int, solutions: str = "inline") -> dict:
    """Write one set; returns its arrays as stored (what the checksum covers).

    solutions: "inline" (v1: the expert solutions as float32 arrays in the file) or "archive" (in
    `<name>_solutions.npz` beside it, the compact archive of `socdiff_jax.data.archive`: 1e-3 rad steps,
    about a tenth of the size, so three 1,800-problem sets stay within a device call's carry).
    """
    import h5py

    stored = dict(arrays)
    in_file = dict(arrays)
    side = None
    if solutions == "archive":
        from socdiff_jax.data import archive

        side = f"{name}_solutions.npz"
        archive.save(dest.with_name(side), {k: in_file.pop(k) for k in SOLUTION_KEYS if k in in_file})
        stored.update(read_solutions(dest, side))  # the quantised values are what is kept
    attrs = {"format": "socdiff.testset/1", "rule": name, "seed": seed, "scene_types": json.dumps(gen.SCENE_TYPES),
             "problem_types": json.dumps(gen.PROBLEM_TYPES), **({"solutions_file": side} if side else {})}
    tmp = dest.with_name(dest.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        for k, v in in_file.items():
            # gzip: the padded obstacle arrays are mostly zeros (a 1,800-problem set shrinks ~5x);
            # the checksum is over the arrays, so it does not depend on the compression
            f.create_dataset(k, data=v, **({"compression": "gzip", "compression_opts": 6} if v.ndim else {}))
        f.attrs.update(attrs)
    os.replace(tmp, dest)
    return stored


def _prefix_counts(run_dir: pathlib.Path, num_shards: int) -> tuple[int, dict]:
    """(shards done from index 0 without a gap, {rule: problems in them that satisfy it})."""
    import h5py

    counts = {name: 0 for name in RULES}
    k = 0
    while k < num_shards and gen.read_shard_summary(gen.shard_path(run_dir, k)) is not None:
        with h5py.File(gen.shard_path(run_dir, k), "r") as f:
            masks = _rule_masks(f["global_success"], f["hybrid_success"])
        for name, (mask_key, _) in RULES.items():
            counts[name] += int(masks[mask_key].sum())
        k += 1
    return k, counts


def _generate_until_enough(cfg, run_dir: pathlib.Path, count: int, *, workers: int, progress: bool) -> None:
    """Run the family's shards in rounds of max(4, 2 x workers), in index order, until the shards done
    from index 0 hold `count` problems of every rule (or all cfg.n problems are done)."""
    num = len(gen.shard_ranges(cfg.n, cfg.shard_size))
    step = max(4, 2 * workers)
    while True:
        done, counts = _prefix_counts(run_dir, num)
        if done >= num or min(counts.values()) >= count:
            return
        gen.generate(cfg, run_dir, workers=workers, progress=progress, shards=range(done, min(num, done + step)))


def build_testsets(out, *, seed: int = 0, size: int = 1800, workers: int = 1, time_limit: float = 15.0,
                   mix: dict | None = None, attempt_factor: float = 1.5, progress: bool = True,
                   hybrid_expert: str = "simple", shard_size: int = 25, solutions: str = "inline") -> dict:
    """Build the global / hybrid / both sets (M-pi-nets' rules) and write `checksums.json`.

    Per family, one generation run (both experts on every problem) of ceil(count x attempt_factor)
    problems; each set keeps the first `count` problems by index that satisfy its rule:
    global = the global expert solved it; hybrid = the hybrid expert solved it, goal pose revised
    to the FK of its last configuration; both = hybrid-solved (revised goal) and global-solved
    (our global expert solved the original goal configuration, not the revised one).
    A set with fewer problems than asked reports the shortfall. The attempts are a cap: a family's
    shards run in rounds (in index order) and stop once the problems done hold `count` of every set's
    rule, so the sets do not depend on the attempt factor once it is large enough (test).

    hybrid_expert: `GenerationConfig.hybrid_expert`: "simple" built v1 (its cubby and dresser
    shortfall: both 1,108, hybrid 1,111 of 1,800); "planned" (OMPL for the floating gripper, then
    DLS IK with obstacle repulsion) solves about twice as many. With the same seed the problems are
    the same (problem i is a function of seed, family and i), so only the hybrid verdicts differ.
    solutions: where each set keeps its expert solutions (`_write_set`): "inline" (v1) or "archive".
    """
    if solutions not in ("inline", "archive"):  # before hours of generation, not after
        raise ValueError(f"solutions must be 'inline' or 'archive', got {solutions!r}")
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    counts = scene_counts(size, mix)
    parts: dict = {name: {} for name in RULES}
    report: dict = {name: {} for name in RULES}
    for j, (scene, count) in enumerate(counts.items()):
        cfg = gen.GenerationConfig(
            scenes=(scene,), n=int(np.ceil(count * attempt_factor)) + 2, seed=seed * 1000 + j,
            shard_size=shard_size, expert=GlobalExpertConfig(time_limit=time_limit), hybrid=True,
            hybrid_expert=hybrid_expert,
        )
        run_dir = out / "runs" / scene
        _generate_until_enough(cfg, run_dir, count, workers=workers, progress=progress)
        data = read_set(gen.merge(run_dir))
        masks = _rule_masks(data["global_success"], data["hybrid_success"])
        for name, (mask_key, revise) in RULES.items():
            idx = np.flatnonzero(masks[mask_key])
            idx = idx[np.argsort(data["problem_index"][idx], kind="stable")][:count]
            sel = {k: v[idx] for k, v in data.items()}
            if revise:
                sel["goal_position"] = sel["hybrid_goal_position"]
                sel["goal_quaternion"] = sel["hybrid_goal_quaternion"]
            for k, v in sel.items():
                parts[name].setdefault(k, []).append(v)
            report[name][scene] = {"wanted": count, "kept": int(len(idx)), "attempted": int(len(data["start"])),
                                   "attempt_cap": cfg.n}
    result: dict = {"seed": seed, "size": size, "counts": counts, "hybrid_expert": hybrid_expert,
                    "solutions": solutions, "attempt_factor": attempt_factor}
    checksums = {}
    for name in RULES:
        arrays = {k: np.concatenate(v) for k, v in parts[name].items()}
        dest = out / f"{name}.h5"
        checksums[name] = array_checksum(_write_set(dest, arrays, name, seed, solutions))
        result[name] = {"file": str(dest), "checksum": checksums[name], "size": int(len(arrays["start"])),
                        "per_scene": report[name]}
    from socdiff_jax.scene.io import atomic_write

    atomic_write(out / "checksums.json", lambda f: f.write(json.dumps(checksums, indent=1)))
    atomic_write(out / "testsets.json", lambda f: f.write(json.dumps(result, indent=1)))
    return result


def verify_checksums(out) -> dict:
    """{set name: True if its file's arrays still hash to the stored checksum}."""
    out = pathlib.Path(out)
    stored = json.loads((out / "checksums.json").read_text())
    return {name: array_checksum(read_set(out / f"{name}.h5")) == digest for name, digest in stored.items()}
