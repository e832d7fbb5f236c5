"""experiments/respaced_start_steps.py: start steps of a respaced chain as model timesteps, paired with the
256-step chain, checked against diffusion.respace and counts done by hand."""
import json
import pathlib

import numpy as np
import pytest
import script_module  # tests/script_module.py

from socdiff_jax import diffusion
from socdiff_jax import evaluate as ev

rs = script_module.load("experiments/respaced_start_steps.py")


@pytest.mark.parametrize("S", [2, 16, 32, 64, 255, 256])
def test_chain_taus_are_the_respaced_chains_timesteps(S):
    cfg = diffusion.DiffusionConfig(T=256)
    _, tau = diffusion.respace(cfg, S)
    np.testing.assert_array_equal(rs.chain_taus(256, S), tau)
    assert rs.model_step(0, tau) == 0 and rs.model_step(S, tau) == 256 and rs.model_step(1, tau) == 1
    with pytest.raises(ValueError):
        rs.chain_taus(256, 1)


def _folder(root: pathlib.Path, recs: dict, sample_steps: int = 0) -> pathlib.Path:
    """A variant folder with one set: {digest: (scene, start_step, solved)} as evaluate's records."""
    (root / "both").mkdir(parents=True)
    lines = [json.dumps({"format": ev.RESULT_FORMAT, "index": i, "digest": d, "error": None, "scene_type": sc,
                         "start_step": s, "success_paper": ok}) for i, (d, (sc, s, ok)) in enumerate(recs.items())]
    (root / "both" / "results_0000.jsonl").write_text("\n".join(lines) + "\n")
    (root / "both" / "run.json").write_text(json.dumps({"meta": {}, "planner": {"guidance.sample_steps": sample_steps}}))
    return root


def test_pairs_by_digest_and_splits_by_the_starts_shift(tmp_path):
    # 32 steps over T = 256: chain step 28 is model step 223, 29 is 231, 27 is 215; one chain step is 8 model steps
    default = _folder(tmp_path / "d", {"a": ("cubby", 231, True), "b": ("cubby", 223, True),
                                       "c": ("dresser", 200, False), "d": ("dresser", 230, True),
                                       "x": ("cubby", 230, True)})
    chain = _folder(tmp_path / "c", {"a": ("cubby", 28, False), "b": ("cubby", 28, True),
                                     "c": ("dresser", 28, True), "d": ("dresser", 0, True),
                                     "y": ("cubby", 28, True)}, sample_steps=32)
    out = tmp_path / "out"
    assert rs.main(["--default", str(default), "--chain", str(chain), "--sets", "both", "--out", str(out)]) == 0
    res = json.loads((out / "respaced_start_steps.json").read_text())
    r = res["chains"][0]["sets"]["both"]
    assert (r["T"], r["S"], r["tolerance_model_steps"]) == (256, 32, 8.0)
    o = r["overall"]
    assert o["n"] == 4  # x and y are not shared
    # diffs: a 223 - 231 = -8 (same), b 0 (same), c 23 (earlier), d 0 - 230 = -230 (later)
    assert o["median_diff"] == pytest.approx(-4.0) and o["mean_diff"] == pytest.approx((-8 + 0 + 23 - 230) / 4)
    assert (o["only_default"], o["only_chain"]) == (1, 1)
    assert o["by_shift"]["same"] == {"n": 2, "success_default_pct": 100.0, "success_chain_pct": 50.0}
    assert o["by_shift"]["earlier"] == {"n": 1, "success_default_pct": 0.0, "success_chain_pct": 100.0}
    assert o["by_shift"]["later"]["n"] == 1
    assert r["scenes"]["cubby"]["n"] == 2 and r["scenes"]["tabletop"] == {"n": 0}
    assert sorted(r["points"]) == sorted([["cubby", 231, 223, 1, 0], ["cubby", 223, 223, 1, 1],
                                          ["dresser", 200, 223, 0, 1], ["dresser", 230, 0, 1, 1]])
    assert (out / "respaced_start_steps.png").stat().st_size > 0
    assert "| 32 steps | both | all | 4 |" in (out / "respaced_start_steps.md").read_text()
    # a folder of the default chain is refused as a respaced one
    with pytest.raises(SystemExit, match="respaced"):
        rs.main(["--default", str(default), "--chain", str(default), "--sets", "both", "--out", str(out)])


def test_a_chain_without_a_set_skips_it_one_without_any_is_refused_and_rows_name_the_threshold(tmp_path, capsys):
    default = _folder(tmp_path / "d", {"a": ("cubby", 231, True)})
    (default / "hybrid").mkdir()  # the default holds a second set the chain does not
    chain = _folder(tmp_path / "c", {"a": ("cubby", 28, True)}, sample_steps=32)
    (chain / "both" / "run.json").write_text(json.dumps(
        {"meta": {}, "planner": {"guidance.sample_steps": 32, "guidance.epsilon_rel": 0.06}}))
    out = tmp_path / "out"
    assert rs.main(["--default", str(default), "--chain", str(chain), "--sets", "both,hybrid",
                    "--out", str(out)]) == 0
    assert "| 32 steps, eps_rel 0.06 | both | all | 1 |" in (out / "respaced_start_steps.md").read_text()
    assert list(json.loads((out / "respaced_start_steps.json").read_text())["chains"][0]["sets"]) == ["both"]
    assert "skips hybrid" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="holds none"):
        rs.main(["--default", str(default), "--chain", str(chain), "--sets", "hybrid", "--out", str(out)])
