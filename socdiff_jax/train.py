"""DDPM epsilon-prediction training of the temporal U-Net, data-parallel, resumable.

Loss (EDMP-style inpainting): x_t = q_sample(x0, t, eps) with t ~ U{1..T}; the clean
start and goal (waypoints 0 and H-1) are written into x_t, and the MSE between the
predicted and true noise is taken over the interior waypoints 1..H-2 only (at the
endpoints the input is clean, so there is no noise to predict).

Parallelism: a 1-D Mesh over jax.devices() with axis "data"; the data set and the
TrainState are replicated, each batch is sharded on its leading axis, and XLA inserts
the gradient all-reduce. The same code runs on one device, and on several processes
(hosts) after socdiff_jax.distributed.initialize(): the mesh then spans every process's
devices, every process runs the same steps, and process 0 alone writes the shared files
(config.json, metrics.jsonl, the export, summary.json); orbax checkpoints are written
by all processes together.

Determinism and resume: every random draw (batch indices, t, noise) comes from
TrainState.key, which is checkpointed with step, params, opt_state and ema_params; a
run resumed from step k repeats exactly the steps an uninterrupted run takes after k.
metrics.jsonl records after the restored step are dropped on resume.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from socdiff_jax import checkpoint, diffusion, model
from socdiff_jax.cli import InputError

H5_KEYS = ("hybrid_solutions", "global_solutions")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (JSON-able; saved in config.json).

    Attributes:
      model: UNetConfig.
      diffusion: DiffusionConfig (T, schedule kind).
      optimizer: "sgd" (paper: lr 0.008) or "adam" (AdamW when weight_decay > 0).
      lr: peak learning rate.
      momentum: SGD momentum (the paper does not say; 0.9 by default, 0.0 = plain SGD).
      weight_decay: AdamW weight decay (adam only).
      warmup: linear warm-up steps from 0 to lr.
      lr_decay: "constant" after warm-up, or "cosine" to 0 at `steps`.
      grad_clip: global-norm gradient clip (None = off).
      batch: global batch (divisible by the number of devices).
      steps: total optimisation steps.
      ema_decay: EMA of parameters (None = off; the export then uses the raw params).
      seed: PRNG seed for init and the data order.
      log_every: steps per metrics.jsonl record (ckpt_every must be a multiple).
      ckpt_every: steps per checkpoint.
      keep_checkpoints: how many checkpoints to keep.
      normalise: train in [-1, 1] (panda.NORMALIZATION_LIMITS) instead of raw radians.
    """

    model: model.UNetConfig = model.UNetConfig()
    diffusion: diffusion.DiffusionConfig = diffusion.DiffusionConfig()
    optimizer: str = "sgd"
    lr: float = 0.008
    momentum: float = 0.9
    weight_decay: float = 0.0
    warmup: int = 50
    lr_decay: str = "constant"
    grad_clip: float | None = 1.0
    batch: int = 16384
    steps: int = 2500
    ema_decay: float | None = 0.999
    seed: int = 0
    log_every: int = 10
    ckpt_every: int = 250
    keep_checkpoints: int = 3
    normalise: bool = True

    def __post_init__(self):
        if self.optimizer not in ("sgd", "adam"):
            raise ValueError(f"TrainConfig.optimizer must be 'sgd' or 'adam', got {self.optimizer!r}")
        if self.lr_decay not in ("constant", "cosine"):
            raise ValueError(f"TrainConfig.lr_decay must be 'constant' or 'cosine', got {self.lr_decay!r}")
        if self.ckpt_every % self.log_every:
            raise ValueError("TrainConfig.ckpt_every must be a multiple of log_every")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_dict()
        d["diffusion"] = self.diffusion.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        if "model" in kw:
            kw["model"] = model.UNetConfig.from_dict(kw["model"])
        if "diffusion" in kw:
            kw["diffusion"] = diffusion.DiffusionConfig.from_dict(kw["diffusion"])
        return cls(**kw)


#: Fields that may change between a run and its resumption.
RESUMABLE_FIELDS = ("steps", "log_every", "ckpt_every", "keep_checkpoints")


@struct.dataclass
class TrainState:
    """Everything a training step reads and writes.

    Attributes:
      step: () int32, steps taken.
      params: model parameters.
      opt_state: optax state.
      ema_params: EMA of params (a copy of params when EMA is off).
      key: (2,) uint32 PRNG key for batch indices, t and noise.
    """

    step: jax.Array
    params: dict
    opt_state: optax.OptState
    ema_params: dict
    key: jax.Array


def lr_schedule(cfg: TrainConfig) -> optax.Schedule:
    """Linear warm-up to cfg.lr, then constant or cosine decay to 0 at cfg.steps."""
    warm = max(int(cfg.warmup), 0)
    if cfg.lr_decay == "cosine":
        return optax.warmup_cosine_decay_schedule(0.0, cfg.lr, max(warm, 1), max(cfg.steps, warm + 1), 0.0)
    if warm == 0:
        return optax.constant_schedule(cfg.lr)
    return optax.join_schedules(
        [optax.linear_schedule(0.0, cfg.lr, warm), optax.constant_schedule(cfg.lr)], [warm])


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """Gradient clip then SGD(momentum) or Adam(W) on lr_schedule(cfg)."""
    sched = lr_schedule(cfg)
    if cfg.optimizer == "sgd":
        opt = optax.sgd(sched, momentum=cfg.momentum if cfg.momentum else None)
    elif cfg.weight_decay:
        opt = optax.adamw(sched, weight_decay=cfg.weight_decay)
    else:
        opt = optax.adam(sched)
    parts = [optax.clip_by_global_norm(cfg.grad_clip)] if cfg.grad_clip else []
    return optax.chain(*parts, opt)


def init_state(cfg: TrainConfig) -> TrainState:
    """Fresh TrainState from cfg.seed."""
    key_init, key_train = jax.random.split(jax.random.PRNGKey(cfg.seed))
    params = model.init_params(cfg.model, key_init)
    opt_state = make_optimizer(cfg).init(params)
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=opt_state,
                      ema_params=jax.tree_util.tree_map(jnp.array, params), key=key_train)


def diffusion_loss(params: dict, mcfg: model.UNetConfig, schedule: diffusion.Schedule,
                   x0: jax.Array, t: jax.Array, noise: jax.Array) -> jax.Array:
    """Interior-waypoint epsilon MSE for clean x0 (B, H, D), t (B,) in 1..T, noise (B, H, D)."""
    B, H, D = x0.shape
    assert t.shape == (B,) and noise.shape == x0.shape, (t.shape, noise.shape, x0.shape)
    x_t = diffusion.q_sample(schedule, x0, t, noise)
    # EDMP: the clean endpoints are written into the noised sample.
    x_t = diffusion.inpaint(x_t, x0[:, 0], x0[:, -1])
    eps = model.apply(params, mcfg, x_t, t)
    err = (eps - noise)[:, 1:-1] if H > 2 else eps - noise
    return jnp.mean(jnp.square(err.astype(jnp.float32)))


def train_step(state: TrainState, batch: jax.Array, cfg: TrainConfig,
               schedule: diffusion.Schedule) -> tuple[TrainState, dict]:
    """One optimisation step on clean batch (B, H, D) in model space; pure (jit outside)."""
    B = batch.shape[0]
    key, key_t, key_noise = jax.random.split(state.key, 3)
    t = jax.random.randint(key_t, (B,), 1, schedule.T + 1)
    noise = jax.random.normal(key_noise, batch.shape, jnp.float32)
    loss, grads = jax.value_and_grad(diffusion_loss)(state.params, cfg.model, schedule, batch, t, noise)
    tx = make_optimizer(cfg)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    if cfg.ema_decay:
        # Warm-up of the EMA so early checkpoints are not dominated by the random init.
        n = state.step.astype(jnp.float32)
        decay = jnp.minimum(cfg.ema_decay, (1.0 + n) / (10.0 + n))
        ema = jax.tree_util.tree_map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema_params, params)
    else:
        ema = params
    metrics = {"loss": loss, "grad_norm": optax.tree_utils.tree_norm(grads), "lr": lr_schedule(cfg)(state.step)}
    new = TrainState(step=state.step + 1, params=params, opt_state=opt_state, ema_params=ema, key=key)
    return new, metrics


def sample_batch(data: jax.Array, key: jax.Array, batch: int) -> jax.Array:
    """batch rows of data (N, H, D) drawn uniformly with replacement."""
    idx = jax.random.randint(key, (batch,), 0, data.shape[0])
    return data[idx]


def make_mesh(devices=None) -> Mesh:
    """1-D data-parallel mesh (axis "data") over devices (default: every device of every process)."""
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("data",))


def _sync(name: str) -> None:
    """Barrier across processes (no-op in one process): files written before it are complete after it."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def _over_time(over: bool) -> bool:
    """Process 0's time-limit decision, shared by all: hosts whose clocks disagree must stop together."""
    if jax.process_count() == 1:
        return over
    from jax.experimental import multihost_utils

    return bool(multihost_utils.broadcast_one_to_all(np.asarray(over)))


@functools.lru_cache(maxsize=8)
def make_train_iteration(cfg: TrainConfig, mesh: Mesh):
    """jitted (state, data (N,H,D)) -> (state, metrics): sample a sharded batch, train_step.

    Cached on (cfg, mesh) so repeated train() calls in one process compile once.
    """
    schedule = diffusion.schedule_from_config(cfg.diffusion)
    ndev = mesh.devices.size
    if cfg.batch % ndev:
        raise ValueError(f"TrainConfig.batch={cfg.batch} not divisible by {ndev} devices")
    repl = NamedSharding(mesh, P())
    batch_sharding = NamedSharding(mesh, P("data"))

    def iteration(state, data):
        # A stream for the data order, independent of the keys train_step splits off.
        key_data = jax.random.fold_in(state.key, 0x5EED)
        batch = jax.lax.with_sharding_constraint(sample_batch(data, key_data, cfg.batch), batch_sharding)
        return train_step(state, batch, cfg, schedule)

    return jax.jit(iteration, in_shardings=(repl, repl), out_shardings=(repl, repl), donate_argnums=(0,))


# --------------------------------------------------------------------------- data


def load_trajectories(path, key: str | None = None) -> np.ndarray:
    """(N, H, 7) float32 trajectories from .npy, .npz or HDF5 (InputError naming file and field).

    HDF5 key: None takes "hybrid_solutions" if present else "global_solutions"; "all"
    concatenates both. npz: key or the only/first array.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError(f"file {path}: not found")
    suffix = path.suffix.lower()
    field = key
    try:
        if suffix == ".npy":
            arr = np.load(path, mmap_mode="r")
            field = "(array)"
        elif suffix == ".npz":
            with np.load(path) as z:
                field = key or ("trajectories" if "trajectories" in z.files else z.files[0])
                if field not in z.files:
                    raise InputError(f"file {path}: field '{field}' missing (has {z.files})")
                arr = z[field]
        elif suffix in (".h5", ".hdf5"):
            import h5py

            with h5py.File(path, "r") as f:
                if key == "all":
                    names = [k for k in H5_KEYS if k in f]
                elif key:
                    names = [key]
                else:
                    names = [next((k for k in H5_KEYS if k in f), H5_KEYS[0])]
                for k in names:
                    if k not in f:
                        raise InputError(f"file {path}: field '{k}' missing (has {list(f.keys())})")
                if not names:
                    raise InputError(f"file {path}: none of the fields {H5_KEYS}")
                field = "+".join(names)
                # M-pi-nets layout plus our `<expert>_success` flags: rows an expert did not
                # solve are zeros in its solutions array and must not reach training.
                parts = []
                for k in names:
                    rows = np.asarray(f[k], np.float32)
                    flag = k.replace("_solutions", "_success")
                    if flag != k and flag in f:
                        rows = rows[np.asarray(f[flag], bool)]
                    parts.append(rows)
                arr = np.concatenate(parts, axis=0)
        else:
            raise InputError(f"file {path}: unknown data format {suffix!r} (want .npy, .npz, .h5)")
    except (OSError, ValueError) as exc:
        raise InputError(f"file {path}: cannot read: {exc}") from exc
    arr = np.asarray(arr, np.float32)
    if arr.ndim != 3 or arr.shape[-1] != 7 or arr.shape[0] == 0:
        raise InputError(f"file {path}: field '{field}' has shape {arr.shape}, want (N, H, 7)")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"file {path}: field '{field}' has non-finite values")
    return arr


# --------------------------------------------------------------------------- loop


@dataclasses.dataclass
class TrainSummary:
    """What `train` did.

    Attributes:
      steps: step reached; resumed_from: step restored (0 for a fresh run).
      first_loss, final_loss: mean loss of the first / last logged window of the run's curve.
      wall_s: time in this call; samples_per_s: steady-state throughput (compile excluded).
      num_params; out_dir; model_dir: compact export (written at every stop; meta 'complete').
      stopped_early: True when stop_at_step or time_limit_s ended the call before cfg.steps.
    """

    steps: int
    resumed_from: int
    first_loss: float
    final_loss: float
    wall_s: float
    samples_per_s: float
    compile_s: float
    num_params: int
    out_dir: str
    model_dir: str | None
    stopped_early: bool


def _state_to_ckpt(state: TrainState) -> dict:
    leaves = jax.tree_util.tree_leaves(state.opt_state)
    return {"step": state.step, "key": state.key, "params": state.params, "ema_params": state.ema_params,
            "opt_state": {f"leaf_{i:05d}": x for i, x in enumerate(leaves)}}


def _ckpt_to_state(raw: dict, template: TrainState) -> TrainState:
    treedef = jax.tree_util.tree_structure(template.opt_state)
    leaves = [raw["opt_state"][f"leaf_{i:05d}"] for i in range(treedef.num_leaves)]
    return TrainState(step=raw["step"], params=raw["params"], opt_state=jax.tree_util.tree_unflatten(treedef, leaves),
                      ema_params=raw["ema_params"], key=raw["key"])


def _check_resumable(old: dict, cfg: TrainConfig, path) -> None:
    new = cfg.to_dict()
    diffs = [k for k in new if k not in RESUMABLE_FIELDS and old.get(k) != new[k]]
    if diffs:
        raise InputError(f"file {path}: field(s) {diffs} differ from this run's config; "
                         "use a new out dir or the same settings to resume")


def _read_metrics(path: pathlib.Path, upto: int) -> list[dict]:
    if not path.is_file():
        return []
    recs = []
    for line in path.read_text().splitlines():
        if line.strip():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # torn by a kill mid-append; steps after the checkpoint are re-logged anyway
            if isinstance(r, dict) and isinstance(r.get("step"), int) and r["step"] <= upto:
                recs.append(r)
    return recs


def _restore_newest_readable(mngr, target, ckdir) -> tuple[int | None, dict | None]:
    """(step, raw) of the newest checkpoint that restores; torn newer ones are warned about and deleted."""
    import warnings

    import orbax.checkpoint as ocp

    steps = sorted(mngr.all_steps(), reverse=True)
    for i, s in enumerate(steps):
        try:
            raw = mngr.restore(s, args=ocp.args.StandardRestore(target))
        except Exception as exc:  # noqa: BLE001 - orbax/tensorstore raise many types for a torn checkpoint
            warnings.warn(f"{ckdir}/{s}: cannot restore ({type(exc).__name__}: {exc}); trying an older one",
                          stacklevel=2)
            continue
        for torn in steps[:i]:  # the resumed run saves these steps again: clear the torn copies
            mngr.delete(torn)
        return s, raw
    if steps:
        raise InputError(f"file {ckdir}: none of the checkpoints {steps} can be restored (torn?); "
                         "use a new out dir or delete them")
    return None, None


def train(cfg: TrainConfig, data, out_dir, *, resume: bool = True, progress: bool = True,
          stop_at_step: int | None = None, time_limit_s: float | None = None,
          data_key: str | None = None, devices=None) -> TrainSummary:
    """Train (or resume) a model; checkpoints, metrics.jsonl and the compact export under out_dir.

    Args:
      cfg: TrainConfig.
      data: (N, H, D) array of trajectories in radians, or a .npy/.npz/.h5 path.
      out_dir: run directory (see socdiff_jax.checkpoint for the layout).
      resume: continue from the newest checkpoint in out_dir (else refuse to overwrite one).
      progress: show a tqdm bar.
      stop_at_step: stop (with a checkpoint) when this step is reached, before cfg.steps.
      time_limit_s: stop (with a checkpoint) after this much wall time, e.g. a job limit.
      data_key: HDF5/npz field (see load_trajectories).
      devices: devices of the data-parallel mesh (default every device of every process).
    Returns:
      TrainSummary.
    """
    import orbax.checkpoint as ocp
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    primary = jax.process_index() == 0  # the one writer of the files all processes share
    out = pathlib.Path(out_dir).absolute()
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(data, (str, pathlib.Path)):
        data = load_trajectories(data, data_key)
    data = np.asarray(data, np.float32)
    if data.ndim != 3 or data.shape[1:] != (cfg.model.horizon, cfg.model.transition_dim):
        raise InputError(f"data: shape {data.shape}, want (N, {cfg.model.horizon}, {cfg.model.transition_dim})")
    if cfg.normalise:
        data = np.asarray(diffusion.normalize(data), np.float32)

    cfg_path = out / checkpoint.CONFIG_FILE
    ckdir = out / checkpoint.CKPT_DIR
    mngr = ocp.CheckpointManager(ckdir, options=ocp.CheckpointManagerOptions(
        max_to_keep=cfg.keep_checkpoints, create=True, enable_async_checkpointing=False))
    latest = mngr.latest_step()
    if latest is not None and not resume:
        mngr.close()
        raise InputError(f"file {ckdir}: checkpoints exist; pass resume or use a new out dir")
    if latest is not None and cfg_path.is_file():
        _check_resumable(json.loads(cfg_path.read_text()).get("train", {}), cfg, cfg_path)
    _sync("socdiff_train_config_read")  # every process has read the old config before it is replaced

    meta = {"normalised": cfg.normalise, "horizon": cfg.model.horizon}
    if primary:
        checkpoint.write_config(cfg_path, cfg.model, cfg.diffusion, meta, train=cfg.to_dict())

    mesh = make_mesh(devices)
    repl = NamedSharding(mesh, P())
    template = init_state(cfg)
    state = template
    if latest is not None:
        target = jax.device_put(_state_to_ckpt(template), repl)
        try:
            latest, raw = _restore_newest_readable(mngr, target, ckdir)
        except InputError:
            mngr.close()
            raise
        state = _ckpt_to_state(raw, template)
    start_step = int(state.step)
    state = jax.device_put(state, repl)
    data_dev = jax.device_put(data, repl)  # straight from host: no extra device copy
    iteration = make_train_iteration(cfg, mesh)

    metrics_path = out / "metrics.jsonl"
    records = _read_metrics(metrics_path, start_step)
    _sync("socdiff_train_metrics_read")
    if primary:
        from socdiff_jax.scene.io import atomic_write

        atomic_write(metrics_path, lambda f: f.write("".join(json.dumps(r) + "\n" for r in records)))
    end_step = cfg.steps if stop_at_step is None else min(cfg.steps, stop_at_step)

    num_params = model.count_params(state.params)
    window, run_records = [], []
    compile_s, steady_t, steady_n = 0.0, 0.0, 0
    t_window = time.perf_counter()
    bar = tqdm(total=cfg.steps, initial=start_step, disable=not progress or not primary, desc="train", unit="step")
    step = start_step
    stopped_early = False
    with open(metrics_path if primary else os.devnull, "a") as mf:
        while step < end_step:
            t0 = time.perf_counter()
            state, m = iteration(state, data_dev)
            window.append(m)
            step += 1
            if step == start_step + 1:
                jax.block_until_ready(m)
                compile_s = time.perf_counter() - t0
                t_window = time.perf_counter()
            if step % cfg.log_every == 0 or step == end_step:
                host = jax.device_get(window)
                now = time.perf_counter()
                n_timed = len(host) - (1 if step - len(host) == start_step else 0)
                dt = now - t_window
                sps = n_timed * cfg.batch / dt if n_timed > 0 and dt > 0 else float("nan")
                if n_timed > 0:
                    steady_t, steady_n = steady_t + dt, steady_n + n_timed
                rec = {"step": step,
                       "loss": float(np.mean([h["loss"] for h in host])),
                       "loss_last": float(host[-1]["loss"]),
                       "grad_norm": float(np.mean([h["grad_norm"] for h in host])),
                       "lr": float(host[-1]["lr"]),
                       "samples_per_s": sps,
                       "window": len(host)}
                if not math.isfinite(rec["loss"]):
                    mf.write(json.dumps(rec) + "\n")
                    mngr.close()
                    raise FloatingPointError(f"non-finite loss at step {step}")
                mf.write(json.dumps(rec) + "\n")
                mf.flush()
                run_records.append(rec)
                bar.set_postfix(loss=f"{rec['loss']:.4f}", sps=f"{sps:.0f}")
                window = []
            if step % cfg.ckpt_every == 0:
                mngr.save(step, args=ocp.args.StandardSave(_state_to_ckpt(state)))
            if not window:
                t_window = time.perf_counter()  # checkpoint time stays out of samples/s
            bar.update(1)
            if (time_limit_s is not None and step < end_step
                    and _over_time(time.perf_counter() - t_start > time_limit_s)):
                stopped_early = True
                break
    bar.close()
    if step < cfg.steps:
        stopped_early = True
    if mngr.latest_step() != step and step > start_step:
        mngr.save(step, args=ocp.args.StandardSave(_state_to_ckpt(state)))
    mngr.wait_until_finished()
    mngr.close()

    # The export is written at every stop, not only at the end: a run cut by a job's time limit
    # still leaves a usable model (meta "complete" False says it is not the full recipe).
    model_dir = None
    if step > 0:
        final = state.ema_params if cfg.ema_decay else state.params
        model_dir = str(out / checkpoint.EXPORT_DIR)
        if primary:
            model_dir = str(checkpoint.save_model(out / checkpoint.EXPORT_DIR, final, cfg.model, cfg.diffusion,
                                                  dict(meta, step=step, use_ema=bool(cfg.ema_decay),
                                                       complete=not stopped_early)))
        _sync("socdiff_train_export")  # no process returns before the export exists
    all_recs = records + run_records
    summary = TrainSummary(
        steps=step, resumed_from=start_step,
        first_loss=all_recs[0]["loss"] if all_recs else float("nan"),
        final_loss=all_recs[-1]["loss"] if all_recs else float("nan"),
        wall_s=time.perf_counter() - t_start,
        samples_per_s=steady_n * cfg.batch / steady_t if steady_t > 0 else float("nan"),
        compile_s=compile_s, num_params=num_params, out_dir=str(out), model_dir=model_dir,
        stopped_early=stopped_early)
    from socdiff_jax import provenance

    if primary:
        from socdiff_jax.scene.io import atomic_write

        text = json.dumps(dict(dataclasses.asdict(summary), **provenance.provenance()), indent=2)
        atomic_write(out / "summary.json", lambda f: f.write(text))
    return summary
