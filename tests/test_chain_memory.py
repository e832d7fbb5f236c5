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


def test_memory_analysis_of_the_batch_chain_names_it_and_counts_its_arguments():
    import jax
    import numpy as np

    cfg = dataclasses.replace(planner_lib.variant_config("dynamic+rad", K=4, obstacle_bucket=16), horizon=8)
    model = tiny_loaded_model(8, 8)
    p = planner_lib.Planner(cfg=cfg, model=model)
    problems = ev.load_problems(ROOT / "data" / "testsets" / "v2" / "global.h5", 2, use_goal_q=True)
    row = chain_memory.chain_memory(p, problems, 2, repeats=2)  # one compile (each is about 20 s on a CPU), then runs
    assert row["P"] == 2 and row["lockstep"] is True  # "auto": a dynamic start goes lockstep
    assert row["bucket"] % 16 == 0 and row["temp_bytes"] > 0
    params = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(model.params))
    assert row["argument_bytes"] >= params  # the weights are among the program's arguments
    # --repeats: the compiled chain ran with the arguments it was lowered for, timed after one warm run
    assert row["repeats"] == 2 and 0 < row["run_s_min"] <= row["run_s_median"]
    assert row["run_s_per_problem"] == row["run_s_median"] / 2
