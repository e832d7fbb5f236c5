"""What the A/B benchmarks of the batch loop share (`ab_check_workers.py`, `ab_report_fk.py`): their planner and
problem arguments, and the planner they build from them."""
from __future__ import annotations

import argparse


def add_problem_args(ap: argparse.ArgumentParser, *, n: int, k: int = 500, steps: int | None = None) -> None:
    """What every bench script over a test set takes: --set, --out, --model, --n, --k and, unless steps is None,
    --steps (the planner's chain, respaced; 0 = the model's T)."""
    ap.add_argument("--set", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--n", type=int, default=n)
    ap.add_argument("--k", type=int, default=k)
    if steps is not None:
        ap.add_argument("--steps", type=int, default=steps, help="chain steps (respaced; 0 = the model's T)")


def add_batch_args(ap: argparse.ArgumentParser, *, repeats: int) -> None:
    """--set, --out, --model, --n, --k, --steps, --P, --repeats, --bucket, --kernel, --kernel-slice, --ik-device."""
    from socdiff_jax import planner as planner_lib

    add_problem_args(ap, n=16, steps=32)
    ap.add_argument("--P", type=int, default=8, help="problems per plan_batch call (evaluate's chunk)")
    ap.add_argument("--repeats", type=int, default=repeats)
    ap.add_argument("--bucket", type=int, default=16, help="PlannerConfig.obstacle_bucket and evaluate's order bucket")
    ap.add_argument("--kernel", default="xla", help="CostConfig.kernel (pallas: the device runs')")
    ap.add_argument("--kernel-slice", type=int, default=0, help="CostConfig.kernel_slice (16: the device runs')")
    ap.add_argument("--ik-device", default="default", choices=planner_lib.IK_DEVICES, help="PlannerConfig.ik_device")


def parse_batch_args(ap: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """Parse `add_batch_args`' arguments; exit with a usage error unless --P >= 2 (evaluate pipelines chunks of
    several problems) and --repeats >= 1."""
    a = ap.parse_args(argv)
    if a.P < 2 or a.repeats < 1:
        ap.error("--P must be >= 2 (evaluate pipelines chunks of several problems) and --repeats >= 1")
    return a


def batch_planner(a: argparse.Namespace, costs_fields: dict | None = None, **fields):
    """The Planner of the parsed arguments (PlannerConfig fields beside them in `fields`, CostConfig fields in
    `costs_fields`), respaced to --steps. Its checks run in this process unless `fields` names check_workers (not
    PlannerConfig's "auto": an A/B of another part keeps the checks where session 32's rows had them)."""
    fields.setdefault("check_workers", 0)
    from socdiff_jax import costs as costs_lib
    from socdiff_jax import guidance
    from socdiff_jax import planner as planner_lib

    cfg = planner_lib.PlannerConfig(guidance=guidance.GuidanceConfig(K=a.k), obstacle_bucket=a.bucket,
                                    costs=costs_lib.CostConfig(kernel=a.kernel, kernel_slice=a.kernel_slice,
                                                               **(costs_fields or {})),
                                    ik_device=a.ik_device, **fields)
    p = planner_lib.Planner(model_dir=a.model, cfg=cfg)
    return p.respaced(a.steps) if a.steps else p


def timed_pass(p, problems, folder, P: int, bucket: int) -> tuple[float, list[dict]]:
    """One `evaluate` pass (the pipelined batch loop, the same key every pass) into folder: (wall seconds, its
    records in problem order)."""
    import time

    import jax

    from socdiff_jax import evaluate as ev

    t0 = time.perf_counter()
    ev.evaluate(problems, p, jax.random.PRNGKey(0), folder, chunk=P, progress=False, order_bucket=bucket)
    wall = time.perf_counter() - t0
    return wall, sorted(ev.read_results(folder), key=lambda r: r["index"])
