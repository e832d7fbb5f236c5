"""experiments/obb_overlap_figure.py: equal-count bins of the start overlap, paired success in each."""
import json

import pytest
import script_module

fig = script_module.load("experiments/obb_overlap_figure.py")


def test_bins_have_equal_counts_by_rank_and_cover_every_problem():
    vals = [31.0, 10.5, 100.0, 12.0, 11.0, 15.0, 18.0, 30.0, 12.5]
    pairs = [(v, i % 2 == 0, i % 3 == 0) for i, v in enumerate(vals)]
    bins = fig.binned(pairs, 4)
    assert [b["n"] for b in bins] == [2, 2, 2, 3]
    assert [b["litres"] for b in bins] == [[10.5, 11.0], [12.0, 12.5], [15.0, 18.0], [30.0, 100.0]]
    assert sum(b["frames"] for b in bins) == sum(p[1] for p in pairs)
    with pytest.raises(ValueError):
        fig.binned(pairs[:2], 3)


def test_summary_counts_discordant_pairs():
    s = fig.summary([(1, True, False), (2, True, True), (3, False, True), (4, True, False)])
    assert (s["n"], s["frames"], s["world"], s["only_frames"], s["only_world"]) == (4, 3, 2, 2, 1)
    assert s["mcnemar_p"] == pytest.approx(1.0)
    assert s["frames_ci"][0] < 75.0 < s["frames_ci"][1]  # in percent, around 3 of 4


def _write_runs(root, manifest_rows, solved, **manifest_fields):
    """root/m.json (one Global set of (digest, world litres) rows) and root/<name>/global/ records of each
    {name: {digest: solved}}."""
    from socdiff_jax import evaluate as ev

    manifest = {**manifest_fields, "sets": {"global": {"rows": [{"digest": d, "world_litres": w}
                                                                for d, w in manifest_rows]}}}
    (root / "m.json").write_text(json.dumps(manifest))
    for name, rows in solved.items():
        folder = root / name / "global"
        folder.mkdir(parents=True)
        (folder / "results_0000.jsonl").write_text("".join(
            json.dumps({"format": ev.RESULT_FORMAT, "index": i, "digest": d, "error": None, "success_paper": ok}) + "\n"
            for i, (d, ok) in enumerate(rows.items())))


def test_main_pairs_by_digest_over_the_manifest(tmp_path):
    _write_runs(tmp_path, (("a", 11.0), ("b", 12.0), ("c", 40.0), ("d", 50.0)),
                {"frames": {"a": True, "b": True, "c": True}, "world": {"a": True, "b": False, "c": False, "d": True}})
    out = tmp_path / "out"
    assert fig.main(["--manifest", str(tmp_path / "m.json"), "--frames", str(tmp_path / "frames"), "--world",
                     str(tmp_path / "world"), "--sets", "global", "--bins", "2", "--out", str(out)]) == 0
    r = json.loads((out / "obb_overlap.json").read_text())
    assert r["all"]["n"] == 3 and r["all"]["only_frames"] == 2 and r["all"]["only_world"] == 0  # d: frames lacks it
    assert (out / "obb_overlap.png").stat().st_size > 1000 and "| all | 3 |" in (out / "obb_overlap.md").read_text()
    with pytest.raises(SystemExit):
        fig.main(["--manifest", str(tmp_path / "m.json"), "--frames", str(tmp_path / "frames"), "--world",
                  str(tmp_path / "world"), "--sets", "both", "--out", str(out)])


def test_rest_pairs_the_problems_outside_the_manifest(tmp_path):
    """--rest: the problems both folders scored that the manifest does not list form one more group (whole-set
    folders), counted apart from the bins and from "all" (the manifest's problems)."""
    _write_runs(tmp_path, (("a", 11.0), ("b", 40.0)),
                {"frames": {"a": True, "b": True, "x": True, "y": True, "z": False},
                 "world": {"a": False, "b": True, "x": True, "y": False, "z": False, "w": True}}, above_litres=10.0)
    out = tmp_path / "out"
    args = ["--manifest", str(tmp_path / "m.json"), "--frames", str(tmp_path / "frames"), "--world",
            str(tmp_path / "world"), "--sets", "global", "--bins", "2", "--out", str(out)]
    assert fig.main(args + ["--rest"]) == 0
    r = json.loads((out / "obb_overlap.json").read_text())
    assert (r["all"]["n"], r["all"]["only_frames"]) == (2, 1)
    rest = r["rest"]  # x, y, z (w: frames lacks it)
    assert (rest["n"], rest["frames"], rest["world"], rest["only_frames"], rest["only_world"]) == (3, 2, 1, 1, 0)
    md = (out / "obb_overlap.md").read_text()
    assert "| <= 10 (the rest) | 3 | 66.7 | 33.3 | 1 | 0 |" in md and "| all over 10 | 2 |" in md
    assert fig.main(args) == 0 and "rest" not in json.loads((out / "obb_overlap.json").read_text())
