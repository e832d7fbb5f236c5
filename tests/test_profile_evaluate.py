"""benchmarks/profile_evaluate.py: the profile's top functions by cumulative time, with short paths."""
import cProfile
import pstats
import time

from script_module import REPO, load

prof_eval = load("benchmarks/profile_evaluate.py")


def _leaf():
    time.sleep(0.02)


def _outer():
    for _ in range(3):
        _leaf()


def test_top_functions_sort_by_cumulative_time_and_shorten_paths():
    prof = cProfile.Profile()
    prof.enable()
    _outer()
    prof.disable()
    rows = prof_eval.top_functions(pstats.Stats(prof), 5, str(REPO))
    assert [r["cumtime_s"] for r in rows] == sorted((r["cumtime_s"] for r in rows), reverse=True)
    names = [r["function"] for r in rows]
    outer = next(r for r in rows if r["function"].endswith("(_outer)"))
    leaf = next(r for r in rows if r["function"].endswith("(_leaf)"))
    assert outer["function"].startswith("tests/test_profile_evaluate.py:") and leaf["calls"] == 3
    assert outer["cumtime_s"] >= leaf["cumtime_s"] >= 0.05 and names.index(outer["function"]) < names.index(leaf["function"])
