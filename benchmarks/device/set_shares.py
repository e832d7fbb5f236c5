"""Per-set time limits for one evaluation call, from what each set has left (SET_S_LIST for s5_call_b.sh).

Equal limits leave a nearly finished set's share unused (session 21: 806 / 470 / 413 problems left after three
calls of equal shares). Each set's need is its remaining problems at RATE problems/s plus a fixed start-up; when
the needs fit in the call, each set gets its need and the slack is spread in proportion to them; when they do
not, the time is split in proportion to the remaining problems. A finished set gets 0 (s5_call_b.sh skips it).

Remaining = problems_total - problems_done of the set's summary.json in the first of FOLDERS that holds one (a
warm machine's own folder first, then the committed ones); a set with no summary counts TOTAL problems.

Usage: python3 set_shares.py SECONDS SETS FOLDER [FOLDER ...] [--rate R] [--startup S] [--total N]
       prints e.g. "280,130,110" (the sets' order as given, comma-separated)
"""
from __future__ import annotations

import argparse
import json
import pathlib


def shares(remaining: list[int], seconds: float, rate: float = 1.6, startup: float = 10.0) -> list[int]:
    """Whole seconds for each set, summing to at most `seconds`; 0 for a set with nothing left."""
    if seconds < 0 or rate <= 0 or startup < 0:
        raise ValueError(f"shares: need seconds >= 0, rate > 0, startup >= 0 (got {seconds}, {rate}, {startup})")
    need = [r / rate + startup if r > 0 else 0.0 for r in remaining]
    tot_need, tot_rem = sum(need), sum(max(r, 0) for r in remaining)
    if tot_rem == 0:
        return [0] * len(remaining)
    if tot_need <= seconds:
        return [int(n * seconds / tot_need) for n in need]
    return [int(max(r, 0) * seconds / tot_rem) for r in remaining]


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
    ap.add_argument("--startup", type=float, default=10.0)
    ap.add_argument("--total", type=int, default=1800)
    a = ap.parse_args(argv)
    names = [s for s in a.sets.split(",") if s]
    rem = [remaining_of(s, a.folders, a.total) for s in names]
    print(",".join(str(x) for x in shares(rem, a.seconds, a.rate, a.startup)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
