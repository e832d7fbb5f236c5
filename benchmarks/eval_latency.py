"""Single-problem latency read from an evaluation's own records (#10), for a range of its chunks.

An evaluation at P = 1 times every plan (`timings`: ik, chain, check, total seconds, host wall clock
around each part, blocked on the device). This script summarises those timings for the chunks a
given device call planned, so that a latency row names exactly which plans it is made of: e.g. the
chunks planned with the background data generator off (`NO_DATAGEN=1`) and not the ones planned while
it loaded the host. Records whose plan compiled (`compiled: true`) are left out and counted, and so are
records planned beside other evaluation processes on the same GPU (`"worker": [i, n]`, n > 1: throughput,
not latency).

Usage:
  python benchmarks/eval_latency.py EVAL_ROOT --variant dynamic --from-chunk both=159,hybrid=152,global=150 \
      --label "session 11, generator off" --out benchmarks/results/latency_h100_s11_idle_20261221.json
"""
from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import subprocess
import sys

import numpy as np

PARTS = ("ik", "chain", "check", "total")


def _stats(values: list[float]) -> dict:
    a = np.asarray(values, dtype=np.float64)
    return {"n": int(a.size), "median": float(np.median(a)), "mean": float(a.mean()),
            "p10": float(np.percentile(a, 10)), "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def summarise(records: list[dict]) -> dict:
    """Median / mean / p10 / p90 of each timed part over the records that did not compile, overall and
    per scene family."""
    alone = [r for r in records if (r.get("worker") or [0, 1])[1] == 1]
    warm = [r for r in alone if not r.get("compiled") and r.get("timings")]
    out = {"records": len(records), "concurrent_excluded": len(records) - len(alone),
           "compiled_excluded": len(alone) - len(warm)}
    if not warm:
        return out
    out["parts_s"] = {p: _stats([r["timings"][p] for r in warm]) for p in PARTS}
    fams = sorted({r["scene_type"] for r in warm})
    out["total_s_by_scene"] = {f: _stats([r["timings"]["total"] for r in warm if r["scene_type"] == f])
                               for f in fams}
    out["chain_s_by_outcome"] = {
        k: _stats([r["timings"]["chain"] for r in warm if bool(r["success_paper"]) == v])
        for k, v in (("solved", True), ("failed", False)) if any(bool(r["success_paper"]) == v for r in warm)}
    out["start_step_mean"] = float(np.mean([r["start_step"] for r in warm]))
    return out


def _parse_from(spec: str) -> dict[str, int]:
    out = {}
    for item in filter(None, spec.split(",")):
        name, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--from-chunk wants SET=CHUNK items, got {item!r}")
        out[name.strip()] = int(value)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=pathlib.Path, help="evaluation root (ROOT/<variant>/<set>/)")
    ap.add_argument("--variant", default="dynamic")
    ap.add_argument("--from-chunk", default="", help="SET=FIRST_CHUNK,...: keep chunks >= FIRST_CHUNK of each set")
    ap.add_argument("--to-chunk", default="", help="SET=END_CHUNK,...: keep chunks < END_CHUNK of each set")
    ap.add_argument("--label", default="", help="what these plans are (e.g. which call, host load)")
    ap.add_argument("--out", type=pathlib.Path, required=True)
    args = ap.parse_args(argv)

    from socdiff_jax import evaluate as ev

    lo, hi = _parse_from(args.from_chunk), _parse_from(args.to_chunk)
    vdir = args.root / args.variant
    if not vdir.is_dir():
        raise SystemExit(f"{vdir} is not a folder (expected ROOT/<variant>/<set>/)")
    sets = sorted(p.name for p in vdir.iterdir() if p.is_dir())
    result = {"label": args.label, "root": str(args.root), "variant": args.variant,
              "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              "script_commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], check=False, capture_output=True,
                                              text=True).stdout.strip(),
              "from_chunk": lo, "to_chunk": hi, "sets": {}}
    everything = []
    for s in sets:
        run = json.loads((vdir / s / "run.json").read_text())
        summ = json.loads((vdir / s / "summary.json").read_text()) if (vdir / s / "summary.json").exists() else {}
        recs = [r for r in ev.read_results(vdir / s)
                if lo.get(s, 0) <= r["chunk"] < hi.get(s, 1 << 30)]
        everything += recs
        result["sets"][s] = {"meta": run.get("meta", {}), "card": summ.get("card"), "jax": summ.get("jax"),
                             "eval_commit": summ.get("commit"), "eval_date": summ.get("date"), **summarise(recs)}
    result["all"] = summarise(everything)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    a = result["all"]
    if "parts_s" in a:
        print(f"{args.out}: {a['parts_s']['total']['n']} plans, total median {a['parts_s']['total']['median']:.3f} s "
              f"(chain {a['parts_s']['chain']['median']:.3f}, ik {a['parts_s']['ik']['median']:.3f}, "
              f"check {a['parts_s']['check']['median']:.3f}); {a['compiled_excluded']} compiling left out")
    return 0


if __name__ == "__main__":
    sys.exit(main())
