"""A compact archive of expert trajectories for carrying to a device (#6).

A device call carries at most 64 MiB, and the tree takes about 25 of them. As float16, 200,000
trajectories of 50 x 7 are 140 MB; this archive quantises each joint angle to a fixed step (default
1e-3 rad, so at most 5e-4 rad off: finer than float16 for |q| > 1 rad, where float16's spacing is
1e-3 to 2e-3), takes second differences along the waypoints (smooth paths make them small), and
compresses them with LZMA: about 0.18 MB per 1,000 trajectories on our expert data (4.25 MB for
23,594), so 200,000 fit in about 36 MB.

Layout (one `.npz`, uncompressed): `format` ("socdiff.trajectory_archive/1"), `step` (rad),
`shape` (N, H, D), `names` and `counts` (the named groups, e.g. global_solutions and
hybrid_solutions, stored one after another), `payload` (uint8: LZMA of the int16 residuals,
waypoint-major).
"""
from __future__ import annotations

import lzma
import os
import pathlib

import numpy as np

FORMAT = "socdiff.trajectory_archive/1"


def _residuals(q: np.ndarray) -> np.ndarray:
    """(N, H, D) int -> second differences along H, the first two waypoints kept as value and step."""
    d1 = np.diff(q, axis=1, prepend=0)
    return np.concatenate([d1[:, :1], np.diff(d1[:, 1:], axis=1, prepend=0)], axis=1)


def _integrate(r: np.ndarray) -> np.ndarray:
    d1 = np.concatenate([r[:, :1], np.cumsum(r[:, 1:], axis=1)], axis=1)
    return np.cumsum(d1, axis=1)


def encode(groups: dict[str, np.ndarray], step: float = 1e-3) -> dict:
    """Named (n_i, H, D) float arrays -> the archive's arrays (write them with `save`)."""
    if not groups:
        raise ValueError("encode: no trajectories given")
    if not step > 0:
        raise ValueError(f"encode: step must be > 0, got {step}")
    arrays = [np.asarray(v, np.float64) for v in groups.values()]
    shapes = {a.shape[1:] for a in arrays}
    if len(shapes) != 1 or any(a.ndim != 3 for a in arrays):
        raise ValueError(f"encode: every group must be (n, H, D) with one H and D, got {[a.shape for a in arrays]}")
    x = np.concatenate(arrays)
    if not np.all(np.isfinite(x)):
        raise ValueError("encode: trajectories contain NaN or inf")
    r = _residuals(np.round(x / step).astype(np.int64))
    if r.size and (r.min() < -32768 or r.max() > 32767):
        raise ValueError(f"encode: residuals exceed int16 at step {step} rad (range {r.min()}..{r.max()}); "
                         "use a coarser step")
    payload = lzma.compress(r.astype(np.int16).tobytes(), preset=6)
    return {"format": np.asarray(FORMAT), "step": np.asarray(step), "shape": np.asarray(x.shape),
            "names": np.asarray(list(groups)), "counts": np.asarray([len(a) for a in arrays]),
            "payload": np.frombuffer(payload, np.uint8)}


def decode(arrays) -> dict[str, np.ndarray]:
    """The archive's arrays -> named (n_i, H, D) float32 trajectories."""
    if str(arrays["format"]) != FORMAT:
        raise ValueError(f"not a {FORMAT} archive (format {str(arrays['format'])!r})")
    shape = tuple(int(s) for s in arrays["shape"])
    r = np.frombuffer(lzma.decompress(np.asarray(arrays["payload"]).tobytes()), np.int16).reshape(shape)
    x = (_integrate(r.astype(np.int64)) * float(arrays["step"])).astype(np.float32)
    out, i = {}, 0
    for name, n in zip(arrays["names"], arrays["counts"]):
        out[str(name)] = x[i:i + int(n)]
        i += int(n)
    return out


def save(path, groups: dict[str, np.ndarray], step: float = 1e-3) -> pathlib.Path:
    """Write an archive (atomically: a killed write leaves no half file)."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **encode(groups, step))
    os.replace(tmp, path)
    return path


def load(path) -> dict[str, np.ndarray]:
    """Read an archive written by `save`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return decode({k: z[k] for k in z.files})
    except (KeyError, lzma.LZMAError, ValueError, OSError) as exc:
        raise ValueError(f"{path}: cannot read as a trajectory archive ({exc})") from None


def load_trajectories(path) -> dict[str, np.ndarray]:
    """Named trajectory groups from either a compact archive (`save`) or a plain .npz of arrays
    (e.g. the float16 global_solutions / hybrid_solutions files the device harvests)."""
    with np.load(path, allow_pickle=False) as z:
        if "format" not in z.files:
            return {k: z[k] for k in z.files}
    return load(path)
