"""Planner speed: single-problem latency, batch throughput, the unguided floor, FLOPs, peak memory.

Usage:
  python benchmarks/bench_plan.py --set data/testsets/v1/global.h5 --out benchmarks/results/plan_X.json
      [--model DIR] [--k 500] [--sections latency,floor,throughput,flops,peak]
      [--buckets 0,8] [--P 8,16] [--n-latency 4] [--n-throughput 32] [--repeats 3] [--tag NAME]
      [--kernel xla|pallas] [--order-bucket 8] [--steps-per-iteration 1,4] [--sample-steps 0,64,32]
      [--ik-device default,cpu] [--check-workers 0,8]

What each section measures (K samples, T = the model's steps, the full planner unless said):
  latency    Planner.plan on n problems spread over the set (so every scene family is in), once
             cold (compile) and `repeats` times warm with the same key: median total, chain, IK and
             check seconds; whether the warm plans are bit-identical (determinism); for every
             obstacle bucket in --buckets (0 = the scene's 80 padded boxes, 8 = real boxes packed).
  floor      the same with guidance off (start="off"): the method's own speed floor.
  throughput plan_batch with P problems per call over n problems, pipelined as `evaluate` runs
             it (chunk c+1 launched before chunk c is checked); problems per second, warm only.
  flops      XLA's FLOP count of one U-Net forward at batch K and of the costs (value; value and
             gradient) at the measured bucket, combined into the FLOPs of one plan.
  peak       measured bf16 and fp32 matmul rates of this device (8192^3), for the fraction of peak.
Peak device memory (bytes in use, from the allocator) is read after every section.
--sample-steps S1,S2 (latency and throughput): each value a variant on a chain of S respaced steps
(GuidanceConfig.with_sample_steps(S, T), the detector scaled to it; 0 = the model's T, the default chain).
--check-workers N1,N2 (throughput): each value a variant whose chunks' final checks run in N worker processes
(PlannerConfig.check_workers; 0 = in this process); the rows' mean per-problem stage times (IK, chain, check,
from the records' timings) show where a chunk's time goes.
XLA_FLAGS in the environment are recorded, so variants (command buffers, deterministic ops) are
separate runs of this script on the same machine.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from socdiff_jax import costs as costs_lib
from socdiff_jax import evaluate as ev
from socdiff_jax import guidance
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance
from timing import time_calls


def _peak_bytes() -> int | None:
    stats = jax.local_devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def _flops(compiled) -> float | None:
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):  # older jax: one dict per module
        ca = ca[0] if ca else {}
    return float(ca["flops"]) if ca and "flops" in ca else None


def _median(xs):
    return float(statistics.median(xs)) if xs else None


def _planner(model_dir, cfg, sample_steps: int):
    """A Planner on cfg; with sample_steps S (0 < S < T) the same model again on cfg's chain respaced to S steps."""
    p = planner_lib.Planner(model_dir=model_dir, cfg=cfg)
    if sample_steps:
        try:
            p = p.respaced(sample_steps)
        except ValueError as exc:
            raise SystemExit(f"--sample-steps: {exc}") from exc
    return p, p.cfg


def latency(model_dir, problems, k: int, bucket: int, repeats: int, start="dynamic", kernel: str = "xla",
            spi: int = 1, time_table: bool = True, sample_steps: int = 0, kernel_slice: int = 0,
            ik_device: str = "default") -> dict:
    """Cold and warm Planner.plan on each problem; medians over problems x repeats."""
    gcfg = guidance.GuidanceConfig(K=k, start=start, steps_per_iteration=spi)
    cfg = planner_lib.PlannerConfig(guidance=gcfg, obstacle_bucket=bucket, time_table=time_table,
                                    costs=costs_lib.CostConfig(kernel=kernel, kernel_slice=kernel_slice),
                                    ik_device=ik_device)
    p, cfg = _planner(model_dir, cfg, sample_steps)
    rows = []
    for i, spec in enumerate(problems):
        key = jax.random.PRNGKey(100 + i)
        t0 = time.perf_counter()
        r0 = p.plan(spec, key)
        cold = time.perf_counter() - t0
        warm = [p.plan(spec, key) for _ in range(repeats)]
        same = all(np.array_equal(w.trajectory, r0.trajectory) and np.array_equal(w.costs, r0.costs) for w in warm)
        rows.append({
            "scene": ev._scene_label(spec), "obstacles": int(np.sum(np.asarray(p.obstacles(
                p._as_problem(spec).scene).mask))),
            "cold_s": cold, "success": bool(r0.success), "start_step": int(r0.start_step),
            "num_checked": int(r0.num_checked), "deterministic": bool(same),
            "warm": [w.timings for w in warm],
            # the paper's Figure 2 material: U_t and its EMA over the chain (index t - 1)
            "u_curve": np.asarray(r0.u_curve).tolist(), "u_ema_curve": np.asarray(r0.u_ema_curve).tolist(),
        })
    flat = [t for r in rows for t in r["warm"]]
    out = {"bucket": bucket, "start": start, "k": k, "kernel": kernel, "kernel_slice": kernel_slice,
           "steps_per_iteration": spi, "time_table": time_table,
           "sample_steps": sample_steps, "chain_steps": int(cfg.guidance.sample_steps or p.schedule.T),
           "ik_device": ik_device,
           "gamma": float(cfg.guidance.gamma), "epsilon_rel": float(cfg.guidance.epsilon_rel),
           "rows": rows, "compiles": p.trace_count,
           "median_total_s": _median([t["total"] for t in flat]),
           "median_chain_s": _median([t["chain"] for t in flat]),
           "median_ik_s": _median([t["ik"] for t in flat]),
           "median_check_s": _median([t["check"] for t in flat]),
           "deterministic": all(r["deterministic"] for r in rows),
           "median_start_step": _median([r["start_step"] for r in rows]),
           "peak_bytes": _peak_bytes()}
    return out


def throughput(model_dir, problems, k: int, P: int, bucket: int, order_bucket: int = 0, kernel: str = "xla",
               kernel_slice: int = 0, batch_chain: str = "auto", cold_pass: bool = True,
               sample_steps: int = 0, ik_device: str = "default", check_workers: int = 0) -> dict:
    """evaluate()'s pipelined batch loop over the problems twice: the second pass is all warm.

    cold_pass False: instead of a whole first pass, one chunk of each bucket present is planned first (the
    compiles), then one timed pass. Each problem's outcome (success, start step, chosen candidate) is kept,
    so that runs of other P or batch chains can be compared problem by problem."""
    import tempfile

    cfg = planner_lib.PlannerConfig(guidance=guidance.GuidanceConfig(K=k), obstacle_bucket=bucket,
                                    costs=costs_lib.CostConfig(kernel=kernel, kernel_slice=kernel_slice),
                                    batch_chain=batch_chain, ik_device=ik_device, check_workers=check_workers)
    p, cfg = _planner(model_dir, cfg, sample_steps)
    with tempfile.TemporaryDirectory() as d, contextlib.closing(p):  # the check workers stop at the end
        t0 = time.perf_counter()
        if cold_pass:
            ev.evaluate(problems, p, jax.random.PRNGKey(0), pathlib.Path(d) / "cold", chunk=P, progress=False,
                        order_bucket=order_bucket)
        else:  # one chunk per bucket compiles what the pass needs
            order = ev.evaluation_order(problems, order_bucket)
            firsts = {}
            for i in order:
                firsts.setdefault(costs_lib.bucket_size(problems[i].num_cuboids + problems[i].num_cylinders,
                                                        bucket or 1), []).append(problems[i])
            for group in firsts.values():
                warm_batch = (group * P)[:P]
                if P == 1:
                    p.plan(warm_batch[0], jax.random.PRNGKey(1))
                else:
                    p.plan_batch(warm_batch, jax.random.PRNGKey(1))
        cold = time.perf_counter() - t0
        compiles = p.trace_count
        t0 = time.perf_counter()
        s = ev.evaluate(problems, p, jax.random.PRNGKey(0), pathlib.Path(d) / "warm", chunk=P, progress=False,
                        order_bucket=order_bucket)
        warm = time.perf_counter() - t0
        records = ev.read_results(pathlib.Path(d) / "warm")
    assert p.trace_count == compiles, "the warm pass recompiled"
    o = s["overall"]
    return {"P": P, "bucket": bucket, "order_bucket": order_bucket, "k": k, "kernel": kernel,
            "kernel_slice": kernel_slice, "batch_chain": batch_chain, "lockstep": cfg.lockstep_batch() and P > 1,
            "sample_steps": sample_steps, "ik_device": ik_device, "check_workers": check_workers,
            "stage_mean_s": {k: float(np.mean([r["timings"][k] for r in records if k in r.get("timings", {})]))
                             for k in ("ik", "chain", "check") if any(k in r.get("timings", {}) for r in records)},
            "problems": len(problems), "cold_pass": cold_pass, "cold_pass_s": cold, "warm_pass_s": warm,
            "problems_per_s": len(problems) / warm, "compiles": compiles,
            "success_paper_pct": o.get("success_paper_pct"), "peak_bytes": _peak_bytes(),
            "outcomes": [{"index": r["index"], "success": r.get("success_paper"), "start_step": r.get("start_step"),
                          "chosen": r.get("candidate_index")} for r in records]}


def filling_problems(set_path, bucket: int, n: int) -> list:
    """n problems spread over those of the set whose obstacles fill `bucket` (one compiled program for all)."""
    fill = [q for q in ev.load_problems(set_path)
            if costs_lib.bucket_size(q.num_cuboids + q.num_cylinders, bucket) == bucket]
    return [fill[i] for i in ev.spread_indices(len(fill), n)]


def agreement(rows: list[dict]) -> list[dict]:
    """Each throughput row's outcomes against the first row of the same P, problem by problem: how many share the
    start step, the verdict and the chosen candidate. Rows of one P draw the same keys (evaluate folds the chunk
    into the key and plan_batch splits it P ways), so they compute the same chains by another loop, and only
    rounding may move them; rows of different P draw other samples and are compared by their success alone."""
    out = []
    for r in rows:
        first = next(q for q in rows if q["P"] == r["P"] and q.get("sample_steps", 0) == r.get("sample_steps", 0))
        # (an ik_device row is compared with the first of its P and S: the same chains, goals to rounding; a
        # check_workers row too: the same chains and checks, so the same outcomes)
        ref = {o["index"]: o for o in first["outcomes"]}
        both = [(ref[o["index"]], o) for o in r["outcomes"] if o["index"] in ref]
        out.append({"P": r["P"], "batch_chain": r["batch_chain"], "against": first["batch_chain"],
                    "sample_steps": r.get("sample_steps", 0), "check_workers": r.get("check_workers", 0),
                    "problems": len(both),
                    "same_start_step": sum(a["start_step"] == b["start_step"] for a, b in both),
                    "start_step_max_abs_diff": max((abs((a["start_step"] or 0) - (b["start_step"] or 0))
                                                    for a, b in both), default=None),
                    "same_verdict": sum(a["success"] == b["success"] for a, b in both),
                    "same_chosen": sum(a["chosen"] == b["chosen"] for a, b in both),
                    "successes": sum(bool(b["success"]) for _, b in both),
                    "successes_ref": sum(bool(a["success"]) for a, _ in both)})
    return out


def flops(model_dir, k: int, bucket_sizes, start_step: float | None) -> dict:
    """XLA FLOP counts: U-Net forward at batch k; costs value / value+grad at each bucket size."""
    from socdiff_jax import checkpoint
    from socdiff_jax import model as model_lib
    from socdiff_jax.robot import geometry
    from socdiff_jax.robot.kinematics import load_robot

    m = checkpoint.load_model(model_dir or planner_lib.DEFAULT_MODEL_DIR)
    H, T = 50, int(m.schedule.T)
    x = jnp.zeros((k, H, 7), jnp.float32)
    t = jnp.full((k,), T // 2, jnp.int32)
    unet = _flops(jax.jit(lambda pr, x, t: model_lib.apply(pr, m.model_cfg, x, t)).lower(m.params, x, t).compile())
    robot = load_robot()
    boxes = geometry.link_boxes(robot)
    ccfg = costs_lib.CostConfig.paper_default()  # XLA's count of the reference path (a kernel has none)
    out = {"k": k, "T": T, "unet_forward": unet, "costs": {}}
    for B in bucket_sizes:
        ob = costs_lib.ObstacleBoxes(lo=jnp.zeros((B, 3)), hi=jnp.ones((B, 3)), mask=jnp.ones((B,), bool))
        val = _flops(jax.jit(costs_lib.batched_sum_of_costs).lower(x, ob, 100, ccfg, robot, boxes).compile())
        vg = _flops(jax.jit(costs_lib.batched_value_and_gradient).lower(x, ob, 100, ccfg, robot, boxes).compile())
        entry = {"value": val, "value_and_grad": vg}
        if None not in (unet, val, vg) and start_step is not None:
            s = float(start_step)
            # T forwards; the detector's value-only costs at the T - s unguided steps; value and
            # gradient at the s guided steps; the final costs at t = 0.
            entry["plan_flops"] = T * unet + (T - s + 1) * val + s * vg
        out["costs"][str(B)] = entry
    return out


def peak() -> dict:
    """Measured matmul rates (FLOP/s) at 8192^3, bf16 and fp32 (highest precision), median of 10."""
    out = {}
    n = 8192
    for name, dt, prec in (("bf16", jnp.bfloat16, None), ("fp32", jnp.float32, jax.lax.Precision.HIGHEST)):
        ka, kb = jax.random.split(jax.random.PRNGKey(0))
        a = jax.random.normal(ka, (n, n), dt)
        b = jax.random.normal(kb, (n, n), dt)
        f = jax.jit(lambda a, b: jnp.dot(a, b, precision=prec))
        t = time_calls(lambda: jax.block_until_ready(f(a, b)), 10, warmup=1)
        out[f"matmul_{name}_flops_per_s"] = 2 * n**3 / t.median_s
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", required=True, help="test-set file (problems are spread over it)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=None, help="model directory (default: the shipped model)")
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--sections", default="latency,floor,throughput,flops,peak")
    ap.add_argument("--buckets", default="0,8", help="obstacle buckets for the latency section")
    ap.add_argument("--P", default="8,16", help="problems per batch for the throughput section")
    ap.add_argument("--n-latency", type=int, default=4)
    ap.add_argument("--n-throughput", type=int, default=32)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tag", default="default")
    ap.add_argument("--kernel", default="xla", help="CostConfig.kernel: xla, pallas, auto (pallas on a GPU)")
    ap.add_argument("--steps-per-iteration", default="1",
                    help="latency: GuidanceConfig.steps_per_iteration values, each a variant (e.g. 1,4)")
    ap.add_argument("--time-table", default="1", help="latency: PlannerConfig.time_table values, e.g. 1,0")
    ap.add_argument("--order-bucket", type=int, default=8, help="throughput: sort problems by bucket (0 = off)")
    ap.add_argument("--kernel-slice", type=int, default=0, help="CostConfig.kernel_slice (16: the default's)")
    ap.add_argument("--batch-chain", default="auto", choices=planner_lib.BATCH_CHAINS,
                    help="throughput: PlannerConfig.batch_chain unless a --P item names one (8:lockstep)")
    ap.add_argument("--warmup-only", action="store_true",
                    help="throughput: compile with one chunk per bucket instead of a whole cold pass")
    ap.add_argument("--sample-steps", default="0",
                    help="latency and throughput: chain lengths S, each a variant (0 = the model's T), e.g. 0,64,32")
    ap.add_argument("--ik-device", default="default",
                    help="PlannerConfig.ik_device values (default, cpu), each a variant of latency and throughput")
    ap.add_argument("--check-workers", default="0",
                    help="throughput: PlannerConfig.check_workers values, each a variant (e.g. 0,8)")
    ap.add_argument("--only-bucket", type=int, default=0,
                    help="throughput: only problems whose obstacles fill this bucket (e.g. 16), spread over the set")
    a = ap.parse_args(argv)
    sections = a.sections.split(",")
    res = dict(provenance(), tag=a.tag, kernel=a.kernel, xla_flags=os.environ.get("XLA_FLAGS", ""), set=a.set, k=a.k,
               devices=[str(d) for d in jax.devices()])
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def save():
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(res, indent=1, default=str))
        os.replace(tmp, out)

    lat_problems = ev.load_problems(a.set, a.n_latency, select="spread")
    start_step = None
    if "latency" in sections:
        res["latency"] = []
        variants = [(int(x), int(n), tt == "1", int(S), dev) for x in a.buckets.split(",")
                    for n in a.steps_per_iteration.split(",") for tt in a.time_table.split(",")
                    for S in a.sample_steps.split(",") for dev in a.ik_device.split(",")]
        for b, spi, tt, S, dev in variants:
            r = latency(a.model, lat_problems, a.k, b, a.repeats, kernel=a.kernel, spi=spi, time_table=tt,
                        sample_steps=S, kernel_slice=a.kernel_slice, ik_device=dev)
            res["latency"].append(r)
            if not S:
                start_step = r["median_start_step"]
            print(json.dumps({"section": "latency", "bucket": b, "spi": spi, "time_table": tt, "steps": r["chain_steps"],
                              "ik_device": dev,
                              "total_s": r["median_total_s"],
                              "chain_s": r["median_chain_s"], "ik_s": r["median_ik_s"], "check_s": r["median_check_s"],
                              "deterministic": r["deterministic"], "start": r["median_start_step"]}), flush=True)
            save()
    if "floor" in sections:
        b = int(a.buckets.split(",")[-1])
        r = latency(a.model, lat_problems, a.k, b, a.repeats, start="off", kernel=a.kernel)
        res["floor"] = r
        print(json.dumps({"section": "floor", "bucket": b, "total_s": r["median_total_s"],
                          "chain_s": r["median_chain_s"]}), flush=True)
        save()
    if "throughput" in sections:
        res["throughput"] = []
        if a.only_bucket:
            tp_problems = filling_problems(a.set, a.only_bucket, a.n_throughput)
        else:
            tp_problems = ev.load_problems(a.set, a.n_throughput, select="spread")
        b = int(a.buckets.split(",")[-1]) or 8
        items = [(item, int(S), dev, int(cw)) for cw in a.check_workers.split(",") for dev in a.ik_device.split(",")
                 for S in a.sample_steps.split(",") for item in a.P.split(",")]
        for item, S, dev, cw in items:  # "8" or "8:lockstep" (PlannerConfig.batch_chain, default --batch-chain)
            P, _, chain = item.partition(":")
            r = throughput(a.model, tp_problems, a.k, int(P), b, a.order_bucket, kernel=a.kernel,
                           kernel_slice=a.kernel_slice, batch_chain=chain or a.batch_chain, cold_pass=not a.warmup_only,
                           sample_steps=S, ik_device=dev, check_workers=cw)
            res["throughput"].append(r)
            res["throughput_agreement"] = agreement(res["throughput"])
            print(json.dumps({"section": "throughput", **{k: r[k] for k in ("P", "batch_chain", "lockstep", "sample_steps",
                                                                                 "ik_device", "check_workers",
                                                                                 "stage_mean_s", "bucket",
                                                                                 "problems_per_s", "cold_pass_s",
                                                                                 "warm_pass_s", "compiles",
                                                                                 "success_paper_pct")},
                              "agreement": res["throughput_agreement"][-1]}), flush=True)
            save()
    if "flops" in sections:
        res["flops"] = flops(a.model, a.k, (80, 8, 16, 24, 40), start_step)
        print(json.dumps({"section": "flops", "unet": res["flops"]["unet_forward"],
                          "plan_flops_B8": res["flops"]["costs"]["8"].get("plan_flops")}), flush=True)
        save()
    if "peak" in sections:
        res["peak"] = peak()
        print(json.dumps({"section": "peak", **res["peak"]}), flush=True)
    res["peak_bytes_end"] = _peak_bytes()
    save()
    return 0


if __name__ == "__main__":
    sys.exit(main())
