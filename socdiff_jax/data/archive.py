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
waypoint-major). Optional labels, one per trajectory in the same order (e.g. `scene_type`), are stored as
`label_<name>` (uint8 codes) and `label_<name>_values` (the strings the codes index): `load_labels` reads
them back per group, and `load` ignores them, so an archive without labels reads as before.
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


def _encode_labels(labels: dict, counts: dict[str, int]) -> dict:
    """{label: {group: (n_group,) strings}} -> `label_<name>` codes and `label_<name>_values`."""
    out = {}
    for name, per_group in labels.items():
        if not str(name).isidentifier() or str(name).endswith("_values"):
            raise ValueError(f"encode: label name {name!r} must be an identifier not ending in _values")
        missing = set(counts) - set(per_group)
        if missing or set(per_group) - set(counts):
            raise ValueError(f"encode: label {name!r} must cover exactly the groups {sorted(counts)}, "
                             f"got {sorted(per_group)}")
        vals = []
        for g, n in counts.items():
            v = np.asarray(per_group[g]).astype(str)
            if v.shape != (n,):
                raise ValueError(f"encode: label {name!r} of group {g!r} has shape {v.shape}, expected ({n},)")
            vals.append(v)
        allv = np.concatenate(vals) if vals else np.zeros(0, str)
        uniq, codes = np.unique(allv, return_inverse=True)
        if len(uniq) > 255:
            raise ValueError(f"encode: label {name!r} has {len(uniq)} distinct values (at most 255)")
        out[f"label_{name}"] = codes.astype(np.uint8)
        out[f"label_{name}_values"] = uniq
    return out


def encode(groups: dict[str, np.ndarray], step: float = 1e-3, labels: dict | None = None) -> dict:
    """Named (n_i, H, D) float arrays -> the archive's arrays (write them with `save`).
    labels: optional {name: {group: (n_i,) strings}}, one value per trajectory (e.g. its scene type)."""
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
    out = {"format": np.asarray(FORMAT), "step": np.asarray(step), "shape": np.asarray(x.shape),
           "names": np.asarray(list(groups)), "counts": np.asarray([len(a) for a in arrays]),
           "payload": np.frombuffer(payload, np.uint8)}
    if labels:
        out.update(_encode_labels(labels, {g: len(a) for g, a in zip(groups, arrays)}))
    return out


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


def save(path, groups: dict[str, np.ndarray], step: float = 1e-3, labels: dict | None = None) -> pathlib.Path:
    """Write an archive (atomically: a killed write leaves no half file); labels as in `encode`."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **encode(groups, step, labels))
    os.replace(tmp, path)
    return path


def load(path) -> dict[str, np.ndarray]:
    """Read an archive written by `save`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return decode({k: z[k] for k in z.files})
    except (KeyError, lzma.LZMAError, ValueError, OSError) as exc:
        raise ValueError(f"{path}: cannot read as a trajectory archive ({exc})") from None


def load_labels(path) -> dict[str, dict[str, np.ndarray]]:
    """An archive's per-trajectory labels, {name: {group: (n_group,) strings}}; {} if it has none
    (archives written before labels existed, and plain float16 .npz files)."""
    with np.load(path, allow_pickle=False) as z:
        if "format" not in z.files:
            return {}
        counts = [(str(g), int(n)) for g, n in zip(z["names"], z["counts"])]
        out = {}
        for key in z.files:
            if key.startswith("label_") and not key.endswith("_values"):
                vals = z[key + "_values"][z[key]]
                per, i = {}, 0
                for g, n in counts:
                    per[g] = vals[i:i + n]
                    i += n
                out[key[len("label_"):]] = per
        return out


def load_trajectories(path) -> dict[str, np.ndarray]:
    """Named trajectory groups from either a compact archive (`save`) or a plain .npz of arrays
    (e.g. the float16 global_solutions / hybrid_solutions files the device harvests)."""
    with np.load(path, allow_pickle=False) as z:
        if "format" not in z.files:
            return {k: z[k] for k in z.files}
    return load(path)
