"""Re-check stored expert trajectories against their own stored obstacles (MuJoCo meshes).

`socdiff data generate` keeps a trajectory only if the final mesh check passed; this module
checks that promise again after the fact, on any shard or merged file in the shard layout,
so that data made by older code (or copied between machines) can be audited and cleaned.

    report = verify_file("runs/data/shards/shard_00011.h5")
    report.bad_global  # rows whose global solution collides with its own scene
"""
from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Sequence

import numpy as np

from socdiff_jax.check.mesh import MeshChecker
from socdiff_jax.data import generate

#: The check's interpolation between waypoints (rad), as data generation's default.
DEFAULT_RESOLUTION_RAD = 0.05


@dataclasses.dataclass(frozen=True)
class VerifyReport:
    """The verdict on one file: rows whose stored solution fails the mesh check."""

    path: str
    rows: int
    global_checked: int
    hybrid_checked: int
    bad_global: tuple[int, ...]
    bad_hybrid: tuple[int, ...]
    # (row, kind, first colliding pair) of every failure, kind "global" or "hybrid".
    failures: tuple[tuple[int, str, tuple[str, str] | None], ...]

    @property
    def ok(self) -> bool:
        return not self.bad_global and not self.bad_hybrid

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["failures"] = [{"row": r, "kind": k, "pair": None if p is None else list(p)} for r, k, p in self.failures]
        d["bad_global"], d["bad_hybrid"] = list(self.bad_global), list(self.bad_hybrid)
        return d


def _row_obstacles(f, r: int) -> dict:
    """One stored row's obstacles as `io.filtered_obstacles` gives them (zero-volume padding removed)."""
    from socdiff_jax.scene import io

    row = lambda k: np.asarray(f[k][r], np.float64)
    dims, radii, heights = row("cuboid_dims"), row("cylinder_radii").reshape(-1), row("cylinder_heights").reshape(-1)
    kc, ky = io._cuboid_keep(dims), io._cylinder_keep(radii, heights)
    return {
        "cuboid_centers": row("cuboid_centers")[kc], "cuboid_dims": dims[kc], "cuboid_quats": row("cuboid_quaternions")[kc],
        "cylinder_centers": row("cylinder_centers")[ky], "cylinder_radii": radii[ky], "cylinder_heights": heights[ky],
        "cylinder_quats": row("cylinder_quaternions")[ky],
    }


def verify_file(path, *, resolution_rad: float = DEFAULT_RESOLUTION_RAD, rows: Sequence[int] | None = None,
                progress: bool = False) -> VerifyReport:
    """Mesh-check every stored global and hybrid solution of an HDF5 file in the shard layout.

    A row passes if its solution is collision-free (environment and self) at every waypoint
    and between them at `resolution_rad`, and within the joint limits.
    """
    import h5py

    from socdiff_jax.cli import InputError

    path = pathlib.Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file: {exc}") from None
    with f:
        missing = [k for k in ("global_solutions", "global_success", "cuboid_dims") if k not in f]
        if missing:
            raise InputError(f"{path}: not expert data in the shard layout (missing {', '.join(missing)})")
        n = int(f["global_success"].shape[0])
        g_ok = np.asarray(f["global_success"][()], bool)
        h_ok = np.asarray(f["hybrid_success"][()], bool) if "hybrid_success" in f else np.zeros(n, bool)
        gsol = f["global_solutions"][()]
        hsol = f["hybrid_solutions"][()] if "hybrid_solutions" in f else None
        checker, checker_key = None, None  # rows of one scene are stored together
        bad_g, bad_h, failures = [], [], []
        n_g = n_h = 0
        todo_rows = range(n) if rows is None else rows
        if progress:
            from tqdm import tqdm

            todo_rows = tqdm(todo_rows, desc=f"verify {path.name}", unit="row")
        for r in todo_rows:
            todo = [("global", gsol[r])] if g_ok[r] else []
            if h_ok[r]:
                todo.append(("hybrid", hsol[r]))
            if not todo:
                continue
            ob = _row_obstacles(f, r)
            key = generate.obstacles_key(ob)
            if key != checker_key:
                checker, checker_key = MeshChecker(generate._NumpyScene(ob)), key
            for kind, wp in todo:
                rep = checker.check_trajectory(np.asarray(wp, np.float64), resolution_rad=resolution_rad,
                                               stop_at_first=True)
                good = rep.valid
                if kind == "global":
                    n_g += 1
                else:
                    n_h += 1
                if not good:
                    (bad_g if kind == "global" else bad_h).append(int(r))
                    pair = None if rep.first_collision_pair is None else tuple(rep.first_collision_pair)
                    failures.append((int(r), kind, pair))
    return VerifyReport(str(path), n, n_g, n_h, tuple(bad_g), tuple(bad_h), tuple(failures))


def verify_run(out, *, resolution_rad: float = DEFAULT_RESOLUTION_RAD, progress: bool = True) -> list[VerifyReport]:
    """`verify_file` on every shard of a `socdiff data generate` folder (or one file)."""
    out = pathlib.Path(out)
    paths = [out] if out.is_file() else sorted((out / "shards").glob("shard_*.h5"))
    if not paths:
        from socdiff_jax.cli import InputError

        raise InputError(f"{out}: no shards (expected {out}/shards/shard_*.h5 or an HDF5 file)")
    if len(paths) == 1:  # one (merged) file: a bar over its rows
        return [verify_file(paths[0], resolution_rad=resolution_rad, progress=progress)]
    if progress:
        from tqdm import tqdm

        paths = tqdm(paths, desc="verify", unit="file")
    return [verify_file(p, resolution_rad=resolution_rad) for p in paths]


def write_clean(src, dest, report: VerifyReport) -> pathlib.Path:
    """Copy `src` to `dest` with the success flag of every failing solution cleared.

    Training reads only solutions whose `global_success` / `hybrid_success` is set, so the
    copy drops exactly the rows `report` found colliding; rows and every other array are kept.
    Written atomically (a temporary file, then a rename).
    """
    import os
    import shutil

    import h5py

    src, dest = pathlib.Path(src), pathlib.Path(dest)
    if src.resolve() == dest.resolve():
        from socdiff_jax.cli import InputError

        raise InputError(f"{dest}: the clean copy must not overwrite its source")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + f".tmp{os.getpid()}")
    shutil.copyfile(src, tmp)
    with h5py.File(tmp, "r+") as f:
        for key, bad in (("global_success", report.bad_global), ("hybrid_success", report.bad_hybrid)):
            if bad:
                flags = np.asarray(f[key][()], bool)
                flags[list(bad)] = False
                f[key][...] = flags
        f.attrs["verified"] = f"mesh check at {DEFAULT_RESOLUTION_RAD} rad: {len(report.bad_global)} global and " \
                              f"{len(report.bad_hybrid)} hybrid solutions failed and were cleared"
    os.replace(tmp, dest)
    return dest
