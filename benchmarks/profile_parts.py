"""Where one step's GPU time goes, kernel by kernel: a profiler trace of the costs' value + gradient
(the guided step's cost part) and of the U-Net forward, summarised (#10).

Usage:
  python benchmarks/profile_parts.py --set data/testsets/v1/global.h5 --out benchmarks/results/profile_X.json
      [--model DIR] [--k 500] [--bucket 16] [--kernel pallas] [--parts costs_vg,unet] [--calls 20] [--tag NAME]

For each part, one jitted call at batch K is warmed up, then `--calls` calls run under `jax.profiler.trace`
(with a Perfetto trace written). The trace's device events are summed by kernel name: count per call, total
and mean microseconds, share of the device's busy time; beside them the wall time per call and the device's
busy time per call, whose gap is the time the GPU waits (launch or host bound). The part's optimised HLO is
written next to the JSON (`<out>.<part>.hlo.txt`) so that a kernel's fusion name can be read back to its ops.
On a CPU the trace has no device streams and the summary says so (the script still runs: the tests use it).
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import gzip
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time
from collections import defaultdict

import jax
import jax.numpy as jnp

from socdiff_jax import costs as costs_lib
from socdiff_jax import evaluate as ev
from socdiff_jax import model as model_lib
from socdiff_jax import planner as planner_lib
from socdiff_jax.provenance import provenance

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from bench_chain_parts import add_common_args, cost_inputs  # noqa: E402


def summarise_trace(trace: dict, calls: int, top: int = 40) -> dict:
    """Sum a Chrome/Perfetto trace's complete events ('ph' == 'X') by kernel name on the device streams.

    Device streams are the processes whose name mentions a GPU (`/device:GPU:0`, `GPU 0`, ...). Returns the
    busy microseconds per call, the kernels by total time (count per call, mean and total us, share), and the
    process names seen, so a trace of another shape can be read by hand."""
    events = trace.get("traceEvents", trace if isinstance(trace, list) else [])
    pname = {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            pname[e.get("pid")] = str(e.get("args", {}).get("name", ""))
    device_pids = {pid for pid, n in pname.items() if "gpu" in n.lower() and "host" not in n.lower()}
    by_name: dict = defaultdict(lambda: [0, 0.0, None])
    busy = 0.0
    t0, t1 = None, None
    for e in events:
        if e.get("ph") != "X" or e.get("pid") not in device_pids:
            continue
        d = float(e.get("dur", 0.0))
        r = by_name[e.get("name", "?")]
        r[0] += 1
        r[1] += d
        if r[2] is None:
            r[2] = {k: str(v)[:200] for k, v in (e.get("args") or {}).items()}
        busy += d
        ts = float(e.get("ts", 0.0))
        t0 = ts if t0 is None else min(t0, ts)
        t1 = ts + d if t1 is None else max(t1, ts + d)
    rows = sorted(by_name.items(), key=lambda kv: -kv[1][1])
    kernels = [{"name": n, "count_per_call": c / calls, "total_us_per_call": tot / calls,
                "mean_us": tot / max(c, 1), "share": tot / busy if busy else 0.0, "args": a}
               for n, (c, tot, a) in rows[:top]]
    return {"processes": sorted(set(pname.values())), "device_processes": sorted(pname[p] for p in device_pids),
            "kernel_names": len(by_name), "launches_per_call": sum(c for c, _, _ in by_name.values()) / calls,
            "device_busy_us_per_call": busy / calls,
            "device_span_us": (t1 - t0) if t0 is not None else 0.0, "kernels": kernels}


def profile(fn, args, calls: int, log_dir: str, keep: pathlib.Path | None = None) -> tuple[dict, float]:
    """Trace `calls` calls of a warmed-up jitted fn; return the parsed Perfetto trace and wall seconds per call.
    keep: where to copy the raw trace (skipped above 8 MB), so it can be read again without a device."""
    jax.block_until_ready(fn(*args))
    jax.block_until_ready(fn(*args))
    with jax.profiler.trace(log_dir, create_perfetto_trace=True):
        t = time.perf_counter()
        for _ in range(calls):
            out = fn(*args)
        jax.block_until_ready(out)
        wall = (time.perf_counter() - t) / calls
    files = sorted(glob.glob(os.path.join(log_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not files:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {log_dir}")
    if keep is not None and os.path.getsize(files[-1]) < 8 << 20:
        shutil.copyfile(files[-1], keep)
    with gzip.open(files[-1], "rt") as f:
        return json.load(f), wall


def build_parts(p: planner_lib.Planner, spec, K: int, H: int, kernel: str) -> dict:
    """Each part as (jitted fn, args): the costs' value + gradient at batch K, the U-Net forward at batch K."""
    ob, x0 = cost_inputs(p, spec, K, H)
    ccfg = dataclasses.replace(p.cfg.costs, kernel=kernel)
    robot, boxes = p.robot, p.boxes
    vg = jax.jit(jax.vmap(lambda q: costs_lib.value_and_guidance_gradient(q, ob, 100, ccfg, robot, boxes)))
    val = jax.jit(jax.vmap(lambda q: costs_lib.sum_of_costs(q, ob, 100, ccfg, robot, boxes)))
    m = p.model
    tt = jnp.full((K,), 100, jnp.int32)
    unet = jax.jit(lambda pr, x: model_lib.apply(pr, m.model_cfg, x, tt))
    # the chain's form (PlannerConfig.time_table): the time projections precomputed, one row passed in
    table = model_lib.time_projections(m.params, m.model_cfg, jnp.arange(100, 101, dtype=jnp.int32))
    unet_table = jax.jit(lambda pr, x, row: model_lib.apply(pr, m.model_cfg, x, tt, time_proj=row))
    return {"costs_vg": (vg, (x0,)), "costs_value": (val, (x0,)), "unet": (unet, (m.params, x0)),
            "unet_table": (unet_table, (m.params, x0, table))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_common_args(ap)
    ap.add_argument("--kernel", default="pallas", help="CostConfig.kernel for the cost parts: xla, pallas, auto")
    ap.add_argument("--parts", default="costs_vg,costs_value,unet_table")
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--top", type=int, default=40)
    ap.add_argument("--tag", default="default")
    a = ap.parse_args(argv)
    if a.calls < 1 or a.k < 1:
        ap.error("--calls and --k must be at least 1")
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res = dict(provenance(), tag=a.tag, k=a.k, kernel=a.kernel, calls=a.calls,
               xla_flags=os.environ.get("XLA_FLAGS", ""), devices=[str(d) for d in jax.devices()])
    p = planner_lib.Planner(model_dir=a.model, cfg=planner_lib.PlannerConfig(obstacle_bucket=a.bucket))
    spec = ev.load_problems(a.set, 1, select="spread")[0]
    parts = build_parts(p, spec, a.k, a.horizon, a.kernel)
    for name in a.parts.split(","):
        if name not in parts:
            ap.error(f"unknown part {name!r}; choose from {sorted(parts)}")
        fn, args = parts[name]
        out.with_name(f"{out.name}.{name}.hlo.txt").write_text(fn.lower(*args).compile().as_text())
        with tempfile.TemporaryDirectory() as d:
            trace, wall = profile(fn, args, a.calls, d, out.with_name(f"{out.name}.{name}.trace.json.gz"))
        s = summarise_trace(trace, a.calls, a.top)
        s["wall_us_per_call"] = wall * 1e6
        res[name] = s
        print(json.dumps({"part": name, "wall_us": round(wall * 1e6, 1),
                          "busy_us": round(s["device_busy_us_per_call"], 1),
                          "launches": s["launches_per_call"],
                          "top": [(k["name"][:60], round(k["total_us_per_call"], 1)) for k in s["kernels"][:8]]}),
              flush=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(json.dumps(res, indent=1, default=str))
        os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
