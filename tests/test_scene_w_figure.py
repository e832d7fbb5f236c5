"""experiments/scene_w_figure.py: each run paired with the reference per scene type, checked against hand counts."""
import json
import pathlib

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

sw = script_module.load("experiments/scene_w_figure.py")


def _folder(root: pathlib.Path, solved: dict) -> pathlib.Path:
    """An evaluation folder of Both: {digest: (scene_type, solved)} as evaluate's records."""
    (root / "both").mkdir(parents=True)
    lines = [json.dumps({"format": ev.RESULT_FORMAT, "index": i, "digest": d, "error": None, "scene_type": sc,
                         "success_paper": s, "success_mpinets": s})
             for i, (d, (sc, s)) in enumerate(solved.items())]
    (root / "both" / "results_0000.jsonl").write_text("\n".join(lines) + "\n")
    return root


def test_runs_are_paired_with_the_reference_per_scene_on_their_own_common_problems(tmp_path):
    ref = _folder(tmp_path / "ref", {"a": ("cubby", True), "b": ("cubby", True), "c": ("dresser", False),
                                     "d": ("dresser", True), "e": ("dresser", False)})
    # the short chain scored a-d (not e): loses cubby b, wins dresser c
    short = _folder(tmp_path / "short", {"a": ("cubby", True), "b": ("cubby", False), "c": ("dresser", True),
                                         "d": ("dresser", True), "z": ("cubby", True)})
    off = _folder(tmp_path / "off", {k: ("cubby", False) for k in "abcde"})  # its own scene labels are ignored
    out = tmp_path / "out"
    assert sw.main(["--ref", "default", str(ref), "--point", "32 steps", "0.125", str(short),
                    "--point", "unguided", "0", str(off), "--out", str(out)]) == 0
    doc = json.loads((out / "scene_w.json").read_text())
    assert doc["command"].startswith("python experiments/scene_w_figure.py --ref default ")
    unguided, chain = doc["points"]  # sorted by ratio
    assert (unguided["ratio"], chain["ratio"]) == (0.0, 0.125)
    c = chain["by_scene"]
    assert (c["all"]["n"], c["cubby"]["n"], c["dresser"]["n"]) == (4, 2, 2)  # z and e are not common
    assert (c["cubby"]["only_point"], c["cubby"]["only_ref"], c["cubby"]["diff_pp"]) == (0, 1, -50.0)
    assert (c["dresser"]["point_pct"], c["dresser"]["ref_pct"], c["dresser"]["diff_pp"]) == (100.0, 50.0, 50.0)
    assert c["all"]["diff_pp"] == 0.0 and c["all"]["mcnemar_p"] == 1.0
    u = unguided["by_scene"]
    assert u["dresser"]["n"] == 3 and u["all"]["only_ref"] == 3 and u["all"]["diff_pp"] == -60.0  # scene: the ref's
    lo, hi = u["all"]["diff_ci95_pp"]
    assert lo < -60.0 < hi
    md = (out / "scene_w.md").read_text()
    assert "| 32 steps | 0.125 | 75.0 vs 75.0 (+0.0; 1 / 1, p 1; n 4) |" in md
    assert (out / "scene_w.png").stat().st_size > 0


def test_bad_input_is_refused_with_a_message(tmp_path, capsys):
    ref = _folder(tmp_path / "ref", {"a": ("cubby", True)})
    other = _folder(tmp_path / "other", {"b": ("cubby", True)})
    assert sw.main(["--ref", "r", str(ref), "--point", "x", "1", str(other), "--out", str(tmp_path / "o")]) == 2
    assert "no problem in common" in capsys.readouterr().err
    assert sw.main(["--ref", "r", str(ref), "--point", "x", "1", str(tmp_path / "missing"),
                    "--out", str(tmp_path / "o")]) == 2
    for bad in ("-1", "nan", "x"):
        with pytest.raises(SystemExit):
            sw.main(["--ref", "r", str(ref), "--point", "x", bad, str(ref), "--out", str(tmp_path / "o")])
