"""The paper's Tables 1, 2 and 3 built from saved evaluation results (never typed by hand).

Usage:
  python experiments/paper_tables.py --eval DIR [--eval DIR ...] [--ompl DIR ...] [--no-ompl]
         [--legacy-variant VARIANT] [--metric success_paper_pct|success_mpinets_pct]
         [--out experiments/results/tables]

Each --eval DIR holds DIR/<variant>/<set>/summary.json (benchmarks/device/eval_sets.py; variant is the
folder name: dynamic, off, fixed:S, xt, xt:S, ensemble, single:I) or, in the older layout of one
variant, DIR/<set>/summary.json (set in global, both, hybrid); the older layout's variant is its
meta.variant, else --legacy-variant, else "dynamic". Later --eval dirs override earlier ones for the
same (variant, set). --ompl DIR (default experiments/results/ompl_baseline) holds
experiments/ompl_baseline.py's <set>_<planner>_<budget>s.json files.
Writes OUT/tables.md (Markdown) and OUT/tables.json (every number with the file it came from).
Our cells read "success % (n=problems)"; runs that do not exist read "not run". The paper's published
numbers sit in separate columns labelled as the paper's; they were measured on M-pi-nets' 1,800-problem
sets, ours on regenerated M-pi-nets-style sets, so the two are not the same problems.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import gzip
import json
import pathlib
import re
import sys

from socdiff_jax.cli import EXIT_BAD_INPUT, InputError
from socdiff_jax.provenance import cited, run_calls

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import paired_compare  # noqa: E402  (the same folder: records by digest, McNemar)

ROOT = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_OMPL = ROOT / "experiments" / "results" / "ompl_baseline"
DEFAULT_OUT = ROOT / "experiments" / "results" / "tables"
SETS = ("global", "both", "hybrid")
METRICS = ("success_paper_pct", "success_mpinets_pct")
FORMAT = "socdiff.paper_tables/1"
#: Where the paper's numbers were copied from (the seed paper's LaTeX text).
PAPER_FILE = "/work/shared/seed/000_5b980ddbe035e2f6.txt"

# ----------------------------------------------------------------------------- the paper's numbers
# Transcribed from PAPER_FILE; tests/test_paper_tables.py re-reads the LaTeX rows and compares.
# Values are (global, both, hybrid) in %, None where the paper prints "-" or has no column.

#: Table 1 (\label{tab:method_comparison}, "Comparison of Success Rates(%)"), every row, paper's names.
PAPER_TABLE1 = {
    "G.Fabrics": (38.44, 60.06, 59.33),
    "Storm": (50.22, 76.00, 74.50),
    "CHOMP": (26.67, 32.20, 31.61),
    "MPNets": (65.28, 67.67, 41.33),
    "MπNets": (75.78, 95.06, 95.33),
    "EDMP": (75.93, 85.06, 86.13),
    "GDP": (87.00, 92.61, 92.83),  # sic: the paper's row name (its text cites GPD)
    "Cascaded Diffusion": (85.13, None, 98.00),
    "Ours": (94.22, 96.88, 96.66),
}
#: Table 2 (\label{tab:ablation_start_step}): start step -> success %, on the Both set only.
PAPER_TABLE2_BOTH = {"32": 90.88, "64": 94.33, "128": 95.44, "256": 96.22, "Dynamic(Ours)": 96.88}
#: Table 3 (\label{tab:ablation_pred}): guidance trajectory -> (global, both, hybrid).
PAPER_TABLE3 = {
    "Current Trajectory(τ_t)": (89.44, 91.44, 91.94),
    "Predicted Trajectory(τ̂_0)": (94.22, 96.88, 96.66),
}
OMPL_NAMES = {"rrtconnect": "RRT-Connect", "bitstar": "BIT*"}


@dataclasses.dataclass(frozen=True)
class Run:
    """One saved result of one method on one set.

    Attributes:
      variant: eval_sets.py's variant ("dynamic", "fixed:64", ...) or "ompl:<planner>:<budget>s".
      set: global | both | hybrid.
      values: {metric: % or None} for METRICS.
      n: problems scored.
      total: problems the run was asked for (n < total: stopped by its time limit).
      errors: problems whose planner raised (counted as failures).
      file: the summary / result file read.
      root: the --eval / --ompl directory it came from.
      layout: "variant/set", "set (legacy)" or "ompl".
      card, commit, date: provenance stored in the file.
      k: candidates K (None for OMPL).
      model_dir, set_file: what was evaluated, as stored in meta.
      scene_n: {scene type: problems} of the scored problems.
      interleaved: the run planned in evaluate's interleaved order, so an incomplete run's problems
        are an evenly spread sample of the set rather than its first ones.
    """

    variant: str
    set: str
    values: dict
    n: int
    total: int
    errors: int
    file: str
    root: str
    layout: str
    card: str
    commit: str
    date: str
    k: int | None
    model_dir: str
    set_file: str
    scene_n: dict
    interleaved: bool = False

    @property
    def complete(self) -> bool:
        """Every problem the run was asked for was scored."""
        return self.n >= self.total


@dataclasses.dataclass(frozen=True)
class Row:
    """One table row: our run (by variant) beside the paper's number for the matching method.

    Attributes:
      label: our method in words.
      variant: the run key looked up per set.
      paper_method: the paper's row name, or None when the paper has no such method.
      paper: (global, both, hybrid) paper %, None per set where the paper has no number.
      against: the dynamic-start variant the row is paired with on the same problems (its settings' own:
        "dynamic" for the model-space rows, DEFAULT for the default's).
    """

    label: str
    variant: str
    paper_method: str | None
    paper: tuple
    against: str = "dynamic"


def _show(path: pathlib.Path) -> str:
    """The path relative to the repo when inside it (as the tables cite it), else absolute."""
    return cited(path, ROOT)


def _read_json(path: pathlib.Path) -> dict:
    try:
        raw = gzip.decompress(path.read_bytes()) if path.suffix == ".gz" else path.read_bytes()
        d = json.loads(raw)
    except (OSError, EOFError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not readable JSON ({exc})") from exc
    if not isinstance(d, dict):
        raise InputError(f"{path}: top level must be an object")
    return d


def _field(d: dict, path: pathlib.Path, *keys):
    """d[k0][k1]...; InputError naming the file and the dotted field when missing."""
    cur = d
    for i, k in enumerate(keys):
        if not isinstance(cur, dict) or k not in cur:
            raise InputError(f"{path}: missing field {'.'.join(keys[:i + 1])}")
        cur = cur[k]
    return cur


PAPER_W = 0.1  # guidance.PAPER_W: the scale a variant name means unless it says "+w:X" (no jax import here)


def canonical_variant(name: str) -> str:
    """A variant's table key: benchmarks/device/eval_sets.py's field suffix "~w=X" read as the variant
    modifier "+w:X" (guidance.variant), so "dynamic+rad~w=0.008333" is "dynamic+rad+w:0.008333"."""
    base, *items = name.split("~")
    return base + "".join(f"+{k}:{v}" for k, _, v in (i.partition("=") for i in items))


def _calls_provenance(run_json: pathlib.Path, summary: dict) -> tuple[str, str, str]:
    """(card, commit, date) of an evaluation folder: over every call its run.json records (a resumed run's calls
    may span cards, commits and days: each distinct one in call order, dates as the first and last day), else the
    summary's own (its last call's)."""
    calls = run_calls(run_json.parent)
    if not calls:
        return (str(summary.get("card", "unknown")), str(summary.get("commit", "unknown")),
                str(summary.get("date", "unknown"))[:10])

    def distinct(key: str) -> str:
        return ", ".join(dict.fromkeys(str(c.get(key, "unknown")) for c in calls))
    days = [str(c.get("date", "unknown"))[:10] for c in calls]
    return distinct("card"), distinct("commit"), days[0] if days[0] == days[-1] else f"{days[0]} to {days[-1]}"


def read_summary(path: pathlib.Path, variant: str, set_name: str, root: pathlib.Path, layout: str) -> Run:
    """One evaluate() summary.json as a Run; InputError when its meta names another variant or set."""
    d = _read_json(path)
    meta = d.get("meta") or {}
    variant = canonical_variant(variant)
    if "variant" in meta:  # a CLI run of "--variant V --w X" is the variant V+w:X (guidance.variant keeps w = 0.1)
        mv = canonical_variant(meta["variant"])
        if meta.get("w") is not None and float(meta["w"]) != PAPER_W and "+w:" not in mv:
            mv += f"+w:{float(meta['w'])}"
        meta = {**meta, "variant": mv}
    if "set" in meta and meta["set"] != set_name:
        raise InputError(f"{path}: field meta.set is {meta['set']!r} but the folder says {set_name!r}")
    if "variant" in meta and meta["variant"] != variant:
        raise InputError(f"{path}: field meta.variant is {meta['variant']!r} but the table key is {variant!r}")
    o = _field(d, path, "overall")
    n = int(_field(d, path, "overall", "n"))
    values = {m: _field(d, path, "overall", m) for m in METRICS}
    scene = {k: int(v.get("n", 0)) for k, v in (d.get("by_scene_type") or {}).items() if isinstance(v, dict)}
    card, commit, date = _calls_provenance(path.parent / "run.json", d)
    return Run(variant=variant, set=set_name, values=values, n=n,
               total=int(d.get("problems_total", n)), errors=int(o.get("errors", 0)), file=_show(path),
               root=_show(root), layout=layout, card=card, commit=commit, date=date,
               k=meta.get("k"), model_dir=str(meta.get("model_dir", "")), set_file=str(meta.get("set_file", "")),
               scene_n=scene, interleaved=bool(meta.get("interleave", False)))


def load_eval_root(root: pathlib.Path, legacy_variant: str | None = None) -> list[Run]:
    """Every summary.json under one evaluation root, in either layout (see the module docstring)."""
    root = pathlib.Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: --eval directory does not exist")
    runs = []
    for set_name in SETS:  # older layout: ROOT/<set>/summary.json, one variant
        path = root / set_name / "summary.json"
        if path.is_file():
            meta = _read_json(path).get("meta") or {}
            variant = meta.get("variant") or legacy_variant or "dynamic"
            if legacy_variant is not None and variant != legacy_variant:
                raise InputError(f"{path}: field meta.variant is {variant!r} but --legacy-variant is {legacy_variant!r}")
            runs.append(read_summary(path, variant, set_name, root, "set (legacy)"))
    for vdir in sorted(p for p in root.iterdir() if p.is_dir() and p.name not in SETS):
        for set_name in SETS:
            path = vdir / set_name / "summary.json"
            if path.is_file():
                runs.append(read_summary(path, vdir.name, set_name, root, "variant/set"))
    if not runs:
        raise InputError(f"{root}: no <variant>/<set>/summary.json or <set>/summary.json (set in {', '.join(SETS)})")
    return runs


def load_ompl_dir(root: pathlib.Path) -> list[Run]:
    """experiments/ompl_baseline.py's result files as Runs with variant 'ompl:<planner>:<budget>s'."""
    root = pathlib.Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: --ompl directory does not exist")
    runs = []
    for path in sorted([*root.glob("*.json"), *root.glob("*.json.gz")]):  # ompl_baseline.py --gzip: .json.gz
        d = _read_json(path)
        planner = str(_field(d, path, "planner"))
        budget = float(_field(d, path, "budget_s"))
        set_name = pathlib.Path(str(_field(d, path, "set"))).stem
        if set_name not in SETS:
            continue
        rows = d.get("rows") or []
        n = int(d.get("n", len(rows)))
        scene = {k: int(v.get("n", 0)) for k, v in (d.get("per_scene") or {}).items() if isinstance(v, dict)}
        runs.append(Run(variant=f"ompl:{planner}:{budget:g}s", set=set_name,
                        values={m: _field(d, path, m) for m in METRICS}, n=n, total=n,
                        errors=sum(1 for r in rows if r.get("status") == "error"), file=_show(path),
                        root=_show(root), layout="ompl", card=str(d.get("card", d.get("machine", "unknown"))),
                        commit=str(d.get("commit", "unknown")), date=str(d.get("date", "unknown")), k=None,
                        model_dir="", set_file=str(d["set"]), scene_n=scene))
    return runs


def merge(groups: list[list[Run]]) -> tuple[dict, list[dict]]:
    """{(variant, set): Run}, later groups winning; plus a list of what was overridden by what."""
    table, overridden = {}, []
    for runs in groups:
        for r in runs:
            key = (r.variant, r.set)
            if key in table:
                overridden.append({"variant": r.variant, "set": r.set, "dropped": table[key].file, "kept": r.file})
            table[key] = r
    return table, overridden


# ----------------------------------------------------------------------------- tables


def _steps(runs: dict, prefix: str, suffix: str = "") -> list[int]:
    """The steps S of the variants named prefix + S + suffix among the runs ("xt:" and "+rad": xt:64+rad -> 64)."""
    middles = {v[len(prefix):len(v) - len(suffix)] for v, _ in runs if v.startswith(prefix) and v.endswith(suffix)}
    return sorted(int(m) for m in middles if m.isdigit())


def table1_rows(runs: dict) -> list[Row]:
    """Methods of Table 1 that we run: ours, EDMP-style, MPD-style (each S found), unguided, OMPL planners."""
    none3 = (None, None, None)
    # Two readings of the paper's update line (guidance.py's notes): the step in model space (`dynamic`, the
    # default until session 14, the reading of every ablation of Tables 2 and 3) and in radians (`dynamic+rad`,
    # the default since).
    rows = [Row("Ours: dynamic start, guidance on x̂0 (step in model space)", "dynamic", "Ours", PAPER_TABLE1["Ours"]),
            Row("Ours, step in radians, w = 0.1 (the default of sessions 14-17)", "dynamic+rad", None, none3),
            Row("Ours, step in radians, w = 0.1 / 12 (the default since session 18)", "dynamic+rad+w:0.008333", None,
                none3),
            Row("EDMP-style ensemble of guides", "ensemble", "EDMP", PAPER_TABLE1["EDMP"])]
    if any(v == "ensemble+rad" for v, _ in runs):  # the baseline under the default (radian) step, where run; read
        # against the default planner (Table 1's question: ours against EDMP's guides), not the model-space `dynamic`
        rows.append(Row("EDMP-style ensemble of guides, step in radians", "ensemble+rad", None, none3, against=DEFAULT))
    xt_steps = _steps(runs, "xt:")
    mpd = {m.group(0): m.groups() for m in (MPD_SINGLE.match(v) for v, _ in runs) if m}
    rows += [Row(f"MPD-style: guidance on x_t from fixed step {s}", f"xt:{s}", None, none3) for s in xt_steps]
    if not any(v.startswith("xt:") for v, _ in runs):  # a "not run" row while no MPD-style run of any kind exists
        rows.append(Row("MPD-style: guidance on x_t from a fixed step", "xt:S", None, none3))
    rows += [Row(f"MPD-style: guidance on x_t from fixed step {s}, step in radians", f"xt:{s}+rad", None, none3)
             for s in _steps(runs, "xt:", "+rad")]
    # ... and at the default's settings (radian step, w = 0.1 / 12), paired with the default planner: our twelve costs
    # on x_t from MPD's start, which separates MPD's one guide from its x_t and fixed start (the row below)
    rows += [Row(f"Sum of costs on x_t from MPD's fixed step {s}, the default's settings (radian step, w = 0.1 / 12)",
                 f"xt:{s}{DEFAULT_SUFFIX}", None, none3, against=DEFAULT) for s in _steps(runs, "xt:", DEFAULT_SUFFIX)]
    # ... and with one guide's cost instead of the sum (MPD's single collision cost; guidance.variant's +guide:I),
    # paired with the default planner where the step is in radians
    for v, (s, i, rest) in sorted(mpd.items(), key=lambda kv: (int(kv[1][0]), int(kv[1][1]), kv[0])):
        settings = "".join(f", {WORDS.get(m.split(':')[0], m)}{m.split(':', 1)[1] if ':' in m else ''}"
                           for m in rest.split("+") if m)
        rows.append(Row(f"MPD-style: one guide's cost (guide {i}) on x_t from fixed step {s}{settings}", v, None, none3,
                        against=DEFAULT if "+rad" in rest else None))
    rows.append(Row("Unguided diffusion", "off", None, none3, against=DEFAULT))  # what the default's guidance adds
    rows.append(Row("CHOMP on our J (joint space, experiments/chomp_baseline.py)", "chomp", "CHOMP", PAPER_TABLE1["CHOMP"]))
    found = sorted({v for v, _ in runs if v.startswith("ompl:")},
                   key=lambda v: (list(OMPL_NAMES).index(v.split(":")[1]) if v.split(":")[1] in OMPL_NAMES else 99, v))
    for planner in OMPL_NAMES:  # keep a "not run" row for each planner the brief names
        if not any(v.split(":")[1] == planner for v in found):
            found.append(f"ompl:{planner}:-")
    for v in found:
        _, planner, budget = v.split(":")
        when = "" if budget == "-" else f", {budget.rstrip('s')} s budget"
        rows.append(Row(f"{OMPL_NAMES.get(planner, planner)} (OMPL{when})", v, None, none3))
    return rows


#: The default planner's variant key (dynamic start, radian step, w = 0.1 / 12); its ablations are "<variant>+rad+w:..."
DEFAULT = "dynamic+rad+w:0.008333"
DEFAULT_SUFFIX = DEFAULT.removeprefix("dynamic")
#: MPD-style variants with one guide's cost: xt:S+guide:I[+modifiers] -> (S, I, "+modifiers")
MPD_SINGLE = re.compile(r"^xt:(\d+)\+guide:(\d+)((?:\+[^+]+)*)$")
#: Words for a variant's modifiers in a row's label ("+rad+w:0.1" -> ", step in radians, w = 0.1")
WORDS = {"rad": "step in radians", "w": "w = "}


def table2_rows(runs: dict) -> list[Row]:
    """Fixed start steps 32/64/128/256 (and any other S found) against the dynamic start: first at the settings of
    sessions 10-11 (step in model space, w = 0.1), then at the default's (radian step, w = 0.1 / 12), each paired
    with the dynamic start of its own settings. The paper's numbers sit beside the first group only."""
    steps = sorted(set(_steps(runs, "fixed:")) | {32, 64, 128, 256})
    rows = [Row(f"fixed start step {s}", f"fixed:{s}", f"Start Step {s}" if str(s) in PAPER_TABLE2_BOTH else None,
                (None, PAPER_TABLE2_BOTH.get(str(s)), None)) for s in steps]
    rows.append(Row("dynamic start (ours)", "dynamic", "Dynamic(Ours)", (None, PAPER_TABLE2_BOTH["Dynamic(Ours)"], None)))
    none3 = (None, None, None)
    steps_d = sorted(set(_steps(runs, "fixed:", DEFAULT_SUFFIX)) | {32, 64, 128, 256})
    rows += [Row(f"fixed start step {s}, the default's settings (radian step, w = 0.1 / 12)", f"fixed:{s}{DEFAULT_SUFFIX}",
                 None, none3, against=DEFAULT) for s in steps_d]
    rows.append(Row("dynamic start, the default's settings (the default planner)", DEFAULT, None, none3,
                    against=DEFAULT))
    return rows


def table3_rows(runs: dict) -> list[Row]:
    """Guidance on the noisy x_t against guidance on the predicted x̂0 (both with the dynamic start)."""
    return [Row("guidance on x_t (dynamic start)", "xt", "Current Trajectory(τ_t)", PAPER_TABLE3["Current Trajectory(τ_t)"]),
            Row("guidance on x_t, gradient taken at x_t clipped to the joint limits (EDMP's sampler)", "xt+xtclip",
                None, (None, None, None)),
            Row("guidance on x̂0 (dynamic start, ours)", "dynamic", "Predicted Trajectory(τ̂_0)",
                PAPER_TABLE3["Predicted Trajectory(τ̂_0)"]),
            # the same question at the default's settings (radian step, w = 0.1 / 12), paired with the default
            Row("guidance on x_t, the default's settings", f"xt{DEFAULT_SUFFIX}", None, (None, None, None),
                against=DEFAULT),
            Row("guidance on x_t clipped to the joint limits, the default's settings", f"xt+xtclip{DEFAULT_SUFFIX}",
                None, (None, None, None), against=DEFAULT),
            Row("guidance on x̂0, the default's settings (the default planner)", DEFAULT, None, (None, None, None),
                against=DEFAULT)]


TABLES = (
    ("table1", "Table 1: success rate (%) by method and test set", "Table 1 (tab:method_comparison)", table1_rows),
    ("table2", "Table 2: guidance start step, fixed vs dynamic (%)",
     "Table 2 (tab:ablation_start_step; the paper reports the Both set only)", table2_rows),
    ("table3", "Table 3: guidance on x_t vs on the predicted x̂0 (%)", "Table 3 (tab:ablation_pred)", table3_rows),
)


def cell(run: Run | None, metric: str) -> str:
    """'94.0% (n=100)'; partial runs say 'n=32 of 100, incomplete'; missing runs 'not run'."""
    if run is None:
        return "not run"
    v = run.values.get(metric)
    head = "n/a" if v is None else f"{v:.1f}%"
    n = f"n={run.n}" if run.complete else f"n={run.n} of {run.total}, incomplete"
    err = "" if not run.errors else f", {run.errors} error{'s' if run.errors > 1 else ''}"
    return f"{head} ({n}{err})"


def paired_with_dynamic(run: Run | None, dyn: Run | None, metric: str) -> dict | None:
    """The run and the dynamic start on exactly the problems both scored (by digest), when both are ours,
    name one model and differ: {n, variant_pct, dynamic_pct, only_variant, only_dynamic, mcnemar_p, against}; else
    None. An ablation run on the first problems of an interleaved set is then read against the same problems."""
    if run is None or dyn is None or run.variant == dyn.variant or run.layout == "ompl" or dyn.layout == "ompl":
        return None
    if not run.model_dir or run.model_dir != dyn.model_dir:
        return None
    ra, rd = (paired_compare.records((ROOT / r.file).parent) for r in (run, dyn))  # ROOT / an absolute path = it
    c = paired_compare.compare(ra, rd, metric.removesuffix("_pct"))
    if not c["n"]:
        return None
    return {"n": c["n"], "variant_pct": c["a_pct"], "dynamic_pct": c["b_pct"], "only_variant": c["only_a"],
            "only_dynamic": c["only_b"], "mcnemar_p": c["mcnemar_p"], "against": dyn.variant}


def _paired_text(p: dict | None) -> str:
    if p is None:
        return ""
    who = "dynamic" if p.get("against", "dynamic") == "dynamic" else f"`{p['against']}`"
    return (f"; on the same {p['n']}: {p['variant_pct']:.1f} vs {who} {p['dynamic_pct']:.1f}% "
            f"(McNemar p {p['mcnemar_p']:.2g})")


def _paper_cell(x) -> str:
    return "-" if x is None else f"{x:.2f}"


def _uniq_over(rs: list[Run]):
    """uniq(field, fn=str) -> the distinct fn(run.field) over rs, sorted and comma-joined."""
    def uniq(field: str, fn=str) -> str:  # a run's own list ("a, b": the cards of its calls) is split first
        return ", ".join(sorted({part for r in rs for part in str(fn(getattr(r, field))).split(", ")}))
    return uniq


def _day_span(rs: list[Run]) -> str:
    """The days the runs were made, as one day or "first to last" (a run's date may be a span itself, or a
    timestamp)."""
    days = sorted({d.strip()[:10] for r in rs for d in str(r.date).split(" to ")})
    return days[0] if len(days) == 1 else f"{days[0]} to {days[-1]}"


def _source_lines(used: list[Run]) -> list[str]:
    """One bullet per result directory: which cells, card, commit(s), date(s), K, model, set files."""
    used = list({r.file: r for r in used}.values())  # a run can fill cells of several rows
    by_root: dict = {}
    for r in used:
        by_root.setdefault((r.root, r.layout == "ompl"), []).append(r)
    out = []
    for (root, _), rs in by_root.items():
        keys = ", ".join(f"{r.variant}/{r.set}" for r in rs)
        uniq = _uniq_over(rs)
        extra = "" if rs[0].layout == "ompl" else f"; K {uniq('k')}; model {uniq('model_dir', lambda m: pathlib.Path(m).name)}"
        out.append(f"- `{root}` ({uniq('layout')}): {keys}. Card {uniq('card')}; commit {uniq('commit')}; "
                   f"date {_day_span(rs)}{extra}; test sets {uniq('set_file')}.")
    for r in used:
        if not r.complete:  # a time-limited run scores part of its set: say which part and which scene types
            mix = ", ".join(f"{k} {v}" for k, v in sorted(r.scene_n.items())) or "unknown"
            how = "an evenly spread sample (interleaved order)" if r.interleaved else "its first problems"
            out.append(f"- {r.variant}/{r.set} is incomplete ({r.n} of {r.total} problems, {how}); "
                       f"scene types scored: {mix}.")
    return out


def build(runs: dict, metric: str) -> dict:
    """Every table as plain data: rows with our cells (value, n, source file...) and the paper's."""
    out = {}
    for name, title, paper_ref, rows_fn in TABLES:
        rows = []
        for row in rows_fn(runs):
            ours = {}
            for s in SETS:
                r = runs.get((row.variant, s))
                ours[s] = None if r is None else {
                    "value_pct": r.values.get(metric), **{m: r.values.get(m) for m in METRICS}, "n": r.n,
                    "total": r.n if r.complete else r.total, "complete": r.complete, "errors": r.errors,
                    "scene_n": r.scene_n, "file": r.file, "card": r.card, "commit": r.commit, "date": r.date, "k": r.k,
                    "cell": cell(r, metric),
                    "paired_with_dynamic": paired_with_dynamic(r, runs.get((row.against, s)), metric)}
            paper = {s: None if row.paper_method is None else row.paper[i] for i, s in enumerate(SETS)}
            rows.append({"method": row.label, "variant": row.variant, "ours": ours,
                         "paper_method": row.paper_method, "paper_pct": paper,
                         "paper_source": None if row.paper_method is None else f"{PAPER_FILE}: {paper_ref}"})
        out[name] = {"title": title, "paper_table": paper_ref, "rows": rows}
    return out


def markdown(tables: dict, runs: dict, metric: str, overridden: list[dict]) -> str:
    """tables.md: the three tables, a source list under each, and the paper rows we have no counterpart for."""
    crit = ("paper's criterion: no environment or self collision under the mesh check" if metric == "success_paper_pct"
            else "M-pi-nets' criterion (collision-free, joint limits, < 1 cm, < 15 deg, target volume); the paper's "
                 "numbers use the collision-only criterion, so the columns differ in definition")
    lines = ["# The paper's Tables 1-3 with our results", "",
             (f"Generated by `experiments/paper_tables.py` from saved result files; nothing typed by hand. Our cells: "
             f"success % ({crit}) with n = problems scored. Our test sets are regenerated M-pi-nets-style sets, and most "
             f"runs use subsets, so n differs from the paper's 1,800 problems per set. \"incomplete\": the run stopped at "
             f"its time limit and scored only the first problems in its order (its scene mix may differ from the set's; "
             f"see tables.json scene_n). \"not run\": no result file. The columns headed \"paper's reported (not ours)\" "
             f"are copied from the paper ({PAPER_FILE}); \"-\": the paper has no number there."), ""]
    for name, _, paper_ref, _ in TABLES:
        t = tables[name]
        lines += [f"## {t['title']}", "",
                  ("| method (ours) | run | global | both | hybrid | paper's reported (not ours): method "
                   "| paper global | paper both | paper hybrid |"),
                  "|---|---|---|---|---|---|---|---|---|"]
        used = []
        for row in t["rows"]:
            cells = []
            for s in SETS:
                r = runs.get((row["variant"], s))
                ours = row["ours"][s]
                cells.append(cell(r, metric) + _paired_text(ours["paired_with_dynamic"] if ours else None))
                if r is not None:
                    used.append(r)
            pm = row["paper_method"] or "-"
            pcells = [_paper_cell(row["paper_pct"][s]) for s in SETS]
            lines.append(f"| {row['method']} | `{row['variant']}` | " + " | ".join(cells) + f" | {pm} | "
                         + " | ".join(pcells) + " |")
        lines += ["", f"Paper's columns: the paper's {paper_ref}."]
        lines += ["Our cells came from:"] + (_source_lines(used) or ["- (no result files for this table)"]) + [""]
        if name == "table1":
            mapped = {r["paper_method"] for r in t["rows"] if r["paper_method"]}
            lines += ["Rows of the paper's Table 1 with no counterpart run here (the paper's numbers, not ours):", "",
                      "| paper's method | paper global | paper both | paper hybrid |", "|---|---|---|---|"]
            lines += [f"| {m} | " + " | ".join(_paper_cell(x) for x in v) + " |"
                      for m, v in PAPER_TABLE1.items() if m not in mapped]
            lines.append("")
    tabled = {(r["variant"], s) for t in tables.values() for r in t["rows"] for s in SETS}
    other = sorted(k for k in runs if k not in tabled)
    if other:
        lines += ["## Other runs found (in no table)", ""]
        lines += [f"- `{v}`/{s}: {cell(runs[(v, s)], metric)}"
                  f"{_paired_text(paired_with_dynamic(runs[(v, s)], runs.get(('dynamic', s)), metric))}, "
                  f"`{runs[(v, s)].file}`" for v, s in other] + [""]
    if overridden:
        lines += ["## Overridden by a later --eval", ""]
        lines += [f"- `{o['variant']}`/{o['set']}: `{o['dropped']}` replaced by `{o['kept']}`" for o in overridden] + [""]
    return "\n".join(lines).rstrip() + "\n"


def main(argv=None) -> int:
    """CLI entry point; returns the exit code (3 on bad input files)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", action="append", required=True, type=pathlib.Path, metavar="DIR",
                    help="evaluation root (repeatable; later ones override earlier ones per variant and set)")
    ap.add_argument("--ompl", action="append", type=pathlib.Path, metavar="DIR",
                    help=f"OMPL baseline result folder (repeatable; default {_show(DEFAULT_OMPL)} if it exists)")
    ap.add_argument("--no-ompl", action="store_true", help="no OMPL rows filled (they read 'not run')")
    ap.add_argument("--legacy-variant", default=None,
                    help="variant of older-layout roots (DIR/<set>/summary.json) whose meta names none (default dynamic)")
    ap.add_argument("--metric", choices=METRICS, default="success_paper_pct")
    ap.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if args.legacy_variant is not None:
        from socdiff_jax.guidance import variant  # the one parser of variant names
        try:
            variant(args.legacy_variant)
        except ValueError as exc:
            ap.error(f"--legacy-variant: {exc}")
    try:
        groups = [load_eval_root(d, args.legacy_variant) for d in args.eval]
        ompl_dirs = [] if args.no_ompl else (args.ompl or ([DEFAULT_OMPL] if DEFAULT_OMPL.is_dir() else []))
        groups = [load_ompl_dir(d) for d in ompl_dirs] + groups
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    runs, overridden = merge(groups)
    tables = build(runs, args.metric)
    from socdiff_jax import provenance  # commit only (git rev-parse, read-only); no jax needed

    doc = {"format": FORMAT, "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "commit": provenance.commit(), "metric": args.metric, "paper_file": PAPER_FILE,
           "inputs": {"eval": [_show(d) for d in args.eval], "ompl": [_show(d) for d in ompl_dirs]},
           "tables": tables, "overridden": overridden,
           "runs": [dataclasses.asdict(r) | {"complete": r.complete} for r in runs.values()],
           "paper": {"table1": {m: dict(zip(SETS, v)) for m, v in PAPER_TABLE1.items()},
                     "table2_both": PAPER_TABLE2_BOTH,
                     "table3": {m: dict(zip(SETS, v)) for m, v in PAPER_TABLE3.items()}}}
    args.out.mkdir(parents=True, exist_ok=True)
    md = markdown(tables, runs, args.metric, overridden)
    (args.out / "tables.md").write_text(md)
    (args.out / "tables.json").write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    print(md)
    print(f"wrote {_show(args.out / 'tables.md')} and {_show(args.out / 'tables.json')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
