"""Pack evaluation folders' chunk files into one gzipped file each (`evaluate.pack_results`), for committing.

A committed evaluation of a whole 1,800-problem set is about 2.3 MB of small JSON files (about 1.3 KB a
record), and every device call carries the tree (64 MiB at most); packed it is about a sixth of that (the
committed folders of session 10: 4.11 MB -> 0.68 MB). Packed folders read, report and
resume as before (`evaluate.read_results`, `evaluate.evaluate`).

Usage: python experiments/pack_results.py FOLDER [FOLDER ...]   (each searched for evaluation folders: run.json)
"""
from __future__ import annotations

import argparse
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from socdiff_jax import evaluate as ev


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    a = ap.parse_args(argv)
    found = 0
    for top in map(pathlib.Path, a.folders):
        if not top.is_dir():
            ap.error(f"{top}: not a folder")
        for run in sorted(top.rglob("run.json")):
            before = sum(p.stat().st_size for p in run.parent.glob("results_[0-9]*.jsonl"))
            r = ev.pack_results(run.parent)
            after = (run.parent / ev.PACKED_NAME).stat().st_size if r["chunks"] else 0
            print(f"{run.parent}: {r['chunks']} chunks, {r['records']} records, {r['removed']} files "
                  f"({before:,} -> {after:,} bytes)")
            found += 1
    if not found:
        print("no evaluation folder (run.json) found", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
