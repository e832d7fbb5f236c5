"""Model checkpoints: orbax training checkpoints and a compact export, one loader for both.

Layouts (each directory has a `config.json`):
  training run (`train.train` out_dir):
    config.json            {"format", "model", "diffusion", "normalised", "train", "meta"}
    checkpoints/<step>/    orbax (CheckpointManager, atomic, last few kept) of
                           {"step", "key", "params", "ema_params", "opt_state": {"leaf_00000": ...}}
    model/                 compact export of the final (EMA) parameters
  compact export (`save_model`):
    config.json            as above plus "params_dtype"
    params.npz             one array per parameter, named "Block_0/Conv_0/kernel";
                           bfloat16 is stored as its uint16 bit pattern (numpy has no bf16)
  orbax params (`save_model(..., compact=False)`):
    params/                orbax PyTree of the parameter dict
`load_model(path)` accepts any of the three. Every way a model directory can be bad (missing,
truncated, unreadable, parameters that do not match config.json, non-finite weights) raises
`CheckpointError`, an `InputError` (CLI exit 3) that names the file and field.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import diffusion, model
from socdiff_jax.cli import InputError

FORMAT = "socdiff_jax.model/1"
CONFIG_FILE = "config.json"
PARAMS_FILE = "params.npz"
ORBAX_PARAMS_DIR = "params"
CKPT_DIR = "checkpoints"
EXPORT_DIR = "model"


class CheckpointError(InputError, ValueError):
    """A model directory or checkpoint is missing, torn, or does not match its config.json.

    Subclasses InputError (the CLI exits 3 with the message) and ValueError (what this module
    raised before, so existing `except ValueError` callers keep working).
    """


@dataclasses.dataclass(frozen=True)
class LoadedModel:
    """A trained epsilon model ready for sampling.

    Attributes:
      params: parameter pytree (float32 unless exported in bf16 and loaded with keep_dtype).
      model_cfg: UNetConfig.
      schedule: diffusion.Schedule built from diffusion_cfg.
      diffusion_cfg: DiffusionConfig.
      meta: dict; "normalised" (bool) says whether the model works in [-1, 1] space.
    """

    params: dict
    model_cfg: model.UNetConfig
    schedule: diffusion.Schedule
    diffusion_cfg: diffusion.DiffusionConfig
    meta: dict

    @property
    def normalised(self) -> bool:
        return bool(self.meta.get("normalised", True))

    def eps(self, x: jax.Array, t: jax.Array) -> jax.Array:
        """model.apply with these params: x (H, D) or (K, H, D), t in 1..T."""
        return model.apply(self.params, self.model_cfg, x, t)

    def to_model_space(self, q: jax.Array) -> jax.Array:
        """Radians -> the space the model was trained in."""
        return diffusion.normalize(q) if self.normalised else q

    def from_model_space(self, x: jax.Array) -> jax.Array:
        """The model's space -> radians."""
        return diffusion.unnormalize(x) if self.normalised else x


def write_config(path, model_cfg, diffusion_cfg, meta: dict | None = None, **extra) -> None:
    """Write config.json (atomically: temp file then rename)."""
    meta = dict(meta or {})
    doc = {
        "format": FORMAT,
        "model": model_cfg.to_dict(),
        "diffusion": diffusion_cfg.to_dict(),
        "normalised": bool(meta.get("normalised", True)),
        "meta": meta,
        **extra,
    }
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=True, default=_json_default))
    tmp.replace(path)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON-serialisable: {type(o)}")


def read_config(path) -> dict:
    """config.json of a model directory (CheckpointError naming the file on a bad document)."""
    path = pathlib.Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"file {path}: no such file (not a model directory?)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"file {path}: cannot read model config: {exc}") from None
    if not isinstance(doc, dict):
        raise CheckpointError(f"file {path}: expected a JSON object, got {type(doc).__name__}")
    fmt = doc.get("format", FORMAT)
    if fmt != FORMAT:
        raise CheckpointError(f"file {path}: field 'format': {fmt!r} is not {FORMAT!r}")
    for field in ("model", "diffusion"):
        if field not in doc:
            raise CheckpointError(f"file {path}: field '{field}' missing")
        if not isinstance(doc[field], dict):
            raise CheckpointError(f"file {path}: field '{field}': expected an object, got {type(doc[field]).__name__}")
    return doc


def _configs(doc: dict, path) -> tuple[model.UNetConfig, diffusion.DiffusionConfig]:
    """The model and diffusion configs of a config.json document (CheckpointError when invalid)."""
    def build(field, make):
        try:
            return make(doc[field])
        except (TypeError, ValueError, KeyError, AssertionError) as exc:
            raise CheckpointError(f"file {path}: field '{field}': invalid ({type(exc).__name__}: {exc})") from None

    model_cfg = build("model", model.UNetConfig.from_dict)
    diff_cfg = build("diffusion", diffusion.DiffusionConfig.from_dict)
    if not (isinstance(diff_cfg.T, int) and diff_cfg.T >= 1):
        raise CheckpointError(f"file {path}: field 'diffusion.T': {diff_cfg.T!r} must be an integer >= 1")
    betas = build("diffusion", lambda _: diffusion.make_betas(diff_cfg.T, diff_cfg.kind, diff_cfg.beta_start,
                                                              diff_cfg.beta_end))
    if not (np.all(np.isfinite(betas)) and np.all(betas > 0) and np.all(betas < 1)):
        raise CheckpointError(f"file {path}: field 'diffusion': betas must lie in (0, 1) "
                              f"(beta_start {diff_cfg.beta_start}, beta_end {diff_cfg.beta_end})")
    return model_cfg, diff_cfg


def _leaves(tree, prefix: str = "") -> dict:
    """{"a/b/c": leaf} of a nested dict whose leaves are arrays or ShapeDtypeStructs."""
    if isinstance(tree, dict) or hasattr(tree, "items"):
        out = {}
        for k, v in tree.items():
            out.update(_leaves(v, f"{prefix}/{k}" if prefix else str(k)))
        return out
    return {prefix: tree}


def validate_params(params: dict, model_cfg: model.UNetConfig, source) -> None:
    """CheckpointError unless params has exactly the names and shapes TemporalUNet(model_cfg) makes.

    A checkpoint written for another config (other dims, kernel, blocks) fails here with the
    first mismatching parameter named, instead of a shape error deep inside the first plan.
    Non-finite weights are refused too: they would only give NaN plans.
    """
    try:
        want = _leaves(jax.eval_shape(lambda: model.init_params(model_cfg, jax.random.PRNGKey(0))))
    except Exception as exc:  # noqa: BLE001 - an impossible config (e.g. groups not dividing dims)
        raise CheckpointError(f"file {source}: field 'model': cannot build the network "
                              f"({type(exc).__name__}: {exc})") from None
    got = _leaves(params)
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    if missing or extra:
        raise CheckpointError(
            f"file {source}: parameters do not match config.json's model (written for another config?): "
            f"missing {missing[:3]}{' ...' if len(missing) > 3 else ''}, "
            f"unexpected {extra[:3]}{' ...' if len(extra) > 3 else ''}")
    for name in sorted(want):
        shape = tuple(np.shape(got[name]))
        if shape != tuple(want[name].shape):
            raise CheckpointError(f"file {source}: parameter '{name}' has shape {shape}, config.json's model "
                                  f"wants {tuple(want[name].shape)} (written for another config?)")
    for name in sorted(got):
        a = np.asarray(got[name])
        if not (np.issubdtype(a.dtype, np.floating) or a.dtype == jnp.bfloat16):
            raise CheckpointError(f"file {source}: parameter '{name}' has dtype {a.dtype}, not a float")
        if not np.all(np.isfinite(a.astype(np.float32))):
            raise CheckpointError(f"file {source}: parameter '{name}' contains NaN or inf")


def flatten_params(params: dict) -> dict[str, np.ndarray]:
    """Nested parameter dict -> {"a/b/c": array}."""
    flat = {}

    def rec(prefix, node):
        if isinstance(node, dict):
            for k, v in node.items():
                rec(f"{prefix}/{k}" if prefix else str(k), v)
        else:
            flat[prefix] = np.asarray(node)

    rec("", params)
    return flat


def unflatten_params(flat: dict) -> dict:
    """{"a/b/c": array} -> nested dict."""
    out: dict = {}
    for name, arr in flat.items():
        node = out
        parts = name.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = arr
    return out


def save_model(path, params: dict, model_cfg: model.UNetConfig, schedule_cfg: diffusion.DiffusionConfig,
               meta: dict | None = None, *, dtype=None, compact: bool = True) -> pathlib.Path:
    """Write params + config.json to path (compact npz by default, orbax with compact=False).

    dtype: None keeps the parameters' dtype; jnp.bfloat16 halves the export size.
    """
    path = pathlib.Path(path)
    path.mkdir(parents=True, exist_ok=True)
    if dtype is not None:
        params = model.cast_params(params, dtype)
    params = jax.device_get(params)
    flat = flatten_params(params)
    dtypes = {str(a.dtype) for a in flat.values()}
    if len(dtypes) != 1:
        raise ValueError(f"save_model: mixed parameter dtypes {sorted(dtypes)}")
    params_dtype = dtypes.pop()
    meta = dict(meta or {})
    meta.setdefault("num_params", model.count_params(params))
    if compact:
        if params_dtype == "bfloat16":
            flat = {k: v.view(np.uint16) for k, v in flat.items()}
        tmp = path / (PARAMS_FILE + ".tmp.npz")
        np.savez(tmp, **flat)
        tmp.replace(path / PARAMS_FILE)
    else:
        import orbax.checkpoint as ocp

        with ocp.PyTreeCheckpointer() as ckptr:
            ckptr.save((path / ORBAX_PARAMS_DIR).absolute(), params, force=True)
    write_config(path / CONFIG_FILE, model_cfg, schedule_cfg, meta, params_dtype=params_dtype)
    return path


def _load_npz(file, params_dtype: str) -> dict:
    import zipfile

    if params_dtype not in ("float32", "bfloat16", "float16", "float64"):
        raise CheckpointError(f"file {file}: field 'params_dtype': {params_dtype!r} is not a float dtype")
    try:
        # allow_pickle stays False: an object array in a hostile npz is refused, never unpickled.
        with np.load(file, allow_pickle=False) as z:
            flat = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"file {file}: cannot read parameters (truncated or not an npz?): "
                              f"{type(exc).__name__}: {exc}") from None
    if not flat:
        raise CheckpointError(f"file {file}: no parameters")
    if params_dtype == "bfloat16":
        bad = [k for k, v in flat.items() if v.dtype != np.uint16]
        if bad:
            raise CheckpointError(f"file {file}: parameter '{bad[0]}' is {flat[bad[0]].dtype}, "
                                  "config.json says bfloat16 (stored as uint16)")
        flat = {k: v.view(jnp.bfloat16) for k, v in flat.items()}
    return unflatten_params(flat)


def latest_train_checkpoint(run_dir) -> dict | None:
    """Raw dict of the newest orbax training checkpoint under run_dir/checkpoints, or None."""
    import orbax.checkpoint as ocp

    ckdir = (pathlib.Path(run_dir) / CKPT_DIR).absolute()
    if not ckdir.is_dir():
        return None
    try:
        with ocp.CheckpointManager(ckdir) as mngr:
            step = mngr.latest_step()
            if step is None:
                return None
            return mngr.restore(step, args=ocp.args.StandardRestore())
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - orbax/tensorstore raise many types for a torn checkpoint
        raise CheckpointError(f"file {ckdir}: cannot restore the latest checkpoint (truncated?): "
                              f"{type(exc).__name__}: {exc}") from None


def load_model(path, *, use_ema: bool | None = None, dtype=jnp.float32) -> LoadedModel:
    """Load a compact export, an orbax params dir, or a training run dir (latest checkpoint).

    use_ema: for a training run, take ema_params (default: when the run used EMA).
    dtype: cast the parameters (None keeps the stored dtype).
    """
    path = pathlib.Path(path)
    if path.is_file():
        path = path.parent
    if not path.is_dir():
        raise CheckpointError(f"file {path}: no such model directory")
    doc = read_config(path / CONFIG_FILE)
    model_cfg, diff_cfg = _configs(doc, path / CONFIG_FILE)
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise CheckpointError(f"file {path / CONFIG_FILE}: field 'meta': expected an object")
    meta = dict(meta)
    meta["normalised"] = bool(doc.get("normalised", meta.get("normalised", True)))
    if (path / PARAMS_FILE).is_file():
        params = _load_npz(path / PARAMS_FILE, doc.get("params_dtype", "float32"))
    elif (path / ORBAX_PARAMS_DIR).is_dir():
        import orbax.checkpoint as ocp

        try:
            with ocp.PyTreeCheckpointer() as ckptr:
                params = ckptr.restore((path / ORBAX_PARAMS_DIR).absolute())
        except Exception as exc:  # noqa: BLE001 - orbax/tensorstore raise many types for a torn checkpoint
            raise CheckpointError(f"file {path / ORBAX_PARAMS_DIR}: cannot restore parameters (truncated?): "
                                  f"{type(exc).__name__}: {exc}") from None
    elif (path / CKPT_DIR).is_dir():
        raw = latest_train_checkpoint(path)
        if raw is None:
            raise CheckpointError(f"file {path / CKPT_DIR}: no checkpoint found")
        if use_ema is None:
            use_ema = bool(doc.get("train", {}).get("ema_decay"))
        params = raw["ema_params" if use_ema else "params"]
        meta["step"] = int(raw["step"])
        meta["use_ema"] = bool(use_ema)
    else:
        raise CheckpointError(f"file {path}: no {PARAMS_FILE}, {ORBAX_PARAMS_DIR}/ or {CKPT_DIR}/ found")
    validate_params(params, model_cfg, path)
    params = jax.tree_util.tree_map(jnp.asarray, params)
    if dtype is not None:
        params = model.cast_params(params, dtype)
    return LoadedModel(params=params, model_cfg=model_cfg, schedule=diffusion.schedule_from_config(diff_cfg),
                       diffusion_cfg=diff_cfg, meta=meta)
