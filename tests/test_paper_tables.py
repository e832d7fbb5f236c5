"""experiments/paper_tables.py: cells from fake evaluate() summaries in both layouts, "not run", overrides, bad
input, and the paper's columns checked against the paper's LaTeX rows (so a wrong transcription fails).

The fake summaries are made by socdiff_jax.evaluate.summarize from hand-built per-problem records, so they
have the real file format; the expected percentages are counted by hand from those records.
"""
import gzip
import json
import os
import pathlib
import re

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

REPO = pathlib.Path(__file__).resolve().parents[1]
pt = script_module.load("experiments/paper_tables.py")


def _write_summary(folder: pathlib.Path, set_name: str, variant, outcomes, total=None, scene="tabletop"):
    """summary.json of len(outcomes) problems; outcomes[i] = (success_paper, success_mpinets)."""
    recs = [{"index": i, "scene_type": scene, "problem_type": "neutral_start", "error": None,
             "success_paper": sp, "success_mpinets": sm, "collision_free": sp, "self_collision_free": True}
            for i, (sp, sm) in enumerate(outcomes)]
    meta = {"set": set_name, "k": 4, "model_dir": "/m/tiny", "set_file": f"/t/{set_name}.h5"}
    if variant is not None:
        meta["variant"] = variant
    s = ev.summarize(recs, total=total, meta=meta)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "summary.json").write_text(json.dumps(s))


def _write_records(folder: pathlib.Path, outcomes: dict) -> None:
    """results_0000.jsonl of records {digest: success} (both criteria the same), for the pairing by digest."""
    (folder / "results_0000.jsonl").write_text("".join(
        json.dumps({"format": ev.RESULT_FORMAT, "index": i, "digest": d, "error": None, "success_paper": sp,
                    "success_mpinets": sp}) + "\n"
        for i, (d, sp) in enumerate(outcomes.items())))


def _row(md: str, table: str, method: str) -> list[str]:
    """The cells of the row whose first cell is `method` in the section titled `table`."""
    section = md.split(f"## {table}", 1)[1].split("\n## ", 1)[0]
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == method:
            return cells
    raise AssertionError(f"row {method!r} not in {table!r}")


T1, T2, T3 = "Table 1", "Table 2", "Table 3"
OURS, EDMP = "Ours: dynamic start, guidance on x̂0 (step in model space)", "EDMP-style ensemble of guides"


@pytest.fixture()
def tree(tmp_path):
    """legacy root (dynamic on both, hybrid), new-layout root (fixed:64 and xt on both, global), override root, OMPL."""
    legacy, new, later, ompl = (tmp_path / n for n in ("legacy", "new", "later", "ompl"))
    T, F = True, False
    _write_summary(legacy / "both", "both", "dynamic", [(T, T), (T, F), (T, T), (F, F)])  # 3/4 paper, 2/4 mpinets
    _write_summary(legacy / "hybrid", "hybrid", None, [(T, T), (F, F)], total=5)  # 1/2, stopped at 2 of 5
    _write_summary(new / "fixed:64" / "both", "both", "fixed:64", [(T, T)] * 4 + [(F, F)])  # 4/5
    _write_summary(new / "fixed:64" / "global", "global", "fixed:64", [(F, F), (F, F), (T, T)])  # 1/3
    _write_summary(new / "xt" / "both", "both", "xt", [(T, T)] * 7 + [(F, F)])  # 7/8
    _write_summary(new / "xt" / "global", "global", "xt", [(T, T), (T, T)])  # 2/2
    _write_summary(later / "xt" / "global", "global", "xt", [(T, T), (F, F), (F, F), (F, F)])  # 1/4 overrides 2/2
    ompl.mkdir()
    (ompl / "global_rrtconnect_1s.json").write_text(json.dumps({
        "card": "cpu: test", "commit": "abc1234", "date": "2026-01-01", "set": "data/testsets/v1/global.h5",
        "n": 10, "planner": "rrtconnect", "budget_s": 1.0, "success_paper_pct": 90.0, "success_mpinets_pct": 80.0,
        "rows": [{"status": "ok"}] * 10}))
    (ompl / "both_rrtconnect_1s.json.gz").write_bytes(gzip.compress(json.dumps({  # ompl_baseline.py --gzip
        "card": "cpu: test", "commit": "abc1234", "date": "2026-01-01", "set": "data/testsets/v2/both.h5",
        "n": 20, "planner": "rrtconnect", "budget_s": 1.0, "success_paper_pct": 85.0, "success_mpinets_pct": 80.0,
        "rows": [{"status": "ok"}] * 20}).encode()))
    return legacy, new, later, ompl, tmp_path / "out"


def _run(tree, *extra):
    legacy, new, later, ompl, out = tree
    rc = pt.main(["--eval", str(legacy), "--eval", str(new), "--eval", str(later), "--ompl", str(ompl),
                  "--out", str(out), *extra])
    return rc, (out / "tables.md").read_text() if rc == 0 else "", out


def test_cells_not_run_and_overrides(tree):
    rc, md, out = _run(tree)
    assert rc == 0
    ours = _row(md, T1, OURS)
    # method, run, global, both, hybrid, paper method, paper global, both, hybrid
    assert ours[1:5] == ["`dynamic`", "not run", "75.0% (n=4)", "50.0% (n=2 of 5, incomplete)"]
    assert _row(md, T1, EDMP)[2:5] == ["not run"] * 3
    assert _row(md, T1, "Unguided diffusion")[2:5] == ["not run"] * 3
    assert _row(md, T1, "RRT-Connect (OMPL, 1 s budget)")[2:5] == ["90.0% (n=10)", "85.0% (n=20)", "not run"]
    assert _row(md, T1, "BIT* (OMPL)")[2:5] == ["not run"] * 3  # no BIT* file: row kept, not run
    fixed64 = _row(md, T2, "fixed start step 64")
    assert fixed64[2:5] == ["33.3% (n=3)", "80.0% (n=5)", "not run"]
    assert _row(md, T2, "fixed start step 32")[2:5] == ["not run"] * 3
    assert _row(md, T2, "dynamic start (ours)")[3] == "75.0% (n=4)"
    xt = _row(md, T3, "guidance on x_t (dynamic start)")
    assert xt[2:5] == ["25.0% (n=4)", "87.5% (n=8)", "not run"]  # the later root's 1/4 beat the earlier 2/2
    assert "incomplete (2 of 5 problems, its first problems); scene types scored: tabletop 2" in md
    doc = json.loads((out / "tables.json").read_text())
    assert doc["overridden"] == [{"variant": "xt", "set": "global", "dropped": str((tree[1] / "xt" / "global" / "summary.json").resolve()),
                                  "kept": str((tree[2] / "xt" / "global" / "summary.json").resolve())}]
    row = doc["tables"]["table3"]["rows"][0]["ours"]["global"]
    assert (row["value_pct"], row["success_mpinets_pct"], row["n"]) == (25.0, 25.0, 4)
    assert row["file"].endswith("later/xt/global/summary.json")
    both = doc["tables"]["table1"]["rows"][0]["ours"]["both"]
    assert (both["success_paper_pct"], both["success_mpinets_pct"], both["card"]) == (75.0, 50.0, ev.device_info()["card"])


def test_mpinets_metric(tree):
    rc, md, _ = _run(tree, "--metric", "success_mpinets_pct")
    assert rc == 0
    assert _row(md, T1, OURS)[3] == "50.0% (n=4)"


def test_bad_inputs(tree, tmp_path):
    legacy, out = tree[0], tree[4]
    assert pt.main(["--eval", str(legacy), "--legacy-variant", "off", "--no-ompl", "--out", str(out)]) == 3
    with pytest.raises(SystemExit):  # not a variant name guidance.variant knows
        pt.main(["--eval", str(legacy), "--legacy-variant", "fixd:64", "--no-ompl", "--out", str(out)])
    bad = tmp_path / "bad"
    _write_summary(bad / "off" / "global", "both", "off", [(True, True)])  # meta.set disagrees with the folder
    assert pt.main(["--eval", str(bad), "--no-ompl", "--out", str(out)]) == 3
    assert pt.main(["--eval", str(tmp_path / "nothing_here"), "--no-ompl", "--out", str(out)]) == 3
    empty = tmp_path / "empty"
    empty.mkdir()
    assert pt.main(["--eval", str(empty), "--no-ompl", "--out", str(out)]) == 3


def test_paper_columns_hold_the_papers_numbers(tree):
    rc, md, _ = _run(tree)
    assert rc == 0
    # Read by eye from the paper's LaTeX tables (independent of the module's dicts).
    assert _row(md, T1, OURS)[5:] == ["Ours", "94.22", "96.88", "96.66"]
    assert _row(md, T1, EDMP)[5:] == ["EDMP", "75.93", "85.06", "86.13"]
    assert _row(md, T1, "Unguided diffusion")[5:] == ["-", "-", "-", "-"]
    assert _row(md, T1, "Ours, step in radians, w = 0.1 (the default of sessions 14-17)")[2:] == ["not run"] * 3 + ["-"] * 4
    assert _row(md, T1, "Ours, step in radians, w = 0.1 / 12 (the default since session 18)")[2:] == \
        ["not run"] * 3 + ["-"] * 4
    assert _row(md, T2, "fixed start step 32")[5:] == ["Start Step 32", "-", "90.88", "-"]
    assert _row(md, T2, "fixed start step 256")[5:] == ["Start Step 256", "-", "96.22", "-"]
    assert _row(md, T3, "guidance on x_t (dynamic start)")[6:] == ["89.44", "91.44", "91.94"]
    assert "| Cascaded Diffusion | 85.13 | - | 98.00 |" in md


def _num(s: str):
    s = re.sub(r"\\(textbf|underline)\{([^}]*)\}", r"\2", s).strip()
    return None if s == "-" else float(s)


@pytest.mark.skipif(not pathlib.Path(pt.PAPER_FILE).is_file(), reason="paper text not on this machine")
def test_transcription_matches_paper_latex():
    text = pathlib.Path(pt.PAPER_FILE).read_text()
    t1 = text.split(r"\label{tab:method_comparison}", 1)[1].split(r"\end{tabular}", 1)[0]
    names = {"G.Fabrics": "G.Fabrics", "Storm": "Storm", "CHOMP": "CHOMP", "MPNets": "MPNets", r"M$\pi$Nets": "MπNets",
             "EDMP": "EDMP", "GDP": "GDP", "Cascaded Diffusion": "Cascaded Diffusion", "Ours": "Ours"}
    seen = {}
    for line in t1.splitlines():
        parts = [p.strip() for p in line.rstrip().rstrip("\\").split("&")]
        if len(parts) == 4 and parts[0] in names:
            seen[names[parts[0]]] = tuple(_num(p) for p in parts[1:])
    assert seen == pt.PAPER_TABLE1
    t2 = text.split(r"\label{tab:ablation_start_step}", 1)[1].split(r"\end{tabular}", 1)[0]
    rate = next(ln for ln in t2.splitlines() if "Success Rate" in ln)
    vals = [_num(p) for p in rate.rstrip().rstrip("\\").split("&")[1:]]
    assert vals == list(pt.PAPER_TABLE2_BOTH.values())
    assert list(pt.PAPER_TABLE2_BOTH) == ["32", "64", "128", "256", "Dynamic(Ours)"]
    t3 = text.split(r"\label{tab:ablation_pred}", 1)[1].split(r"\end{tabular}", 1)[0]
    rows = [ln for ln in t3.splitlines() if "Trajectory(" in ln]
    got = [tuple(_num(p) for p in ln.rstrip().rstrip("\\").split("&")[1:]) for ln in rows]
    assert got == list(pt.PAPER_TABLE3.values())
    assert "tau}_t" in rows[0] and "hat{\\tau}_0" in rows[1]  # row order: x_t first, predicted x̂0 second


def test_a_variant_is_read_against_dynamic_on_the_same_problems(tmp_path):
    """fixed:64 scored 3 problems, dynamic 5 (the same model); the cell adds both on the 3 shared digests.
    A variant in no table (dynamic+clip) is listed under 'Other runs' with the same pairing."""
    T, F = True, False
    root = tmp_path / "ev"
    _write_summary(root / "dynamic" / "both", "both", "dynamic", [(T, T)] * 4 + [(F, F)])
    _write_summary(root / "fixed:64" / "both", "both", "fixed:64", [(F, F), (T, T), (F, F)])
    _write_summary(root / "dynamic+clip" / "both", "both", "dynamic+clip", [(T, T), (T, T)])
    dyn = {f"d{i}": sp for i, sp in enumerate([T, T, F, T, T])}  # d2 fails under dynamic
    fix = {"d0": F, "d1": T, "d2": F}
    clip = {"d1": T, "d2": T}
    for v, recs in (("dynamic", dyn), ("fixed:64", fix), ("dynamic+clip", clip)):
        _write_records(root / v / "both", recs)
    out = tmp_path / "out"
    assert pt.main(["--eval", str(root), "--no-ompl", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    both = _row(md, T2, "fixed start step 64")[3]
    assert both.startswith("33.3% (n=3)") and "on the same 3: 33.3 vs dynamic 66.7%" in both
    assert "on the same" not in _row(md, T2, "dynamic start (ours)")[3]
    p = json.loads((out / "tables.json").read_text())["tables"]["table2"]["rows"]
    pw = [r for r in p if r["variant"] == "fixed:64"][0]["ours"]["both"]["paired_with_dynamic"]
    assert pw["n"] == 3 and pw["only_variant"] == 0 and pw["only_dynamic"] == 1
    other = md.split("## Other runs found (in no table)", 1)[1]
    assert "`dynamic+clip`/both: 100.0% (n=2); on the same 2: 100.0 vs dynamic 50.0%" in other


def test_the_defaults_ablations_are_read_against_the_default(tmp_path):
    """Table 2's rows at the default's settings (fixed:S+rad+w:0.008333) pair with the default's dynamic start
    (its folder is named dynamic+rad~w=0.008333), not with `dynamic` of the model-space step; Table 3 likewise."""
    T, F = True, False
    root = tmp_path / "ev"
    folders = {"dynamic": {"d0": F, "d1": F, "d2": F},  # the model-space reading: fails all three
               "dynamic+rad~w=0.008333": {"d0": T, "d1": T, "d2": F},
               "fixed:128+rad+w:0.008333": {"d0": T, "d1": F, "d2": F},
               "xt+rad+w:0.008333": {"d0": F, "d1": F, "d2": T},
               "ensemble+rad": {"d0": T, "d1": T, "d2": T},  # Table 1's baselines: against the default too
               "off": {"d0": F, "d1": T, "d2": F}}
    for v, recs in folders.items():
        _write_summary(root / v / "both", "both", v, [(sp, sp) for sp in recs.values()])
        _write_records(root / v / "both", recs)
    out = tmp_path / "out"
    assert pt.main(["--eval", str(root), "--no-ompl", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    cell = _row(md, T2, "fixed start step 128, the default's settings (radian step, w = 0.1 / 12)")[3]
    assert "on the same 3: 33.3 vs `dynamic+rad+w:0.008333` 66.7%" in cell
    assert _row(md, T2, "fixed start step 32, the default's settings (radian step, w = 0.1 / 12)")[3] == "not run"
    assert _row(md, T2, "dynamic start, the default's settings (the default planner)")[3] == "66.7% (n=3)"
    assert "vs `dynamic+rad+w:0.008333` 66.7%" in _row(md, T3, "guidance on x_t, the default's settings")[3]
    assert "on the same 3: 100.0 vs `dynamic+rad+w:0.008333` 66.7%" in _row(
        md, T1, "EDMP-style ensemble of guides, step in radians")[3]
    assert "on the same 3: 33.3 vs `dynamic+rad+w:0.008333` 66.7%" in _row(md, T1, "Unguided diffusion")[3]
    p = json.loads((out / "tables.json").read_text())["tables"]["table2"]["rows"]
    pw = next(r for r in p if r["variant"] == "fixed:128+rad+w:0.008333")["ours"]["both"]["paired_with_dynamic"]
    assert pw["against"] == "dynamic+rad+w:0.008333" and pw["only_variant"] == 0 and pw["only_dynamic"] == 1


def test_radian_step_baselines_get_their_own_rows_when_run(tree):
    """ensemble+rad and xt:S+rad (the baselines under the default step) appear as rows only where a run exists."""
    rc, md, _ = _run(tree)
    assert rc == 0
    assert "step in radians" not in _row(md, T1, EDMP)[0]
    with pytest.raises(AssertionError):
        _row(md, T1, "EDMP-style ensemble of guides, step in radians")
    new = tree[1]
    T, F = True, False
    _write_summary(new / "ensemble+rad" / "both", "both", "ensemble+rad", [(T, T), (F, F), (T, T)])  # 2/3
    _write_summary(new / "xt:64+rad" / "both", "both", "xt:64+rad", [(T, T), (F, F), (F, F), (F, F)])  # 1/4
    rc, md, _ = _run(tree)
    assert rc == 0
    assert _row(md, T1, "EDMP-style ensemble of guides, step in radians")[1:5] == [
        "`ensemble+rad`", "not run", "66.7% (n=3)", "not run"]
    assert _row(md, T1, "MPD-style: guidance on x_t from fixed step 64, step in radians")[1:5] == [
        "`xt:64+rad`", "not run", "25.0% (n=4)", "not run"]
    assert _row(md, T1, EDMP)[2:5] == ["not run"] * 3  # the model-space row stays, unrun


def test_mpd_rows_at_the_default_settings_appear_when_run_and_pair_with_the_default(tree):
    """xt:S+rad+w:0.008333 (eval_sets.py's xt:S+rad~w=0.008333) gets its own Table 1 row, paired with the default
    planner on the same problems; no such row without a run."""
    rc, md, _ = _run(tree)
    assert rc == 0 and "MPD-style: guidance on x_t from fixed step 64, the default's" not in md
    assert _row(md, T1, "MPD-style: guidance on x_t from a fixed step")[1:5] == ["`xt:S`"] + ["not run"] * 3
    T, F = True, False
    _write_summary(tree[1] / "xt:64+rad~w=0.008333" / "both", "both", "xt:64+rad~w=0.008333", [(T, T), (F, F), (T, T)])
    _write_summary(tree[1] / "dynamic+rad~w=0.008333" / "both", "both", "dynamic+rad~w=0.008333", [(T, T), (T, T), (F, F)])
    _write_records(tree[1] / "xt:64+rad~w=0.008333" / "both", {"a": T, "b": F, "c": T})
    _write_records(tree[1] / "dynamic+rad~w=0.008333" / "both", {"a": T, "b": T, "c": F})
    rc, md, _ = _run(tree)
    assert rc == 0
    row = _row(md, T1, "Sum of costs on x_t from MPD's fixed step 64, the default's settings (radian step, w = 0.1 / 12)")
    assert row[1:3] == ["`xt:64+rad+w:0.008333`", "not run"] and row[3].startswith("66.7% (n=3)")
    assert "on the same 3: 66.7 vs `dynamic+rad+w:0.008333` 66.7%" in row[3]
    with pytest.raises(AssertionError):  # not also read as a "+rad" row
        _row(md, T1, "MPD-style: guidance on x_t from fixed step 64, step in radians")

    # one guide's cost instead of the sum (guidance.variant's +guide:I): a row of its own, named by its settings
    _write_summary(tree[1] / "xt:64+guide:1+rad~w=0.1" / "both", "both", "xt:64+guide:1+rad~w=0.1", [(F, F), (F, F), (T, T)])
    _write_records(tree[1] / "xt:64+guide:1+rad~w=0.1" / "both", {"a": F, "b": F, "c": T})
    rc, md, _ = _run(tree)
    assert rc == 0
    row = _row(md, T1, "MPD-style: one guide's cost (guide 1) on x_t from fixed step 64, step in radians, w = 0.1")
    assert row[1] == "`xt:64+guide:1+rad+w:0.1`" and "on the same 3: 33.3 vs `dynamic+rad+w:0.008333` 66.7%" in row[3]
    other = md.split("## Other runs found")[1] if "## Other runs found" in md else ""
    assert "xt:64+guide:1" not in other  # in a table, not among the other runs
    with pytest.raises(AssertionError):  # the "not run" placeholder goes once an MPD-style row has a run
        _row(md, T1, "MPD-style: guidance on x_t from a fixed step")


def test_a_device_folder_of_a_guidance_field_is_the_row_of_its_variant_name(tree, tmp_path):
    """eval_sets.py names a folder "dynamic+rad~w=0.008333" (meta.variant the same); the table reads it as
    guidance.variant's "dynamic+rad+w:0.008333", the default planner's row, not as an unknown variant."""
    root = tmp_path / "s18"
    _write_summary(root / "dynamic+rad~w=0.008333" / "both", "both", "dynamic+rad~w=0.008333", [(True, True)] * 3)
    _write_summary(root / "dynamic+rad" / "both", "both", "dynamic+rad", [(True, True), (False, False)])
    out = tmp_path / "o"
    assert pt.main(["--eval", str(tree[0]), "--eval", str(root), "--no-ompl", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    assert _row(md, T1, "Ours, step in radians, w = 0.1 / 12 (the default since session 18)")[3] == "100.0% (n=3)"
    assert _row(md, T1, "Ours, step in radians, w = 0.1 (the default of sessions 14-17)")[3] == "50.0% (n=2)"
    assert pt.canonical_variant("xt:64+rad~w=0.02") == "xt:64+rad+w:0.02"
    from socdiff_jax import guidance

    assert pt.PAPER_W == guidance.PAPER_W
    # a CLI folder of "--variant dynamic+rad --w 0.008333" names the same row once its folder says the scale
    cli_root = tmp_path / "cli"
    _write_summary(cli_root / "dynamic+rad+w:0.008333" / "both", "both", "dynamic+rad", [(True, True)] * 2)
    s = json.loads((cli_root / "dynamic+rad+w:0.008333" / "both" / "summary.json").read_text())
    s["meta"]["w"] = 0.008333
    (cli_root / "dynamic+rad+w:0.008333" / "both" / "summary.json").write_text(json.dumps(s))
    assert pt.main(["--eval", str(cli_root), "--no-ompl", "--out", str(out)]) == 0
    md = (out / "tables.md").read_text()
    assert _row(md, T1, "Ours, step in radians, w = 0.1 / 12 (the default since session 18)")[3] == "100.0% (n=2)"
    s["meta"]["w"] = 0.1  # the folder's name and its meta disagree: refused
    (cli_root / "dynamic+rad+w:0.008333" / "both" / "summary.json").write_text(json.dumps(s))
    assert pt.main(["--eval", str(cli_root), "--no-ompl", "--out", str(out)]) == 3
    assert pt.canonical_variant("dynamic+rad") == "dynamic+rad"


def test_a_resumed_folders_source_line_names_every_calls_card(tree):
    # fixed:64/both was planned over two calls on two cards and two days (its run.json's calls): the source line
    # names both cards and commits and the days' range, not only the last call's (the summary's own)
    new = tree[1]
    calls = [{"date": "2026-12-24T00:45:54+00:00", "card": "NVIDIA H200", "commit": "aaa1111"},
             {"date": "2026-12-24T09:00:00+00:00", "card": "NVIDIA H200", "commit": "aaa1111"},
             {"date": "2026-12-25T01:49:47+00:00", "card": "NVIDIA H100 80GB HBM3", "commit": "bbb2222"}]
    (new / "fixed:64" / "both" / "run.json").write_text(json.dumps({"format": "socdiff.evaluation_run/1",
                                                                   "calls": calls}))
    rc, md, out = _run(tree)
    assert rc == 0
    line = next(ln for ln in md.splitlines() if ln.startswith(f"- `{pt._show(new)}`") and "fixed:64/both" in ln)
    assert f"Card NVIDIA H100 80GB HBM3, NVIDIA H200, {ev.device_info()['card']};" in line  # with global's card
    assert "aaa1111" in line and "bbb2222" in line and "2026-12-24 to 2026-12-25" in line
    cell = json.loads((out / "tables.json").read_text())["tables"]["table2"]
    row = next(r for r in cell["rows"] if (r["ours"].get("both") or {}).get("file", "").endswith("fixed:64/both/summary.json"))
    assert row["ours"]["both"]["card"] == "NVIDIA H200, NVIDIA H100 80GB HBM3"  # call order
    # a folder without run.json keeps its summary's card (the fixture's other folders)
    assert "Card " + ev.device_info()["card"] in md
