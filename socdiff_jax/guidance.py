"""Guided reverse diffusion with the dynamic guidance start (Algorithm 1 of the seed paper).

Vocabulary: K samples, H waypoints, D joints, T diffusion steps.

Step convention. The paper counts denoising steps t = T, T-1, ..., 1; schedule arrays are
indexed i = t - 1. `eps_fn` and `cost_fn` receive the paper step t (1..T; the convention
of `socdiff_jax.model.apply` and `socdiff_jax.costs`), eps_fn as a (K,) int32 array, and
cost_fn gets t = 0 (raw obstacles) for the final costs.

One step of the chain at step t (Algorithm 1 order):
  1. eps = eps_fn(x_t); x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)   (Eq. 3;
     the paper writes alpha_t for the cumulative product abar_t).
  2. J_k = cost_fn(unnormalize(x0_hat_k), t) for every sample.
  3. Detector (while guidance is off): w_k = softmax(-J / lam) (Eq. 5), U_t = 1 / sum w_k^2
     (Eq. 6), U~_t = gamma U~_{t+1} + (1 - gamma) U_t with U~_{T+1} = 0, fire when
     |U~_t - U~_{t+1}| < epsilon. Guidance is applied from the firing step on (inclusive).
  4. If guiding: x_t <- x_t - w * g (Eq. 7), g = dJ/dx0_hat evaluated at x0_hat
     (`grad_through_denoiser=False`, the paper's update line: the gradient on the clean
     estimate is applied to tau_t as is), or d J(x0_hat(x_t)) / d x_t through the U-Net
     (`grad_through_denoiser=True`). Only interior waypoints move (endpoints are reset below).
  5. x_{t-1} ~ p(x_{t-1} | x_t): DDPM posterior mean from x0 = x0_hat(updated x_t, eps)
     with `eps` reused (`recompute_eps=False`, saves one U-Net forward per guided step) or
     recomputed on the updated x_t; variance "posterior" (beta tilde, DDPM's fixed-small)
     or "beta"; no noise at t = 1.
  6. Reset waypoint 0 to the start and waypoint H-1 to the goal.

Joint-space normalisation. The model may live in a normalised space x (e.g. [-1, 1] per
joint) while costs take radians: the sampler calls `cost_fn(unnormalize(x0_hat))` and takes
the gradient with respect to the model-space x0_hat, so the chain rule of `unnormalize`
(a per-joint scale (hi - lo) / 2 for the affine map) is part of g. With `step_space="radians"`
(the default) the step moves the radian trajectory by w dJ/dq, as the update line reads for a
model in raw joint angles (EDMP's, whose w the paper's settings are for): g is divided by the
square of unnormalize's slope, so for a joint of half-range 2.9 rad the step is 8.4x smaller than
the model-space one. `step_space="model"` takes w in model-space units (tau_t -= w dJ/dx), the
reading of the update line for a model trained on normalised data; it was the default until
session 14, when at K = 500 on v2 Both it solved 80.0% of 365 problems against 94.8% unguided
(dresser 42.9 against 89.1%), while the radian step was within noise of the unguided chain
(94.5 against 96.6% of 238; `experiments/results/ablate_h100_s14_v2_20261222/`).

Loop structure. `sample_chain` runs two loops: `detect_start`, a `lax.while_loop` over a
`DetectorState` that runs the unguided chain from T down until the detector fires (or
t = 0), and a second `lax.while_loop` over the remaining guided steps t = s, ..., 1 (its
trip count is traced, so it cannot be a scan). Under `vmap` over problems both loops run
until every member is done; finished members are frozen by the batched loop's select and
their bodies run at a clamped, valid t, so they stay NaN-free. `sample_chain_soft` is the
differentiable variant: one `lax.scan` over all T steps with a soft (sigmoid) or hard
guidance mask, so `jax.grad` reaches w and lam. Both draw the noise of step t from
`fold_in(key, t)`, so the same key gives the same chain whichever loop runs it.

Start-step report: guidance is applied at exactly the steps t <= start_step; start_step = 0
means guidance never ran (the detector never fired, or start="off").
"""
from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from socdiff_jax import diffusion

#: Number of guides in the sum of costs (5 IV + 7 SV), used by mode="ensemble".
NUM_GUIDES = 12

#: The paper's guidance scale ("an empirically determined guidance scale omega = 0.1"), set for its costs.
PAPER_W = 0.1
#: Our default guidance scale: the paper's w over the twelve guides, 0.1 / 12 rounded to the value measured. On v2
#: Both at K = 500 (H100, `experiments/results/ablate_h100_s18_v2_20261222/`) the sum of our twelve guides at
#: w = 0.1 solved 93.4% of 366 against 97.0% at this w (13 / 0 discordant, p = 0.00024) and was no better than the
#: unguided chain (9 / 14); at this w it beats unguided sampling (97.1 against 94.7% of 489, 18 / 6) and is level
#: with EDMP's ensemble, whose candidates each follow one guide (2 / 2). K = 32 on the CPU agreed (11 / 1).
DEFAULT_W = 0.008333

EpsFn = Callable[[jax.Array, jax.Array], jax.Array]  # (K,H,D), (K,) int32 step t -> (K,H,D)
CostFn = Callable[[jax.Array, jax.Array], jax.Array]  # (H,D) radians, () step -> ()
GuideCostFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]  # + () int32 guide -> ()


@struct.dataclass
class GuidanceConfig:
    """Parameters of the guided chain (Algorithm 1).

    Attributes:
      w: guidance scale; a pytree leaf, so it can be traced and differentiated. Default `DEFAULT_W`
        (0.1 / 12, measured on our costs in session 18); the paper's value is `PAPER_W` (0.1).
      lam: softmax temperature of Eq. 5 (paper: 0.1); a leaf.
      gamma: EMA coefficient of U~ (paper: not given; default 0.9, a ~10-step window on T=256).
      epsilon_rel: detector threshold, relative: epsilon = epsilon_rel * U~_t (epsilon_scale
        "ema", the default) or epsilon_rel * K ("K"). Default 5e-3.
      epsilon_scale: "ema" (static, default): fire when the EMA changes by less than a fraction
        of its own level, |U~_t - U~_{t+1}| < epsilon_rel U~_t. Observed on the first trained
        model (device run of 2026-12-13): a threshold scaled by K (0.5 at K = 500) was met at the
        first allowed step on every problem (all started at t = 255). Measured since from U_t
        curves (H200, session 4, `experiments/results/detector_replay/`): at large t the
        softmax is one-hot and U_T = 1, so the first EMA step (1 - gamma) U_T = 0.1 is already
        under 0.5; on a dresser problem U_t stayed exactly 1 down to the start. Scaling by U~ makes the test
        invariant to U's level: for a constant U it fires once the EMA has settled (about 29
        steps at gamma 0.9), and at the plateau otherwise.
      K: number of parallel samples (static).
      start: "dynamic", "off", an int s (guidance at t <= s), or "fixed" (guidance at
        t <= fixed_start) (static).
      fixed_start: the start step of start="fixed"; a leaf, so chains of different fixed starts
        share one compiled program (`with_traced_start` turns start=s into start="fixed",
        fixed_start=s; the planner does so at its jit boundary). A float, so that jax.grad over a
        whole config still works (its gradient is zero); compared with the integer step t. Unused
        otherwise.
      on: "x0" (cost and gradient on x0_hat, the paper) or "xt" (on the noisy x_t) (static).
      grad_through_denoiser: chain rule through eps_fn when on="x0" (static; default False).
      mode: "sum", "single:<i>" (guide i of the guide cost only) or "ensemble" (EDMP-style:
        sample k is guided by guide k * NUM_GUIDES // K) (static). The detector and the final
        costs always use the summed cost_fn.
      recompute_eps: recompute eps on the guided x_t before the reverse step (static).
      variance: "posterior" (beta tilde) or "beta" (static).
      clip_x0: clip x0_hat to [clip_lo, clip_hi] in model space before use (static; default off).
      clip_lo, clip_hi: clipping box for clip_x0 and clip_xt (model space).
      clip_xt: with on="xt", evaluate the cost and its gradient at x_t clipped to [clip_lo, clip_hi]
        (EDMP's convention: its sampler clips the interior waypoints to the joint limits before each
        guide's gradient and applies that gradient to the unclipped x_t) (static; default off). The
        step itself is not clipped. Without it a noisy x_t far outside the joint box sees the cost
        of a configuration the robot cannot take (session 7, H100: on="xt" solved 13 of 48 Both
        problems, none of 27 tabletop ones, every failure outside the joint limits).
      grad_clip: per-sample max norm of g in model space; 0 disables (static).
      step_space: "radians" (default: the update moves the trajectory in radians by w dJ/dq) or
        "model" (tau_t -= w dJ/dx in the model's normalised space); see the module notes (static).
      min_detect_steps: the detector may fire only at t <= T - min_detect_steps (static;
        default 1: never at the very first step t = T, where |U~_T - U~_{T+1}| =
        (1-gamma) U_T is an artefact of U~_{T+1} = 0).
      min_uniformity_rel: the detector may fire only once U~_t >= min_uniformity_rel * K (static;
        default 0, no gate). U_t ranges from 1 (one-hot weights) to K (uniform). With the shipped
        costs at lam = 0.1 the weights stay one-hot for the first tens of steps, so without a gate
        the relative test fires where the EMA's warm-up from U~_{T+1} = 0 flattens at U~ = 1 (about
        t = 227 at gamma 0.9), a minimum of uniformity, not the peak the paper describes. With a
        gate the flat point must also be a high one ("peak:X" variants); a chain whose U~ never
        reaches it stays unguided (unless min_start_step forces a start).
      min_start_step: if the detector has not fired by t = min_start_step, guidance starts
        there (static; 0 = never forced, then guidance may never start).
      soft_tau_rel: sigmoid width of the soft detector, as a fraction of epsilon.
      steps_per_iteration: chain steps per iteration of each while loop (static; default 1).
        Each iteration of a `lax.while_loop` on a GPU reads its predicate back to the host
        before the next one is launched; N steps per iteration make N times fewer of those
        syncs. Steps past the loop's end (the detector has fired, or t < 1) are computed and
        discarded (at most N - 1 wasted steps per loop), so it is the same chain; on a toy chain
        the results are bit-identical to N = 1, but with the U-Net XLA compiles the N copies
        into a different program, and its rounding (about 1e-7) can move a sensitive U_t and so
        the start step (CPU, K = 4: U_t equal to the start, then 0.4% apart two steps later).
      sample_steps: denoising steps of the chain (static; default 0: the model's T, the paper's chain). S in
        [2, T] runs S steps over the trained noise levels (`diffusion.respace`): fewer U-Net calls, a
        different chain (not the paper's; success must be measured). Every step count of this config is then
        in chain steps 1..S: a fixed start s guides the last s of the S steps, min_start_step and
        min_detect_steps count chain steps, the EMA's gamma weighs chain steps, and a plan's start_step and
        U_t curve are over S steps; `with_sample_steps` also keeps the detector on the same noise levels. The
        planner builds the S-step schedule; the chain functions check that the schedule they are given has S
        steps.
      w_split: the guidance scale of the second half of the samples as a multiple of w: samples k >= K // 2 take
        w * w_split, the others w (static; default 1.0, every sample at w, the paper's chain, compiled as before).
        Not the paper's: one chain then proposes candidates at two guidance strengths and the final check picks
        among all K. The scene types want different amounts of guidance: on Both the paper's chain at w / 4 gained
        dressers (+2.7 points, 18 / 6) and lost cubbies (-4.5, 0 / 10) against w (H200, session 38,
        `experiments/results/w_quarter_h200_s37_v2_20261225/`). The detector is unchanged (it runs before any
        guidance), so the start step is the default's.
    """

    w: float = DEFAULT_W
    lam: float = 0.1
    gamma: float = 0.9
    epsilon_rel: float = 5e-3
    fixed_start: float = 0.0
    K: int = struct.field(pytree_node=False, default=500)
    epsilon_scale: str = struct.field(pytree_node=False, default="ema")
    start: str | int = struct.field(pytree_node=False, default="dynamic")
    on: str = struct.field(pytree_node=False, default="x0")
    grad_through_denoiser: bool = struct.field(pytree_node=False, default=False)
    mode: str = struct.field(pytree_node=False, default="sum")
    recompute_eps: bool = struct.field(pytree_node=False, default=False)
    variance: str = struct.field(pytree_node=False, default="posterior")
    clip_x0: bool = struct.field(pytree_node=False, default=False)
    clip_lo: float = struct.field(pytree_node=False, default=-1.0)
    clip_hi: float = struct.field(pytree_node=False, default=1.0)
    clip_xt: bool = struct.field(pytree_node=False, default=False)
    grad_clip: float = struct.field(pytree_node=False, default=0.0)
    step_space: str = struct.field(pytree_node=False, default="radians")
    min_detect_steps: int = struct.field(pytree_node=False, default=1)
    min_uniformity_rel: float = struct.field(pytree_node=False, default=0.0)
    min_start_step: int = struct.field(pytree_node=False, default=0)
    soft_tau_rel: float = struct.field(pytree_node=False, default=0.1)
    steps_per_iteration: int = struct.field(pytree_node=False, default=1)
    sample_steps: int = struct.field(pytree_node=False, default=0)
    w_split: float = struct.field(pytree_node=False, default=1.0)

    def __post_init__(self):
        if not (self.start in ("dynamic", "off", "fixed") or (isinstance(self.start, int) and self.start >= 0)):
            raise ValueError(f"GuidanceConfig.start must be 'dynamic', 'off', 'fixed' or an int >= 0, got {self.start!r}")
        if self.start == "fixed" and isinstance(self.fixed_start, (int, float)) and self.fixed_start < 0:
            raise ValueError(f"GuidanceConfig.fixed_start must be >= 0, got {self.fixed_start!r}")
        if self.on not in ("x0", "xt"):
            raise ValueError(f"GuidanceConfig.on must be 'x0' or 'xt', got {self.on!r}")
        if self.variance not in ("posterior", "beta"):
            raise ValueError(f"GuidanceConfig.variance must be 'posterior' or 'beta', got {self.variance!r}")
        if self.step_space not in ("model", "radians"):
            raise ValueError(f"GuidanceConfig.step_space must be 'model' or 'radians', got {self.step_space!r}")
        if self.epsilon_scale not in ("ema", "K"):
            raise ValueError(f"GuidanceConfig.epsilon_scale must be 'ema' or 'K', got {self.epsilon_scale!r}")
        if not (self.mode in ("sum", "ensemble") or self.mode.startswith("single:")):
            raise ValueError(f"GuidanceConfig.mode must be 'sum', 'single:<i>' or 'ensemble', got {self.mode!r}")
        if self.clip_xt and self.on != "xt":
            raise ValueError("GuidanceConfig.clip_xt clips x_t for the guidance gradient, so it needs on='xt'")
        if not (isinstance(self.min_uniformity_rel, (int, float)) and 0 <= self.min_uniformity_rel <= 1):
            raise ValueError(f"GuidanceConfig.min_uniformity_rel must be in [0, 1] (a fraction of K), "
                             f"got {self.min_uniformity_rel!r}")
        if not (isinstance(self.steps_per_iteration, int) and self.steps_per_iteration >= 1):
            raise ValueError(f"GuidanceConfig.steps_per_iteration must be an int >= 1, got {self.steps_per_iteration!r}")
        if not (isinstance(self.w_split, (int, float)) and not isinstance(self.w_split, bool)
                and math.isfinite(self.w_split) and self.w_split >= 0):
            raise ValueError(f"GuidanceConfig.w_split must be a finite number >= 0 (the second half's scale as a "
                             f"multiple of w), got {self.w_split!r}")
        if not (isinstance(self.sample_steps, int) and not isinstance(self.sample_steps, bool)
                and (self.sample_steps == 0 or self.sample_steps >= 2)):
            raise ValueError(f"GuidanceConfig.sample_steps must be 0 (the model's T) or an int >= 2, "
                             f"got {self.sample_steps!r}")

    def with_sample_steps(self, steps: int, T: int) -> "GuidanceConfig":
        """This config on a chain of `steps` respaced steps of a T-step model, its detector kept on the same noise
        levels: one chain step spans r = T / steps model steps, so gamma becomes gamma^r (the EMA forgets as much
        per noise level) and epsilon_rel becomes r epsilon_rel (U~ moves about r times as far in a step). Without
        it a 32-step chain at gamma 0.9 is still warming its EMA at the end and never starts guidance (CPU probe,
        session 29: tabletop example, K = 64: start step 0 of 32; with it 28 of 32, against 235 of 256 at T).
        Fixed starts and min_start_step are left in chain steps. steps == T gives this config with sample_steps 0."""
        if steps == T:
            return self.replace(sample_steps=0)
        r = T / steps
        return self.replace(sample_steps=int(steps), gamma=float(self.gamma) ** r,
                            epsilon_rel=float(self.epsilon_rel) * r)

    def sample_scales(self, K: int):
        """(K,) guidance scale of each sample: w, and w * w_split for the samples k >= K // 2."""
        w = jnp.asarray(self.w)
        return jnp.where(jnp.arange(K) >= K // 2, w * self.w_split, w)

    @property
    def single_guide(self) -> int | None:
        """Guide I of mode "single:I" (the one guide every candidate takes), else None; ValueError when I is not
        an integer (PlannerConfig also checks it against the cost config's guides)."""
        if not self.mode.startswith("single:"):
            return None
        return int(self.mode.split(":", 1)[1])

    @property
    def epsilon(self):
        """Absolute detector threshold (U units) of epsilon_scale "K"."""
        return self.epsilon_rel * self.K

    def threshold(self, u_ema):
        """Absolute detector threshold at smoothed uniformity u_ema (U units)."""
        return self.epsilon_rel * (u_ema if self.epsilon_scale == "ema" else self.K)

    def above_floor(self, u_ema):
        """Is u_ema at or above the detector's uniformity floor min_uniformity_rel * K (array or float)."""
        return u_ema >= self.min_uniformity_rel * self.K


@struct.dataclass
class DetectorState:
    """Carry of the chain loops.

    Attributes:
      x: (K, H, D) current sample x_t (model space).
      t: () int32 current paper step (the step not yet taken); 0 when the chain is finished.
      u_ema_prev: () U~_{t+1}.
      u_curve: (T,) U_t at index t-1 (0 where not computed).
      u_ema_curve: (T,) U~_t at index t-1 (0 where not computed).
      fired: () bool, guidance active.
      done: () bool, this loop has nothing left to do.
    """

    x: jax.Array
    t: jax.Array
    u_ema_prev: jax.Array
    u_curve: jax.Array
    u_ema_curve: jax.Array
    fired: jax.Array
    done: jax.Array


@struct.dataclass
class ChainResult:
    """Output of one guided chain.

    Attributes:
      trajectories: (K, H, D) final samples in radians.
      cost: (K,) cost_fn at t = 0 of each sample.
      start_step: () int32 (hard chain) or float (soft chain: expected start step);
        guidance ran at t <= start_step, 0 = never.
      u_curve: (T,) U_t, index t-1.
      u_ema_curve: (T,) U~_t, index t-1.
      guide_mask: (T,) guidance weight applied at step t (index t-1), 0/1 for the hard chain.
    """

    trajectories: jax.Array
    cost: jax.Array
    start_step: jax.Array
    u_curve: jax.Array
    u_ema_curve: jax.Array
    guide_mask: jax.Array


# --------------------------------------------------------------------------- helpers


def uniformity(cost: jax.Array, lam) -> jax.Array:
    """Eq. 6: U = 1 / sum_k softmax(-J/lam)_k^2 for cost (K,), computed in log space."""
    # Non-finite costs get zero weight instead of poisoning the softmax.
    a = jnp.where(jnp.isfinite(cost), -cost / lam, -jnp.inf)
    a = jnp.where(jnp.all(a == -jnp.inf), 0.0, a)  # all bad: uniform, keeps U finite
    # 1/sum w^2 = (sum e^a)^2 / sum e^{2a}
    return jnp.exp(2.0 * jax.nn.logsumexp(a) - jax.nn.logsumexp(2.0 * a))


def guide_assignment(K: int, num_guides: int = NUM_GUIDES) -> jax.Array:
    """(K,) int32 guide of each sample in ensemble mode: contiguous slices, guide k*G//K."""
    return (jnp.arange(K) * num_guides) // K


def _interior_mask(H: int, dtype):
    """(H, 1) mask, 0 at the endpoints (they are reset every step)."""
    m = jnp.ones((H, 1), dtype)
    return m.at[0].set(0.0).at[-1].set(0.0)


class _Chain:
    """Closure of the per-step functions shared by the hard and soft chains (not a pytree)."""

    def __init__(self, eps_fn, cost_fn, schedule, cfg, guide_cost_fn, unnormalize, T, value_and_grad_fn=None,
                 guide_cost_total=False):
        self.eps_fn, self.cost_fn, self.cfg = eps_fn, cost_fn, cfg
        self.value_and_grad_fn = value_and_grad_fn
        # (guide cost, J or None) of one trajectory: with guide_cost_total, guide_cost_fn returns that pair itself
        if guide_cost_fn is None or guide_cost_total:
            self.guide_pair_fn = guide_cost_fn
        else:
            self.guide_pair_fn = lambda q, t, i: (guide_cost_fn(q, t, i), None)
        self.guide_cost_fn = None if guide_cost_fn is None else (lambda q, t, i: self.guide_pair_fn(q, t, i)[0])
        self.unnorm = unnormalize if unnormalize is not None else (lambda q: q)
        self.schedule = schedule
        self.T = T
        K = cfg.K
        if cfg.mode == "sum":
            self.guide_index = None
        else:
            if guide_cost_fn is None:
                raise ValueError(f"mode={cfg.mode!r} needs guide_cost_fn(traj, t, guide)")
            if cfg.mode == "ensemble":
                self.guide_index = guide_assignment(K)
            else:
                self.guide_index = jnp.full((K,), cfg.single_guide, jnp.int32)

    def eps(self, x, t):
        """eps_fn on (K,H,D) at paper step t."""
        K = x.shape[0]
        with jax.named_scope("denoise"):
            e = self.eps_fn(x, jnp.full((K,), t, jnp.int32))
        assert e.shape == x.shape, (e.shape, x.shape)
        return e

    def x0(self, x, eps, t):
        """Eq. 3: predicted clean sample."""
        x0 = diffusion.predict_x0(self.schedule, x, t, eps)
        if self.cfg.clip_x0:
            x0 = jnp.clip(x0, self.cfg.clip_lo, self.cfg.clip_hi)
        return x0

    def costs(self, x, t):
        """(K,) summed cost of model-space samples x (K,H,D) at step t."""
        return jax.vmap(lambda xi: self.cost_fn(self.unnorm(xi), t))(x)

    def _guide_value_grad(self, x, t):
        """(K,) guide cost, (K,H,D) its gradient w.r.t. model-space x, and (K,) J of the same samples where the
        guide function gave it on the way (guide_cost_total), else None."""
        if self.guide_index is None and self.value_and_grad_fn is not None:
            # a supplied (J, g in radians): pull g back through unnormalize (chain rule)
            def one(xi):
                q, vjp = jax.vjp(self.unnorm, xi)
                J, gq = self.value_and_grad_fn(q, t)
                return J, vjp(gq.astype(q.dtype))[0]

            return (*jax.vmap(one)(x), None)
        if self.guide_index is None:
            f = lambda xi, gi: (self.cost_fn(self.unnorm(xi), t), None)
        else:
            f = lambda xi, gi: self.guide_pair_fn(self.unnorm(xi), t, gi)
        gi = self.guide_index if self.guide_index is not None else jnp.zeros((x.shape[0],), jnp.int32)
        (val, J), g = jax.vmap(jax.value_and_grad(f, has_aux=True))(x, gi)
        return val, g, J

    def guidance(self, x, eps, t):
        """(K,H,D) guidance direction g at step t and (K,) summed cost J(x0_hat)."""
        cfg = self.cfg
        with jax.named_scope("guide"):
            x0 = self.x0(x, eps, t)
            if cfg.on == "xt":
                xg = jnp.clip(x, cfg.clip_lo, cfg.clip_hi) if cfg.clip_xt else x
                _, g, _ = self._guide_value_grad(xg, t)
                J = self.costs(x0, t)
            elif cfg.grad_through_denoiser:
                gi = self.guide_index

                def total(xx):
                    x0_ = self.x0(xx, self.eps(xx, t), t)
                    if gi is None:
                        return jnp.sum(self.costs(x0_, t))
                    return jnp.sum(jax.vmap(lambda a, b: self.guide_cost_fn(self.unnorm(a), t, b))(x0_, gi))

                g = jax.grad(total)(x)
                J = self.costs(x0, t)
            else:
                val, g, J_guide = self._guide_value_grad(x0, t)
                if self.guide_index is None:
                    J = val
                else:  # the summed J for U_t: from the guide function's own pass if it gave one, else cost_fn again
                    J = J_guide if J_guide is not None else self.costs(x0, t)
            if cfg.step_space == "radians":
                # dq/dx per entry of an affine unnormalize (1 for raw radians): dq = (dq/dx)^2 dJ/dx = dJ/dq
                slope = jax.jvp(self.unnorm, (x0[0],), (jnp.ones_like(x0[0]),))[1]
                g = g / (slope * slope)[None]
            if cfg.grad_clip > 0:
                n = jnp.sqrt(jnp.sum(g * g, axis=(1, 2), keepdims=True))
                # clamp the norm from below so that g = 0 gives scale 1, not 0/0
                g = g * jnp.minimum(1.0, cfg.grad_clip / jnp.maximum(n, 1e-12))
            g = g * _interior_mask(x.shape[1], x.dtype)[None]
        return g, J

    def scale(self, x):
        """The guidance scale to multiply g (K,H,D) by: w, or with w_split != 1 each sample's (K,1,1) scale in
        x's dtype. The default keeps the scalar, so its program is the one compiled before w_split existed."""
        cfg = self.cfg
        if cfg.w_split == 1.0:
            return cfg.w
        return cfg.sample_scales(x.shape[0]).astype(x.dtype)[:, None, None]

    def reverse(self, x, eps, t, key, start, goal):
        """x_{t-1} ~ p(x_{t-1} | x_t) with endpoints reset; no noise at t = 1."""
        x0 = self.x0(x, eps, t)
        mean, var, _ = diffusion.posterior(self.schedule, x0, x, t)
        if self.cfg.variance == "beta":
            var = self.schedule.at("betas", t).astype(x.dtype)
        z = jax.random.normal(jax.random.fold_in(key, t), x.shape, x.dtype)
        x_prev = mean + jnp.where(t > 1, jnp.sqrt(var), 0.0) * z
        return diffusion.inpaint(x_prev, start, goal)

    def detect(self, J, u_ema_prev, t, lam, gamma):
        """U_t, U~_t and |U~_t - U~_{t+1}| from the (K,) costs."""
        with jax.named_scope("detect"):
            u = uniformity(J, lam)
            u_ema = gamma * u_ema_prev + (1.0 - gamma) * u
        return u, u_ema, jnp.abs(u_ema - u_ema_prev)

    def fire_rule(self, t, delta, u_ema):
        """() bool: does guidance start at step t (hard rule)."""
        cfg = self.cfg
        if cfg.start == "off":
            return jnp.asarray(False)
        if cfg.start == "fixed":
            return t <= cfg.fixed_start
        if cfg.start != "dynamic":
            return t <= int(cfg.start)
        ok = (t <= self.T - cfg.min_detect_steps) & (delta < cfg.threshold(u_ema))
        if cfg.min_uniformity_rel > 0:
            ok = ok & cfg.above_floor(u_ema)
        if cfg.min_start_step > 0:
            ok = ok | (t <= cfg.min_start_step)
        return ok


def with_traced_start(cfg: GuidanceConfig) -> GuidanceConfig:
    """The same chain with an int start carried as the traced leaf `fixed_start` (start="fixed").

    A static start is part of the config's tree structure, so every fixed start compiles its own
    program (about 45 s at K = 500 on an H100, session 10); as a leaf they share one. Other
    starts are returned unchanged.
    """
    if isinstance(cfg.start, int) and not isinstance(cfg.start, bool):
        return cfg.replace(start="fixed", fixed_start=float(cfg.start))
    return cfg


def _chain_steps(schedule, cfg: GuidanceConfig) -> int:
    """The schedule's step count T, checked against cfg.sample_steps (0: any)."""
    T = int(jnp.shape(schedule.betas)[0])
    if cfg.sample_steps and cfg.sample_steps != T:
        raise ValueError(f"GuidanceConfig.sample_steps = {cfg.sample_steps} needs a schedule of that many steps "
                         f"(diffusion.respace; the planner builds it), got one of {T}")
    return T


def _steps(body, active, n: int):
    """A while-loop body doing n steps of `body`; a step taken while `active(state)` is False
    leaves the state as it was (so n steps per iteration give the same loop as one)."""
    if n == 1:
        return body

    def multi(s):
        for _ in range(n):
            nxt = body(s)
            keep = active(s)
            # the barrier keeps XLA from fusing across steps, so each step rounds as it does alone
            s = jax.lax.optimization_barrier(jax.tree_util.tree_map(lambda a, b: jnp.where(keep, b, a), s, nxt))
        return s

    return multi


def _initial_x(key, K, H, D, start, goal, dtype):
    """x_T ~ N(0, I) with the endpoints written in (as the training q_sample does)."""
    x = jax.random.normal(key, (K, H, D), dtype)
    return diffusion.inpaint(x, start, goal)


# --------------------------------------------------------------------------- hard chain


def detect_start(chain: _Chain, x_T, start, goal, key_noise, cfg: GuidanceConfig) -> DetectorState:
    """Unguided chain from t = T until the detector fires (state holds x_s, t = s) or t = 0."""
    T = chain.T
    dtype = x_T.dtype

    def cond(s: DetectorState):
        return ~s.done

    def body(s: DetectorState):
        t = jnp.maximum(s.t, 1)  # finished members of a vmapped batch still run the body
        eps = chain.eps(s.x, t)
        J = chain.costs(chain.x0(s.x, eps, t), t)
        u, u_ema, delta = chain.detect(J, s.u_ema_prev, t, cfg.lam, cfg.gamma)
        fire = chain.fire_rule(t, delta, u_ema)
        x_next = jnp.where(fire, s.x, chain.reverse(s.x, eps, t, key_noise, start, goal))
        t_next = jnp.where(fire, t, t - 1)
        return DetectorState(
            x=x_next,
            t=t_next,
            # on firing keep U~_{t+1}: the guided loop recomputes step t from it
            u_ema_prev=jnp.where(fire, s.u_ema_prev, u_ema),
            u_curve=s.u_curve.at[t - 1].set(u),
            u_ema_curve=s.u_ema_curve.at[t - 1].set(u_ema),
            fired=fire,
            done=fire | (t_next <= 0),
        )

    s0 = DetectorState(
        x=x_T,
        t=jnp.asarray(T, jnp.int32),
        u_ema_prev=jnp.zeros((), dtype),  # U~_{T+1} = 0
        u_curve=jnp.zeros((T,), dtype),
        u_ema_curve=jnp.zeros((T,), dtype),
        fired=jnp.asarray(False),
        done=jnp.asarray(False),
    )
    return jax.lax.while_loop(cond, _steps(body, cond, cfg.steps_per_iteration), s0)


def _guided_loop(chain: _Chain, s: DetectorState, start, goal, key_noise, cfg) -> DetectorState:
    """Guided steps t = s.t, ..., 1 (a while loop: the trip count is traced)."""

    def cond(c: DetectorState):
        return c.t >= 1

    def body(c: DetectorState):
        t = jnp.maximum(c.t, 1)
        eps = chain.eps(c.x, t)
        g, J = chain.guidance(c.x, eps, t)
        u, u_ema, _ = chain.detect(J, c.u_ema_prev, t, cfg.lam, cfg.gamma)
        x = c.x - chain.scale(c.x) * g
        if cfg.recompute_eps:
            eps = chain.eps(x, t)
        x = chain.reverse(x, eps, t, key_noise, start, goal)
        return c.replace(
            x=x,
            t=t - 1,
            u_ema_prev=u_ema,
            u_curve=c.u_curve.at[t - 1].set(u),
            u_ema_curve=c.u_ema_curve.at[t - 1].set(u_ema),
            done=t - 1 <= 0,
        )

    return jax.lax.while_loop(cond, _steps(body, cond, cfg.steps_per_iteration), s)


def sample_chain(
    eps_fn: EpsFn,
    cost_fn: CostFn,
    schedule,
    start: jax.Array,
    goal: jax.Array,
    key: jax.Array,
    cfg: GuidanceConfig,
    *,
    H: int,
    guide_cost_fn: GuideCostFn | None = None,
    unnormalize: Callable[[jax.Array], jax.Array] | None = None,
    value_and_grad_fn: Callable | None = None,
    guide_cost_total: bool = False,
) -> ChainResult:
    """Algorithm 1 for one problem: K samples of (H, D), start/goal (D,) in model space.

    Args:
      eps_fn: batched denoiser (K,H,D), (K,) int32 step t in 1..T -> (K,H,D).
      cost_fn: summed cost of one trajectory (H,D) in radians at paper step t -> ().
      schedule: diffusion.Schedule (T,) arrays.
      start, goal: (D,) endpoints in model space.
      key: PRNG key; x_T and every step's noise derive from it.
      cfg: GuidanceConfig.
      H: number of waypoints (static).
      guide_cost_fn: (H,D), t, () int32 guide -> () for mode single/ensemble.
      unnormalize: model space -> radians for one trajectory (default identity).
      value_and_grad_fn: optional (H,D) radians, t -> (J, dJ/dq (H,D)) used for mode="sum"
        guidance instead of jax.grad of cost_fn (e.g. costs.value_and_guidance_gradient,
        whose gradient may be EDMP-normalised); pulled back through unnormalize.
      guide_cost_total: guide_cost_fn returns (guide cost, J): J of the same trajectory, cost_fn's value (in
        any float order), taken as an aux output. A guided step of mode single/ensemble then reads U_t's J
        from that one pass instead of evaluating cost_fn a second time. The guidance gradient is the same.
    Returns:
      ChainResult.
    """
    D = start.shape[-1]
    assert start.shape == (D,) and goal.shape == (D,), (start.shape, goal.shape)
    T = _chain_steps(schedule, cfg)
    chain = _Chain(eps_fn, cost_fn, schedule, cfg, guide_cost_fn, unnormalize, T, value_and_grad_fn, guide_cost_total)
    key_init, key_noise = jax.random.split(key)
    x_T = _initial_x(key_init, cfg.K, H, D, start, goal, start.dtype)
    s = detect_start(chain, x_T, start, goal, key_noise, cfg)
    start_step = jnp.where(s.fired, s.t, 0).astype(jnp.int32)
    s = _guided_loop(chain, s, start, goal, key_noise, cfg)
    traj = jax.vmap(chain.unnorm)(s.x)
    cost = jax.vmap(lambda q: cost_fn(q, jnp.asarray(0, jnp.int32)))(traj)
    steps = jnp.arange(1, T + 1)
    return ChainResult(
        trajectories=traj,
        cost=cost,
        start_step=start_step,
        u_curve=s.u_curve,
        u_ema_curve=s.u_ema_curve,
        guide_mask=(steps <= start_step).astype(traj.dtype),
    )


# --------------------------------------------------------------------------- soft chain


def sample_chain_soft(
    eps_fn: EpsFn,
    cost_fn: CostFn,
    schedule,
    start: jax.Array,
    goal: jax.Array,
    key: jax.Array,
    cfg: GuidanceConfig,
    *,
    H: int,
    hard: bool = False,
    guide_cost_fn: GuideCostFn | None = None,
    unnormalize: Callable[[jax.Array], jax.Array] | None = None,
    remat: bool = True,
    value_and_grad_fn: Callable | None = None,
    guide_cost_total: bool = False,
) -> ChainResult:
    """Differentiable Algorithm 1: one lax.scan over all T steps with a guidance mask.

    The mask m_t is 1 - prod_{t' >= t} (1 - p_t'), a soft "guidance has started" flag. For
    start="dynamic", p_t = sigmoid((epsilon - |U~_t - U~_{t+1}|) / tau) with tau =
    soft_tau_rel * epsilon (the threshold test relaxed), times the hard step guards; lam
    reaches the output through U_t. With hard=True, p_t is the 0/1 test (then only w gets a
    gradient) and the chain equals `sample_chain` with the same key. Fixed starts and "off"
    use their exact 0/1 masks. The gradient g is computed at every step (the price of a scan),
    except with start="off", where no step is guided. `start_step` is the expected start step
    sum_t t (m_t - m_{t+1}); with hard=True it is the int32 start step, as `sample_chain` reports it.

    With hard=True and remat=False this is also the lockstep chain of a batch (`sample_chain_lockstep`):
    under vmap over problems every member takes the same T steps, where `sample_chain`'s two while
    loops run until the slowest member of each is done. guide_cost_total: as in `sample_chain`.
    """
    D = start.shape[-1]
    T = _chain_steps(schedule, cfg)
    chain = _Chain(eps_fn, cost_fn, schedule, cfg, guide_cost_fn, unnormalize, T, value_and_grad_fn, guide_cost_total)
    key_init, key_noise = jax.random.split(key)
    x_T = _initial_x(key_init, cfg.K, H, D, start, goal, start.dtype)

    def step(carry, t):
        x, u_ema_prev, m_prev = carry
        eps = chain.eps(x, t)
        if cfg.start == "off":  # never guided: the detector's costs only
            g, J = jnp.zeros_like(x), chain.costs(chain.x0(x, eps, t), t)
        else:
            g, J = chain.guidance(x, eps, t)
        u, u_ema, delta = chain.detect(J, u_ema_prev, t, cfg.lam, cfg.gamma)
        if cfg.start == "dynamic" and not hard:
            # smooth |.| so the relaxed test has a gradient at delta = 0
            d = jnp.sqrt(jnp.square(u_ema - u_ema_prev) + 1e-12)
            eps_abs = cfg.threshold(u_ema)
            p = jax.nn.sigmoid((eps_abs - d) / (cfg.soft_tau_rel * eps_abs))
            p = jnp.where(t <= T - cfg.min_detect_steps, p, 0.0)
            if cfg.min_uniformity_rel > 0:  # a hard gate: U~ below the floor never starts guidance
                p = jnp.where(cfg.above_floor(u_ema), p, 0.0)
            if cfg.min_start_step > 0:
                p = jnp.where(t <= cfg.min_start_step, 1.0, p)
        else:
            p = chain.fire_rule(t, delta, u_ema).astype(x.dtype)
        m = 1.0 - (1.0 - m_prev) * (1.0 - p)
        # where, not a product alone: an unguided step keeps x as it is even where g is not finite
        # (at large t the costs of x0_hat may overflow)
        x_g = jnp.where(m > 0, x - chain.scale(x) * m * g, x)
        if cfg.recompute_eps:
            eps = chain.eps(x_g, t)
        x_next = chain.reverse(x_g, eps, t, key_noise, start, goal)
        return (x_next, u_ema, m), (u, u_ema, m)

    if remat:
        step = jax.checkpoint(step)
    init = (x_T, jnp.zeros((), x_T.dtype), jnp.zeros((), x_T.dtype))
    ts = jnp.arange(T, 0, -1, dtype=jnp.int32)
    (x0, _, _), (u, u_ema, m) = jax.lax.scan(step, init, ts)
    # scan outputs run t = T..1; curves are indexed t-1
    u, u_ema, m = u[::-1], u_ema[::-1], m[::-1]
    traj = jax.vmap(chain.unnorm)(x0)
    cost = jax.vmap(lambda q: cost_fn(q, jnp.asarray(0, jnp.int32)))(traj)
    m_next = jnp.concatenate([m[1:], jnp.zeros((1,), m.dtype)])  # m_{t+1}
    steps = jnp.arange(1, T + 1, dtype=m.dtype)
    start_step = jnp.sum(steps * (m - m_next))
    if hard:  # m is 0 / 1 and falls from 1 to 0 once: the sum is the start step exactly
        start_step = jnp.round(start_step).astype(jnp.int32)
    return ChainResult(
        trajectories=traj,
        cost=cost,
        start_step=start_step,
        u_curve=u,
        u_ema_curve=u_ema,
        guide_mask=m,
    )


def sample_chain_lockstep(eps_fn: EpsFn, cost_fn: CostFn, schedule, start: jax.Array, goal: jax.Array,
                          key: jax.Array, cfg: GuidanceConfig, *, H: int, **kwargs) -> ChainResult:
    """Algorithm 1 for one problem as one lax.scan of T steps: `sample_chain`'s chain (same key, same
    start step; test), for a batch of problems under vmap.

    `sample_chain`'s two while loops, vmapped over P problems whose detectors fire at different steps,
    run max(T - s_p) detector steps and then max(s_p) guided ones, every member computing each step
    (up to about 330 steps of a 256-step chain on v2 scenes). Here every member takes T steps, each
    with the guidance gradient (masked until its own start), so a batch costs T steps. `sample_chain_soft`
    with hard=True and no remat; keyword arguments as `sample_chain` (guide_cost_fn, unnormalize,
    value_and_grad_fn, guide_cost_total).
    """
    return sample_chain_soft(eps_fn, cost_fn, schedule, start, goal, key, cfg, H=H, hard=True, remat=False, **kwargs)


def ema_warmup_steps(gamma: float, u_level_rel: float, epsilon_rel: float) -> int:
    """Steps before the EMA of a constant U = u_level_rel*K settles below epsilon (choice aid)."""
    # the n-th difference from U~_{T+1}=0 is (1-gamma) gamma^(n-1) U
    r = epsilon_rel / ((1.0 - gamma) * u_level_rel)
    return 1 if r >= 1 else 1 + math.ceil(math.log(r) / math.log(gamma))


def replay_start(u_from_T, cfg: GuidanceConfig, T: int) -> int:
    """The step the hard dynamic detector of `cfg` fires at, replayed on a recorded U curve.

    Args:
      u_from_T: U_t for t = T, T-1, ..., in that order (a prefix is enough: the detector only
        reads U up to the step it fires at; an evaluation record's `u_prefix`).
      cfg: gamma, epsilon_rel, epsilon_scale, K, min_detect_steps, min_uniformity_rel and min_start_step
        are read.
      T: diffusion steps.
    Returns:
      the firing step t (guidance at t <= it), or 0 if it does not fire within the prefix.
      Replays are exact only up to the recorded start: past it, the recorded U was guided.
    Same rule as the chain's `detect` / `fire_rule`, in float64 on the host (the chain runs
    in float32, so a difference at the threshold itself may move a start by one step).
    """
    u = np.asarray(u_from_T, np.float64).reshape(-1)
    ema_prev = 0.0
    for n, u_t in enumerate(u[:T]):
        t = T - n
        ema = cfg.gamma * ema_prev + (1.0 - cfg.gamma) * u_t
        flat = t <= T - cfg.min_detect_steps and abs(ema - ema_prev) < cfg.threshold(ema)
        if (flat and cfg.above_floor(ema)) or t <= cfg.min_start_step:
            return t
        ema_prev = ema
    return 0


def variant(name: str, K: int = 500) -> GuidanceConfig:
    """The GuidanceConfig of a named ablation or baseline variant, as the evaluation sweeps name them.

    Base names: "dynamic" (the paper's method: guidance on x0_hat from the detected start), "off"
    (unguided), "fixed:S" (guidance at t <= S), "xt" (guidance on x_t, dynamic start), "xt:S" (on x_t
    from a fixed start S, MPD-style), "ensemble" (EDMP-style: each slice of samples guided by one
    guide), "single:I" (guide I only). Modifiers, each "+"-joined: "clip" (x0_hat clipped to the
    joint box), "gclip:X" (per-sample gradient norm capped at X), "xtclip" (with x_t guidance, the
    gradient taken at x_t clipped to the joint box, EDMP's convention), "rad" (the step in radians:
    `step_space="radians"`), "peak:X" (the dynamic detector fires only once U~_t >= X K:
    `min_uniformity_rel=X`, a flat point that is a peak, not the one-hot warm-up), "w:X" (guidance scale
    X), "steps:N" (a chain of N denoising steps over the model's T: `sample_steps=N`, not the paper's),
    "wsplit:R" (the second half of the samples guided at R w: `w_split=R`, not the paper's),
    "guide:I" (one guide's cost, I = 0..11, instead of the sum: `mode="single:I"`, with any start; e.g.
    "xt:64+guide:1", the MPD-style baseline: one collision cost on x_t from a fixed start, MPD's
    `start_guide_steps_fraction` 0.25 of T = 256).
    E.g. "dynamic+clip", "fixed:64+gclip:1", "xt+xtclip", "dynamic+rad", "dynamic+rad+peak:0.05",
    "dynamic+rad+w:0.008333".

    The names keep the meaning they had when the committed evaluation folders were named by them: the
    step is in model space (`step_space="model"`) unless "+rad" is given, although GuidanceConfig's
    default is the radian step since session 14, and the scale is the paper's w = 0.1 (`PAPER_W`) unless
    "+w:X" is given, although GuidanceConfig's default is `DEFAULT_W` since session 18. So
    "dynamic+rad+w:0.008333" is the default planner, "dynamic+rad" the default of sessions 14-17 and
    "dynamic" the model-space reading of every folder named `dynamic`.
    """
    base, *mods = name.split("+")
    if base == "dynamic":
        cfg = GuidanceConfig(K=K)
    elif base == "off":
        cfg = GuidanceConfig(K=K, start="off")
    elif base == "xt":
        cfg = GuidanceConfig(K=K, on="xt")
    elif base == "ensemble":
        cfg = GuidanceConfig(K=K, mode="ensemble")
    elif base.startswith(("fixed:", "xt:")) and base.split(":", 1)[1].isdigit():
        cfg = GuidanceConfig(K=K, start=int(base.split(":", 1)[1]), on="xt" if base.startswith("xt:") else "x0")
    elif base.startswith("single:"):
        cfg = GuidanceConfig(K=K, mode=base)
    else:
        raise ValueError(f"unknown guidance variant {base!r} in {name!r} (dynamic, off, fixed:S, xt, xt:S, "
                         "ensemble, single:I)")
    cfg = cfg.replace(step_space="model", w=PAPER_W)  # the names' reading (docstring); "+rad", "+w:X" below
    for m in mods:
        if m == "clip":
            cfg = cfg.replace(clip_x0=True)
        elif m == "xtclip":
            cfg = cfg.replace(clip_xt=True)
        elif m.startswith("gclip:"):
            cfg = cfg.replace(grad_clip=float(m.split(":", 1)[1]))
        elif m == "rad":
            cfg = cfg.replace(step_space="radians")
        elif m.startswith("peak:"):
            cfg = cfg.replace(min_uniformity_rel=float(m.split(":", 1)[1]))
        elif m.startswith("steps:"):
            n = m.split(":", 1)[1]
            if not n.isdigit():
                raise ValueError(f"variant modifier {m!r} in {name!r}: steps:N needs an integer N")
            cfg = cfg.replace(sample_steps=int(n))
        elif m.startswith("guide:"):
            i = m.split(":", 1)[1]
            if not i.isdigit():
                raise ValueError(f"variant modifier {m!r} in {name!r}: guide:I needs a guide index I >= 0")
            if cfg.mode != "sum" or cfg.start == "off":
                raise ValueError(f"variant modifier {m!r} in {name!r}: one guide replaces the sum of costs, so it "
                                 f"takes a guided base with the sum (dynamic, fixed:S, xt, xt:S), not {base!r}")
            cfg = cfg.replace(mode=f"single:{int(i)}")
        elif m.startswith("wsplit:"):
            try:
                r = float(m.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"variant modifier {m!r} in {name!r}: wsplit:R needs a number R") from None
            if cfg.start == "off":
                raise ValueError(f"variant modifier {m!r} in {name!r}: an unguided chain has no guidance to split")
            cfg = cfg.replace(w_split=r)
        elif m.startswith("w:"):
            try:
                w = float(m.split(":", 1)[1])
            except ValueError:
                raise ValueError(f"variant modifier {m!r} in {name!r}: w:X needs a number X") from None
            if not math.isfinite(w):
                raise ValueError(f"variant modifier {m!r} in {name!r}: the guidance scale must be finite")
            cfg = cfg.replace(w=w)
        else:
            raise ValueError(f"unknown variant modifier {m!r} in {name!r} (clip, xtclip, gclip:X, rad, peak:X, w:X, "
                             "wsplit:R, steps:N, guide:I)")
    return cfg
