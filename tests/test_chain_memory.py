"""benchmarks/chain_memory.py: the batch chain's memory analysis, compiled and not run."""
import dataclasses
import pathlib
import sys

from socdiff_jax import evaluate as ev
from socdiff_jax import planner as planner_lib

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
import chain_memory
from tiny_model import tiny_loaded_model

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_memory_grows_with_p_and_names_the_chain():
    cfg = planner_lib.variant_config("dynamic+rad", K=4, obstacle_bucket=16)
    cfg = dataclasses.replace(cfg, horizon=8)
    p = planner_lib.Planner(cfg=cfg, model=tiny_loaded_model(8, 8))
    problems = ev.load_problems(ROOT / "data" / "testsets" / "v2" / "global.h5", 3, use_goal_q=True)
    one, three = chain_memory.chain_memory(p, problems, 1), chain_memory.chain_memory(p, problems, 3)
    assert one["P"] == 1 and three["P"] == 3 and three["lockstep"] is True  # "auto": a dynamic start goes lockstep
    assert three["bucket"] % 16 == 0 and three["temp_bytes"] > one["temp_bytes"] > 0
    assert three["argument_bytes"] > one["argument_bytes"]
