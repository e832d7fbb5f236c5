"""experiments/report.py: which folder of an evaluation the Results section headlines."""
import script_module  # tests/script_module.py

report = script_module.load("experiments/report.py")


def test_report_headlines_the_default_variant_folder(tmp_path):
    for name in ("dynamic", "dynamic+rad~w=0.008333"):
        (tmp_path / "a" / name / "both").mkdir(parents=True)
    (tmp_path / "b" / "dynamic").mkdir(parents=True)
    (tmp_path / "c" / "both").mkdir(parents=True)
    run, what = report.eval_run(tmp_path / "a")
    assert run.name == "dynamic+rad~w=0.008333" and "w = 0.1 / 12" in what
    assert report.eval_run(tmp_path / "b")[0].name == "dynamic"
    assert report.eval_run(tmp_path / "c")[0] == tmp_path / "c"


def test_glance_takes_the_newest_default_folder(tmp_path, monkeypatch):
    import json

    def summary(folder, s, done, pct, date):
        (folder / s).mkdir(parents=True)
        (folder / s / "summary.json").write_text(json.dumps({
            "date": date, "card": "NVIDIA H200", "problems_done": done, "problems_total": 1800,
            "overall": {"success_paper_pct": pct, "success_mpinets_pct": pct - 1}}))

    res = tmp_path / "experiments" / "results"
    summary(res / "eval_old" / "dynamic+rad~w=0.008333", "both", 100, 50.0, "2026-12-01")
    summary(res / "eval_new" / "dynamic+rad~w=0.008333", "both", 1387, 97.2, "2026-12-23")
    summary(res / "eval_newest_literal" / "dynamic", "both", 10, 10.0, "2026-12-24")  # not the default: ignored
    monkeypatch.setattr(report, "RES", res)
    monkeypatch.setattr(report, "ROOT", tmp_path)
    text = "\n".join(report.glance_section())
    assert "| both | 1,387 of 1,800 | 97.2% | 96.2% | 96.88 |" in text
    assert "eval_new/dynamic+rad~w=0.008333" in text and "eval_old" not in text
    body = report._replace_block("a GLANCE_PLACEHOLDER b", report.GLANCE_START, report.GLANCE_END, "x\n",
                                 "GLANCE_PLACEHOLDER")
    assert report._replace_block(body, report.GLANCE_START, report.GLANCE_END, "y\n", "GLANCE_PLACEHOLDER") == \
        f"a {report.GLANCE_START}\ny\n{report.GLANCE_END} b"


def test_agreement_section_shows_each_record_agreement_table(tmp_path, monkeypatch):
    import json

    res = tmp_path / "experiments" / "results"
    for sub in ("one", "two/pair"):
        d = res / sub
        d.mkdir(parents=True)
        (d / "agreement.json").write_text(json.dumps({"commit": "abc1234", "a": f"A-{sub}", "b": "B"}))
        (d / "agreement.md").write_text(f"# title\n\ntext\n\n| set | n |\n|---|---|\n| all | {len(sub)} |\n")
    monkeypatch.setattr(report, "RES", res)
    monkeypatch.setattr(report, "ROOT", tmp_path)
    text = "\n".join(report.agreement_section())
    assert "`experiments/results/one` (commit abc1234" in text and "`experiments/results/two/pair`" in text
    assert "| all | 3 |" in text and "| all | 8 |" in text and "A = `A-two/pair`" in text and "# title" not in text


def test_retry_section_shows_each_retry_folders_figure_and_summary(tmp_path, monkeypatch):
    import json

    d = tmp_path / "retry_x"
    d.mkdir()
    (d / "retry.json").write_text(json.dumps({"ref": "REF", "commit": "abc1234"}))
    (d / "retry.png").write_bytes(b"png")
    (d / "retry.md").write_text("# t\n\nintro\n\n## All problems\n\n| set | retry |\n|---|---|\n| both | w |\n\nafter\n")
    (tmp_path / "retry_nofigure").mkdir()
    monkeypatch.setattr(report, "RES", tmp_path)
    monkeypatch.setattr(report, "ROOT", tmp_path)
    out = report.retry_section()
    assert out[0] == "### A second try where the planner failed (`retry_x`, `experiments/retry_success.py`, commit abc1234)"
    assert "![retry](retry_x/retry.png)" in out and out[-4:] == ["| set | retry |", "|---|---|", "| both | w |", ""]


def test_readme_shows_the_newest_evaluation_in_full_and_the_rest_a_row_each(tmp_path, monkeypatch):
    import json

    def summary(folder, date, pct, set_file):
        (folder / "both").mkdir(parents=True)
        o = {"n": 40, "success_paper_pct": pct, "success_mpinets_pct": pct - 1, "env_collision_pct": 1.0,
             "self_collision_pct": 0.0, "start_step": {"mean": 230.0}, "plan_time_s": {"mean": 1.5}}
        (folder / "both" / "summary.json").write_text(json.dumps({
            "date": date, "card": "NVIDIA H100", "commit": "abc1234", "chunk": 8, "problems_total": 1800,
            "meta": {"k": 500, "set_file": set_file, "model_dir": "/tmp/ship_pool"}, "overall": o,
            "by_scene_type": {"cubby": {"n": 40, "success_paper_pct": pct, "success_mpinets_pct": pct - 1}}}))

    res = tmp_path / "experiments" / "results"
    summary(res / "eval_new" / "dynamic+rad~w=0.008333", "2026-12-23T10:00:00", 97.5, "/x/data/testsets/v2/both.h5")
    summary(res / "eval_old", "2026-12-13T09:00:00", 90.0, "/tmp/ts/both.h5")
    monkeypatch.setattr(report, "RES", res)
    monkeypatch.setattr(report, "ROOT", tmp_path)
    whole = "\n".join(report.eval_section())
    assert "### Success on our test sets (eval_new/dynamic+rad~w=0.008333)" in whole
    assert "### Success on our test sets (eval_old)" in whole and "Earlier evaluations" not in whole
    short = "\n".join(report.eval_section(full=1))
    assert "### Success on our test sets (eval_new/dynamic+rad~w=0.008333)" in short and "| both | 40 | 97.5 |" in short
    assert "### Success on our test sets (eval_old)" not in short and "### Earlier evaluations" in short
    assert ("| `eval_old` | NVIDIA H100 | 2026-12-13 | pilot | 500 | dynamic start, guidance on the predicted "
            "trajectory | both 40: 90.0% |") in short


def test_tables_section_shows_the_table1_figure_where_drawn(tmp_path, monkeypatch):
    res = tmp_path / "experiments" / "results"
    (res / "tables_v2").mkdir(parents=True)
    (res / "tables_v2" / "tables.md").write_text("## Table 1: t\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n## Table 2: u\n")
    (res / "tables").mkdir()
    (res / "tables" / "tables.md").write_text("## Table 1: old\n\n| a |\n|---|\n| 0 |\n")
    monkeypatch.setattr(report, "RES", res)
    monkeypatch.setattr(report, "ROOT", tmp_path)
    assert not any("table1.png" in line for line in report.tables_section())
    (res / "table1_v2").mkdir()
    (res / "table1_v2" / "table1.png").write_bytes(b"png")
    lines = report.tables_section()
    fig = lines.index("![Table 1, our success per v2 test set](experiments/results/table1_v2/table1.png)")
    assert lines.index("| 1 | 2 |") < fig < lines.index(next(x for x in lines if x.startswith("Its Table 2")))
