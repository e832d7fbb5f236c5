"""Re-plan only the failed problems of an evaluation, then check that the re-plans reproduce the originals.

Records written before session 22 lack the waypoint-only verdicts (`success_paper_waypoints`,
`success_mpinets_waypoints`: M-pi-nets' literal rule, no collision at any waypoint). A success already passes
them (free along the segments, so at the waypoints), so only the failures need planning again. Re-planning
all of a set would take an hour of device time; this takes the failures' few minutes.

  seed SRC DST     DST/<set>/ gets SRC's run.json, every record except the failed and errored ones (packed)
                   and a summary of those (so that benchmarks/device/set_shares.py sees what is left). An evaluation resumed in DST (the same settings, e.g. `s20_call_speed_eval.sh`
                   with SLICE_FROM=DST) plans exactly the missing chunks, with the keys of the first run
                   (chunk c is planned with fold_in(key, c)).
  compare ORIG NEW --out DIR
                   each re-planned record against ORIG's: reproduced when the chosen candidate, its cost
                   (within --cost-tol), the verdict and the first collision are the same. The literal rates use
                   the originals' verdicts. A reproduced failure adds its waypoint verdict. A failure that did
                   not reproduce counts as unknown: the rates are then given as bounds, and as an estimate from
                   the re-plans as second draws (of those failing along the segments again, the share passing at
                   the waypoints). A re-plan never replaces an original, so a second draw cannot raise a success rate.
  add-missing ORIG NEW
                   NEW's records of problems ORIG never scored (a set's unfinished rest) written into ORIG/<set>/
                   as chunk files (then pack it with experiments/pack_results.py); the re-plans stay out.

Usage: python experiments/replan_failures.py seed SRC DST [--sets hybrid,global,both]
       python experiments/replan_failures.py compare ORIG NEW --out DIR [--sets ...] [--cost-tol 1e-5]
       python experiments/replan_failures.py add-missing ORIG NEW [--sets ...]
       (SRC, DST, ORIG and NEW hold <set>/ evaluation folders)
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import evaluate as ev

LITERAL = ("success_paper", "success_mpinets")


def kept(records: list[dict]) -> list[dict]:
    """The records a re-plan keeps: solved ones without an error."""
    return [r for r in records if r.get("error") is None and r.get("success_paper")]


def _write_by_chunk(folder: pathlib.Path, records: list[dict]) -> None:
    """Records written as the evaluation writes them: one chunk file per chunk (`evaluate.write_chunk`)."""
    by_chunk: dict = {}
    for r in records:
        by_chunk.setdefault(r["chunk"], []).append(r)
    for c, recs in by_chunk.items():
        ev.write_chunk(folder, c, recs)


def seed(src: pathlib.Path, dst: pathlib.Path, sets: list[str]) -> dict:
    """Write dst/<set>/ (run.json, packed kept records, their summary) for each set; {set: {"kept": n,
    "dropped": m}}. The summary keeps SRC's problems_total and meta."""
    out = {}
    for s in sets:
        recs = ev.read_results(src / s)
        keep = kept(recs)
        d = dst / s
        d.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / s / "run.json", d / "run.json")
        _write_by_chunk(d, keep)
        ev.pack_results(d)  # one packed file, written atomically and read back before the chunk files go
        old = json.loads((src / s / "summary.json").read_text()) if (src / s / "summary.json").is_file() else {}
        ev.write_summary(d, ev.summarize(keep, total=old.get("problems_total"), meta=old.get("meta")))
        out[s] = {"kept": len(keep), "dropped": len(recs) - len(keep)}
    return out


def add_missing(orig: pathlib.Path, new: pathlib.Path, sets: list[str]) -> dict:
    """Write NEW's records of problems absent from ORIG into ORIG/<set>/ as chunk files, and ORIG's summary again
    over all its records (its device, date and run settings kept; `added_records` says what was added, from where);
    {set: records added}."""
    out = {}
    for s in sets:
        existing = ev.read_results(orig / s)
        have = {r["digest"] for r in existing}
        add = [r for r in ev.read_results(new / s) if r["digest"] not in have]
        _write_by_chunk(orig / s, add)
        out[s] = len(add)
        if add:
            f = orig / s / "summary.json"
            old = json.loads(f.read_text()) if f.is_file() else {}
            fresh = ev.summarize(existing + add, total=old.get("problems_total"), meta=old.get("meta"))
            counts = ("problems_done", "problems_total", "overall", "by_scene_type", "by_problem_type")
            merged = {**fresh, **old, **{k: fresh[k] for k in counts}}  # old's device, date and settings; new counts
            merged["added_records"] = list(old.get("added_records", [])) + [{"n": len(add), "from": str(new / s),
                                                                            "summarized": fresh.get("date")}]
            ev.write_summary(orig / s, merged)
    return out


def same(a: dict, b: dict, cost_tol: float) -> bool:
    """Does re-plan b reproduce original a (chosen candidate, cost, verdict, first collision)?"""
    if a.get("error") or b.get("error"):
        return False
    ca, cb = a.get("cost"), b.get("cost")
    close = ca == cb or (ca is not None and cb is not None and abs(ca - cb) <= cost_tol * max(1.0, abs(ca)))
    return (a.get("candidate_index") == b.get("candidate_index") and close
            and a.get("success_paper") == b.get("success_paper") and a.get("first_collision") == b.get("first_collision"))


def compare_set(orig: list[dict], new: list[dict], cost_tol: float) -> dict:
    """The literal rates of one set from its original records and the re-plans of its failures."""
    by_digest = {r["digest"]: r for r in new}
    n = len(orig)
    counts = {"problems": n, "replanned": 0, "reproduced": 0, "not_reproduced": 0, "missing": 0}
    lo = {k: 0 for k in LITERAL}
    unknown = 0
    again, again_wp = 0, {k: 0 for k in LITERAL}  # not-reproduced re-plans that fail along the segments again
    for r in orig:
        if r.get("error") is None and r.get("success_paper"):
            lo["success_paper"] += 1
            lo["success_mpinets"] += bool(r.get("success_mpinets"))
            continue
        b = by_digest.get(r["digest"])
        if b is None:
            counts["missing"] += 1
            unknown += 1
            continue
        counts["replanned"] += 1
        if not same(r, b, cost_tol):
            counts["not_reproduced"] += 1
            unknown += 1
            if b.get("error") is None and not b.get("success_paper"):
                again += 1
                for k in LITERAL:
                    again_wp[k] += bool(b.get(f"{k}_waypoints"))
            continue
        counts["reproduced"] += 1
        for k in LITERAL:
            lo[k] += bool(b.get(f"{k}_waypoints"))
    pct = lambda x: 100.0 * x / n if n else None
    # Where the re-plans did not reproduce (another machine's autotuner can pick other kernels, so other rounding),
    # each is still a second draw of the same planner on the same problem: of those that fail along the segments
    # again, the share that passes at the waypoints estimates it for the unknown failures (an estimate, not a bound).
    est = {k: (pct(v + unknown * again_wp[k] / again) if again else None) for k, v in lo.items()}
    return {**counts, "main_pct": {k: pct(sum(bool(r.get(k)) for r in orig)) for k in LITERAL},
            "waypoints_pct_low": {k: pct(v) for k, v in lo.items()},
            "waypoints_pct_high": {k: pct(v + unknown) for k, v in lo.items()},
            "redraw": {"failed_again": again, "failed_again_pass_waypoints": again_wp},
            "waypoints_pct_est": est}


def table_lines(doc: dict) -> list[str]:
    """The Markdown table of `compare`'s doc (also stored in waypoints.json as "table", which report.py shows)."""
    lines = [("| set | problems | re-planned | reproduced | not reproduced | missing | again | paper % (segments) | "
              "paper % (waypoints) | est. | M-pi-nets % (segments) | M-pi-nets % (waypoints) | est. |"), "|---" * 13 + "|"]

    def rng(c, k):
        lo, hi = c["waypoints_pct_low"][k], c["waypoints_pct_high"][k]
        return f"{lo:.1f}" if abs(hi - lo) < 1e-9 else f"{lo:.1f}-{hi:.1f}"

    def est(c, k):
        e = c.get("waypoints_pct_est", {}).get(k)
        return "-" if e is None else f"{e:.1f}"

    for s, c in doc["sets"].items():
        rd = c.get("redraw", {"failed_again": 0, "failed_again_pass_waypoints": {"success_paper": 0}})
        lines.append(f"| {s} | {c['problems']} | {c['replanned']} | {c['reproduced']} | {c['not_reproduced']} | "
                     f"{c['missing']} | {rd['failed_again_pass_waypoints']['success_paper']} / {rd['failed_again']} | "
                     f"{c['main_pct']['success_paper']:.1f} | {rng(c, 'success_paper')} | {est(c, 'success_paper')} | "
                     f"{c['main_pct']['success_mpinets']:.1f} | {rng(c, 'success_mpinets')} | {est(c, 'success_mpinets')} |")
    return lines


def markdown(doc: dict) -> str:
    lines = ["# The criteria at the waypoints only (M-pi-nets' literal rule), from re-planned failures", "",
             (f"Generated by `experiments/replan_failures.py compare` from `{doc['orig']}` (the originals) and "
              f"`{doc['new']}` (the failures re-planned with the same keys). A success passes at the waypoints as "
              "it does along the segments. A failure adds its waypoint verdict only where its re-plan reproduced "
              "it; the others are unknown, hence low and high bounds. A re-plan that did not reproduce is still a "
              "second draw of the same planner on the same problem: 'est.' applies the share of those failing along "
              "the segments again that pass at the waypoints ('again' column: passing / failing again, paper's "
              "criterion) to every unknown failure."), ""]
    return "\n".join(lines + table_lines(doc)) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a1 = sub.add_parser("seed")
    a1.add_argument("src", type=pathlib.Path)
    a1.add_argument("dst", type=pathlib.Path)
    a2 = sub.add_parser("compare")
    a2.add_argument("orig", type=pathlib.Path)
    a2.add_argument("new", type=pathlib.Path)
    a2.add_argument("--out", type=pathlib.Path, required=True)
    a2.add_argument("--cost-tol", type=float, default=1e-5, help="relative tolerance on the chosen candidate's cost")
    a3 = sub.add_parser("add-missing")
    a3.add_argument("orig", type=pathlib.Path)
    a3.add_argument("new", type=pathlib.Path)
    for p in (a1, a2, a3):
        p.add_argument("--sets", default="hybrid,global,both")
    a = ap.parse_args(argv)
    sets = [s for s in a.sets.split(",") if s]
    if a.cmd == "seed":
        for s in sets:
            if not (a.src / s / "run.json").is_file():
                ap.error(f"{a.src / s}: no run.json (not an evaluation folder)")
        if a.src.resolve() == a.dst.resolve():
            ap.error("DST must differ from SRC")
        for s in sets:
            if (a.dst / s).is_dir() and ev.read_results(a.dst / s):
                ap.error(f"{a.dst / s} already holds records: seed into an empty folder")
        for s, c in seed(a.src, a.dst, sets).items():
            print(f"{s}: kept {c['kept']}, dropped {c['dropped']} (to be re-planned)")
        return 0
    for s in sets:  # compare and add-missing read both folders of every set
        for f in (a.orig / s, a.new / s):
            if not f.is_dir():
                ap.error(f"{f}: not a folder")
    if a.cmd == "add-missing":
        for s, n in add_missing(a.orig, a.new, sets).items():
            print(f"{s}: added {n} records")
        return 0
    from socdiff_jax.provenance import provenance

    doc = {**provenance(), "orig": str(a.orig), "new": str(a.new), "cost_tol": a.cost_tol, "sets": {}}
    for s in sets:
        doc["sets"][s] = c = compare_set(ev.read_results(a.orig / s), ev.read_results(a.new / s), a.cost_tol)
        print(f"{s}: {c['reproduced']} of {c['replanned']} re-plans reproduced ({c['missing']} missing); "
              f"paper waypoints {c['waypoints_pct_low']['success_paper']:.1f}-{c['waypoints_pct_high']['success_paper']:.1f}%")
    doc["table"] = table_lines(doc)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "waypoints.json").write_text(json.dumps(doc, indent=1) + "\n")
    (a.out / "waypoints.md").write_text(markdown(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
