"""Evaluate one planner on several test sets in one process (one compile for every set).

Usage: python3 benchmarks/device/eval_sets.py MODEL_DIR TESTSETS_DIR OUT_DIR N CHUNK TIME_LIMIT_S [variant ...]
CHUNK: problems per plan_batch call; or a comma list, one a set of SOCDIFF_SETS in its order (e.g. "1,8,8" with
both,global,hybrid: a chunk-1 folder resumed, then new folders in chunks of 8; a folder resumes only at its own chunk).
variant: dynamic (the paper's method, default), off (unguided), fixed:S, xt (guidance on x_t, dynamic
start), xt:S (on x_t from a fixed start S, MPD-style), ensemble (EDMP-style), single:I (guide I only),
each optionally with +clip (clip x0_hat to the joint box), +gclip:X (per-sample gradient norm cap) and, with xt,
+xtclip (the cost's gradient taken at x_t clipped to the joint box, EDMP's convention);
a suffix %COSTS (planner.COST_VARIANTS: paper (default), norm = EDMP's per-guide gradient normalisation with J
unchanged, edmp = its scales too; e.g. dynamic%norm) picks how the guides' gradients combine, and
a suffix @DTYPE (e.g. dynamic@float32) runs the U-Net in that compute dtype instead of the model's, and
suffixes ~FIELD=VALUE (e.g. dynamic+rad~w=0.008333) replace GuidanceConfig fields (floats), as `socdiff evaluate --w`.
N problems are spread evenly over each set (its scene mix kept). Env: SOCDIFF_EVAL_K, SOCDIFF_BUCKET,
SOCDIFF_SETS (comma list, default both,global,hybrid), SOCDIFF_KERNEL (CostConfig.kernel), SOCDIFF_KERNEL_SLICE (CostConfig.kernel_slice), SOCDIFF_IK_DEVICE (PlannerConfig.ik_device), SOCDIFF_CHECK_WORKERS (PlannerConfig.check_workers), SOCDIFF_ORDER_BUCKET, SOCDIFF_INTERLEAVE (1: evaluate(interleave=True)), SOCDIFF_SET_S (seconds per set),
SOCDIFF_WORKER ("i/n": this process is worker i of n sharing the folders, evaluate(worker=(i, n))), SOCDIFF_SAVE_TRAJ
(1: each record keeps its chosen trajectory, evaluate(save_trajectories=True); not a resume setting).
Each variant runs on every set (global, both, hybrid) that exists in TESTSETS_DIR, as far as the
time limit allows; summaries go to OUT_DIR/<variant>/<set>/summary.{json,md}.
"""
import dataclasses
import json
import os
import pathlib
import sys
import time

import jax

from socdiff_jax import evaluate as ev
from socdiff_jax import planner as planner_lib
from socdiff_jax.commands.plan import with_ik_device

K = int(os.environ.get("SOCDIFF_EVAL_K", "500"))  # smaller only for CPU dry runs
BUCKET = int(os.environ.get("SOCDIFF_BUCKET", "16"))  # obstacle bucket (PlannerConfig.obstacle_bucket)
KERNEL_SLICE = int(os.environ.get("SOCDIFF_KERNEL_SLICE", "0"))  # CostConfig.kernel_slice (16: same bits at any bucket)
IK_DEVICE = os.environ.get("SOCDIFF_IK_DEVICE", "default")  # PlannerConfig.ik_device ("cpu": the goal's IK on the host)
CHECK_WORKERS = int(os.environ.get("SOCDIFF_CHECK_WORKERS", "0"))  # PlannerConfig.check_workers (0: checks here)
SETS = os.environ.get("SOCDIFF_SETS", "both,global,hybrid").split(",")
ORDER_BUCKET = int(os.environ.get("SOCDIFF_ORDER_BUCKET", "0"))  # evaluate(order_bucket=...)
KERNEL = os.environ.get("SOCDIFF_KERNEL", "xla")  # costs.CostConfig.kernel
INTERLEAVE = os.environ.get("SOCDIFF_INTERLEAVE", "0") == "1"  # evaluate(interleave=...): prefixes are spread samples
SET_S = float(os.environ.get("SOCDIFF_SET_S", "inf"))  # time limit of each set (so a cut leaves every set some)
# per-set limits in SETS order (comma list, e.g. 200,130,130), overriding SOCDIFF_SET_S where given
SET_S_LIST = [float(x) for x in os.environ.get("SOCDIFF_SET_S_LIST", "").split(",") if x]
SAVE_TRAJ = os.environ.get("SOCDIFF_SAVE_TRAJ", "0") == "1"  # keep each chosen trajectory in its record (resumes as before)
_W = os.environ.get("SOCDIFF_WORKER", "")
WORKER = ev.parse_worker(_W) if _W else None  # e.g. "1/3" -> (1, 3)


def split_fields(variant: str) -> tuple[str, dict]:
    """"dynamic+rad~w=0.008333" -> ("dynamic+rad", {"w": 0.008333}): the guidance fields a variant replaces."""
    base, *items = variant.split("~")
    fields = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"{variant!r}: expected ~FIELD=VALUE, got ~{item}")
        fields[key] = float(value)
    return base, fields


def set_chunks(arg: str, sets: list) -> list:
    """Each set's chunk from CHUNK: one positive integer for all, or a comma list of one per set."""
    try:
        cs = [int(c) for c in arg.split(",")]
    except ValueError:
        raise SystemExit(f"CHUNK {arg!r}: expected positive integers, e.g. 8 or 1,8,8") from None
    if min(cs) < 1 or len(cs) not in (1, len(sets)):
        raise SystemExit(f"CHUNK {arg!r}: one positive chunk, or one for each of the {len(sets)} sets {','.join(sets)}")
    return cs * len(sets) if len(cs) == 1 else cs


def main() -> int:
    model_dir, ts_dir, out_dir = sys.argv[1], pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3])
    n, chunks, limit = int(sys.argv[4]), set_chunks(sys.argv[5], SETS), float(sys.argv[6])
    variants = sys.argv[7:] or ["dynamic"]
    t0 = time.perf_counter()
    for variant in variants:
        named, fields = split_fields(variant)
        base, _, unet_dtype = named.partition("@")  # e.g. dynamic@float32: the U-Net computes in fp32
        model = None
        if unet_dtype:
            from socdiff_jax import checkpoint

            m = checkpoint.load_model(model_dir)
            model = dataclasses.replace(m, model_cfg=dataclasses.replace(m.model_cfg, dtype=unet_dtype))
        cfg = with_ik_device(planner_lib.variant_config(base, K=K, obstacle_bucket=BUCKET, kernel=KERNEL,
                                                        kernel_slice=KERNEL_SLICE, **fields), IK_DEVICE)
        cfg = dataclasses.replace(cfg, check_workers=CHECK_WORKERS)
        p = planner_lib.Planner(model_dir=model_dir, model=model, cfg=cfg)
        for si, name in enumerate(SETS):
            path = ts_dir / f"{name}.h5"
            if not path.is_file():
                continue
            left = min(limit - (time.perf_counter() - t0), SET_S_LIST[si] if si < len(SET_S_LIST) else SET_S)
            if left < 20:
                print(f"time limit: skipping {variant}/{name}")
                continue
            problems = ev.load_problems(path, n, select="spread")
            meta = {"set": name, "set_file": str(path), "variant": variant, "model_dir": model_dir, "k": K,
                    "select": "spread", "obstacle_bucket": BUCKET, "cost_kernel": KERNEL,
                    "order_bucket": ORDER_BUCKET, **({"kernel_slice": KERNEL_SLICE} if KERNEL_SLICE else {})}
            # ik_device and check_workers are not in meta (compared on resume): run.json's planner record holds
            # them, uncompared
            s = ev.evaluate(problems, p, jax.random.PRNGKey(0), out_dir / variant / name, chunk=chunks[si],
                            progress=False, time_limit=left, meta=meta, order_bucket=ORDER_BUCKET,
                            interleave=INTERLEAVE, worker=WORKER, save_trajectories=SAVE_TRAJ)
            o = s["overall"]
            print(json.dumps({"variant": variant, "set": name, "worker": _W or None, "done": s["problems_done"],
                              "success_paper_pct": o.get("success_paper_pct"), "success_mpinets_pct": o.get("success_mpinets_pct"),
                              "plan_time": o.get("plan_time_s"), "start_step": o.get("start_step"),
                              "elapsed_s": round(time.perf_counter() - t0, 1)}, default=str)[:600])
        p.close()  # its check workers, if any
    return 0


if __name__ == "__main__":
    sys.exit(main())
