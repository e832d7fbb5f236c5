"""Per-set time limits for one evaluation call, from what each set has left (SET_S_LIST for s5_call_b.sh).

Equal limits leave a nearly finished set's share unused (session 21: 806 / 470 / 413 problems left after three
calls of equal shares). Each set's need is its remaining problems at RATE problems/s plus a fixed start-up; when
the needs fit in the call, each set gets its need and the slack is spread in proportion to them; when they do
not, the time is split in proportion to the remaining problems. A finished set gets 0 (s5_call_b.sh skips it).
The first set with problems left also pays for the call's compiles (its processes compile the IK and chain
programs that the later sets reuse: session 22's third call gave Hybrid, first, 1.3 problems/s against 1.6 for
the others), so it needs FIRST_EXTRA seconds more, and it gets them first when the needs do not fit.

Remaining = problems_total - problems_done of the set's summary.json in the first of FOLDERS that holds one (a
warm machine's own folder first, then the committed ones); a set with no summary counts TOTAL problems.

Usage: python3 set_shares.py SECONDS SETS FOLDER [FOLDER ...] [--rate R] [--startup S] [--first-extra S] [--total N]
       prints e.g. "280,130,110" (the sets' order as given, comma-separated)
"""
from __future__ import annotations

import argparse
import json
import pathlib


def shares(remaining: list[int], seconds: float, rate: float = 1.6, startup: float = 10.0,
           first_extra: float = 0.0) -> list[int]:
    """Whole seconds for each set, summing to at most `seconds`; 0 for a set with nothing left. The first set
    with problems left needs `first_extra` seconds more (the call's compiles), given to it first when the
    needs do not fit."""
    if seconds < 0 or rate <= 0 or startup < 0 or first_extra < 0:
        raise ValueError(f"shares: need seconds >= 0, rate > 0, startup >= 0, first_extra >= 0 "
                         f"(got {seconds}, {rate}, {startup}, {first_extra})")
    need = [r / rate + startup if r > 0 else 0.0 for r in remaining]
    tot_rem = sum(max(r, 0) for r in remaining)
    if tot_rem == 0:
        return [0] * len(remaining)
    first = next(i for i, r in enumerate(remaining) if r > 0)
    need[first] += first_extra
    tot_need = sum(need)
    if tot_need <= seconds:
        return [int(n * seconds / tot_need) for n in need]
    extra = min(first_extra, seconds)
    out = [max(r, 0) * (seconds - extra) / tot_rem for r in remaining]
    out[first] += extra
    return [int(x) for x in out]


def remaining_of(set_name: str, folders: list[pathlib.Path], total: int) -> int:
    for f in folders:
        p = f / set_name / "summary.json"
        if p.is_file():
            d = json.loads(p.read_text())
            return max(int(d.get("problems_total", total)) - int(d.get("problems_done", 0)), 0)
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("seconds", type=float)
    ap.add_argument("sets")
    ap.add_argument("folders", nargs="+", type=pathlib.Path)
    ap.add_argument("--rate", type=float, default=1.6, help="problems per second of one set's processes together")
    ap.add_argument("--startup", type=float, default=10.0, help="seconds each set with problems left needs more")
    ap.add_argument("--first-extra", type=float, default=30.0,
                    help="seconds more for the first set with problems left (the call's compiles)")
    ap.add_argument("--total", type=int, default=1800)
    a = ap.parse_args(argv)
    names = [s for s in a.sets.split(",") if s]
    rem = [remaining_of(s, a.folders, a.total) for s in names]
    print(",".join(str(x) for x in shares(rem, a.seconds, a.rate, a.startup, a.first_extra)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
