"""Land a device call's returned evaluation folders in the committed ones, losing nothing, then pair each variant.

A call of `benchmarks/device/s18_call_variants.sh` returns RETURNED/<variant>/<set>/ (evaluate's folders, each
continued from a committed seed). For each of them this script

1. refuses, unless --force, when the committed folder holds a scored problem the returned one lacks (the call did
   not start from it: landing would lose records);
2. replaces DEST/<variant>/<set> by the returned folder, without its `.run.lock`, and packs it
   (`evaluate.pack_results`);
3. with --pair-with, writes DEST/paired_<slug>_vs_default/ (`experiments/paired_compare.py`) against the
   reference folder for every variant landed, over every set its folder holds (landed now or before).

DEST is --into, or for a <variant>/<set> named by --to VARIANT/SET=FOLDER that folder (e.g. the ensemble's sets
live in two sessions' folders). Prints one line a folder: records before and after, success (paper's criterion).

  python experiments/land_results.py /tmp/r3/ablate --into experiments/results/ablate_h200_s22_v2_20261223 \
      --pair-with "experiments/results/eval_h200_s20_v2_20261223/dynamic+rad~w=0.008333" --label "(H200, s25)"
"""
from __future__ import annotations

import argparse
import contextlib
import io
import pathlib
import re
import shutil
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import paired_compare  # the same folder: records by digest, the pairing itself

from socdiff_jax import evaluate as ev


def slug(variant: str) -> str:
    """A folder-name form of a variant: "fixed:32+rad+w:0.008333" -> "fixed32_rad_w0.008333"."""
    return re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9.]+", "_", variant.replace(":", ""))).strip("_")


def returned_folders(returned: pathlib.Path) -> list[tuple[str, str, pathlib.Path]]:
    """(variant, set, folder) of every RETURNED/<variant>/<set>/ that holds evaluate's run.json."""
    out = [(run.parent.parent.name, run.parent.name, run.parent) for run in sorted(returned.glob("*/*/run.json"))]
    if not out:
        raise SystemExit(f"error: {returned}: no <variant>/<set>/run.json under it")
    return out


def _refuse(src: pathlib.Path, dst: pathlib.Path, lost: list[str]) -> None:
    raise SystemExit(f"error: {dst}: {len(lost)} scored problems are not in {src} (the call did not continue this "
                     "folder); nothing landed. --force replaces it anyway.")


def replace(src: pathlib.Path, dst: pathlib.Path) -> None:
    """Replace dst by a copy of src without its .run.lock, packed; dst is removed only once its successor is whole."""
    tmp = dst.with_name(dst.name + ".landing")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(src, tmp)
    (tmp / ".run.lock").unlink(missing_ok=True)
    ev.pack_results(tmp)
    if dst.exists():
        shutil.rmtree(dst)
    tmp.rename(dst)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("returned", type=pathlib.Path, help="the call's folder of <variant>/<set>/ (e.g. /tmp/r3/ablate)")
    ap.add_argument("--into", type=pathlib.Path, required=True, help="the committed folder of <variant>/<set>/")
    ap.add_argument("--to", action="append", default=[], metavar="VARIANT/SET=FOLDER",
                    help="land this <variant>/<set> in FOLDER instead of --into")
    ap.add_argument("--pair-with", help="reference folder of <set>/ (the default planner) to pair each variant with")
    ap.add_argument("--ref-label", default="dynamic start, the default")
    ap.add_argument("--label", default="", help="appended to each variant's label in the pairings, e.g. '(H200, s25)'")
    ap.add_argument("--force", action="store_true", help="land even where the committed folder has records the returned lacks")
    a = ap.parse_args(argv)
    to = {}
    for item in a.to:
        # a variant has no '/' but may hold '=' (dynamic+rad~w=0.008333): the key ends at the first '=' after its '/'
        cut = item.find("=", item.find("/") + 1) if "/" in item else -1
        key, folder = (item[:cut], item[cut + 1:]) if cut > 0 else (item, "")
        if key.count("/") != 1 or not folder:
            ap.error(f"--to {item!r}: expected VARIANT/SET=FOLDER")
        to[tuple(key.split("/"))] = pathlib.Path(folder)
    found = returned_folders(a.returned)
    unknown = set(to) - {(v, s) for v, s, _ in found}
    if unknown:
        ap.error(f"--to names {', '.join('/'.join(k) for k in sorted(unknown))}, which the call did not return")
    if a.pair_with and not pathlib.Path(a.pair_with).is_dir():
        ap.error(f"--pair-with {a.pair_with}: not a folder")
    # every folder's records read once and checked before any lands, so a refusal leaves the tree as it was
    plan = []
    for v, s, src in found:
        dest = to.get((v, s), a.into)
        dst = dest / v / s
        old = paired_compare.records(dst) if dst.is_dir() else {}
        new = paired_compare.records(src)
        lost = sorted(set(old) - set(new))
        if lost and not a.force:
            _refuse(src, dst, lost)
        plan.append((dest, v, src, dst, len(old), new))
    landed = []  # (dest, variant), in the order first landed
    for dest, v, src, dst, before, new in plan:
        replace(src, dst)
        if (dest, v) not in landed:
            landed.append((dest, v))
        pct = 100.0 * sum(bool(r.get("success_paper")) for r in new.values()) / len(new) if new else float("nan")
        print(f"{dst}: {before} -> {len(new)} records, {pct:.1f}% (paper's criterion)")
    if a.pair_with:
        ref = pathlib.Path(a.pair_with)
        for dest, v in landed:
            # every set the variant's folder holds and the reference has, not only those this call landed
            sets = sorted(d.name for d in (dest / v).iterdir() if (d / "run.json").is_file() and (ref / d.name).is_dir())
            out = dest / f"paired_{slug(v)}_vs_default"
            with contextlib.redirect_stdout(io.StringIO()):  # it prints its whole table; paired.md keeps it
                paired_compare.main(["--a", str(dest / v), "--a-label", f"{v} {a.label}".strip(), "--b", a.pair_with,
                                     "--b-label", a.ref_label, "--sets", ",".join(sorted(sets)), "--out", str(out)])
            print(f"paired: {out / 'paired.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
