"""experiments/land_results.py: a call's folders replace the committed ones only when nothing is lost."""
import json
import pathlib

import pytest
import script_module  # tests/script_module.py

from socdiff_jax import evaluate as ev

lr = script_module.load("experiments/land_results.py")


def _folder(path: pathlib.Path, solved: dict, lock: bool = False) -> pathlib.Path:
    """An evaluation folder of one set: {digest: solved} as evaluate's records, one chunk file each, and run.json."""
    path.mkdir(parents=True)
    for i, (d, s) in enumerate(solved.items()):
        rec = {"format": ev.RESULT_FORMAT, "index": i, "chunk": i, "digest": d, "error": None, "success_paper": s,
               "success_mpinets": s, "scene_type": "tabletop"}
        (path / f"results_{i:04d}.jsonl").write_text(json.dumps(rec) + "\n")
    (path / "run.json").write_text(json.dumps({"format": "socdiff.evaluation_run/1", "chunk": 1, "meta": {}}))
    if lock:
        (path / ".run.lock").write_text("")
    return path


def test_slug_names_a_pairing_folder():
    assert lr.slug("fixed:32+rad+w:0.008333") == "fixed32_rad_w0.008333"
    assert lr.slug("xt+xtclip+rad~w=0.1") == "xt_xtclip_rad_w_0.1"


def test_lands_packs_and_pairs(tmp_path):
    ret = tmp_path / "ret"
    _folder(ret / "fixed:32" / "both", {"a": True, "b": False, "c": True}, lock=True)
    _folder(ret / "ens" / "global", {"x": True, "y": True})
    into, other = tmp_path / "into", tmp_path / "other"
    _folder(into / "fixed:32" / "both", {"a": True, "b": False})  # the seed: its two problems are in the return
    ref = tmp_path / "ref"
    _folder(ref / "both", {"a": False, "b": False, "c": True})
    _folder(ref / "global", {"x": True, "y": False})
    assert lr.main([str(ret), "--into", str(into), "--to", f"ens/global={other}", "--pair-with", str(ref),
                    "--label", "(test)"]) == 0
    landed = into / "fixed:32" / "both"
    assert not (landed / ".run.lock").exists()
    assert (landed / ev.PACKED_NAME).is_file() and not list(landed.glob("results_0*.jsonl"))  # packed
    assert {r["digest"] for r in ev.read_results(landed)} == {"a", "b", "c"}
    assert {r["digest"] for r in ev.read_results(other / "ens" / "global")} == {"x", "y"}
    assert not (into / "ens").exists()
    paired = json.loads((into / "paired_fixed32_vs_default" / "paired.json").read_text())
    assert "both" in json.dumps(paired) and (other / "paired_ens_vs_default" / "paired.md").is_file()
    # fixed:32 solved a alone against the reference: one discordant pair its way
    assert "| paper | all | 3 | 66.7 | 33.3 | 1 | 0 |" in (into / "paired_fixed32_vs_default" / "paired.md").read_text()


def test_refuses_to_lose_records_and_lands_nothing(tmp_path):
    ret = tmp_path / "ret"
    _folder(ret / "a" / "both", {"p": True})
    _folder(ret / "b" / "both", {"q": True, "r": True})
    into = tmp_path / "into"
    _folder(into / "b" / "both", {"q": True, "s": False})  # s would be lost: the call did not continue this one
    with pytest.raises(SystemExit, match="1 scored problems are not in"):
        lr.main([str(ret), "--into", str(into)])
    assert not (into / "a").exists()  # checked before anything landed
    assert {r["digest"] for r in ev.read_results(into / "b" / "both")} == {"q", "s"}
    assert lr.main([str(ret), "--into", str(into), "--force"]) == 0
    assert {r["digest"] for r in ev.read_results(into / "b" / "both")} == {"q", "r"}


def test_bad_arguments_are_named(tmp_path):
    ret = tmp_path / "ret"
    _folder(ret / "a" / "both", {"p": True})
    with pytest.raises(SystemExit):
        lr.main([str(ret), "--into", str(tmp_path / "i"), "--to", "a=x"])  # not VARIANT/SET=FOLDER
    with pytest.raises(SystemExit):
        lr.main([str(ret), "--into", str(tmp_path / "i"), "--to", f"zz/both={tmp_path}"])  # not returned
    with pytest.raises(SystemExit, match="no <variant>/<set>/run.json"):
        lr.main([str(tmp_path / "empty"), "--into", str(tmp_path / "i")])


def test_a_variant_holding_an_equals_sign_lands_where_to_says(tmp_path):
    ret = tmp_path / "ret"
    _folder(ret / "dyn~w=0.1" / "global", {"x": True})
    into, other = tmp_path / "into", tmp_path / "o=ther"
    assert lr.main([str(ret), "--into", str(into), "--to", f"dyn~w=0.1/global={other}"]) == 0
    assert {r["digest"] for r in ev.read_results(other / "dyn~w=0.1" / "global")} == {"x"}
    assert not (into / "dyn~w=0.1").exists()


def test_pairing_covers_the_sets_landed_before(tmp_path):
    ret = tmp_path / "ret"
    _folder(ret / "v" / "global", {"g1": True})
    into = tmp_path / "into"
    _folder(into / "v" / "both", {"b1": False})  # landed by an earlier call
    ref = tmp_path / "ref"
    _folder(ref / "both", {"b1": True})
    _folder(ref / "global", {"g1": False})
    assert lr.main([str(ret), "--into", str(into), "--pair-with", str(ref)]) == 0
    md = (into / "paired_v_vs_default" / "paired.md").read_text()
    assert "## both" in md and "## global" in md
