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
