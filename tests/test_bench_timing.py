"""The benchmarks' shared timer (benchmarks/timing.py): warm-up calls stay out of the statistics."""
import math
import pathlib
import sys
import time

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
from timing import time_calls  # noqa: E402


def test_first_call_is_timed_apart_from_the_repeats():
    delays = iter([0.05, 0.0, 0.0, 0.0, 0.0])
    calls = []

    def fn():
        calls.append(1)
        time.sleep(next(delays))

    t = time_calls(fn, 3, warmup=2)
    assert len(calls) == 5
    assert t.first_s >= 0.05 and t.median_s < 0.02 and t.min_s <= t.median_s and t.repeats == 3
    assert 0 <= t.cpu_median_s < 0.02  # sleeping costs no CPU time


def test_no_warmup_and_bad_arguments():
    t = time_calls(lambda: time.sleep(0.01), 2, warmup=0)
    assert math.isnan(t.first_s) and t.median_s >= 0.01
    assert set(t.as_dict()) == {"first_s", "median_s", "min_s", "cpu_median_s", "repeats"}
    with pytest.raises(ValueError, match="repeats"):
        time_calls(lambda: None, 0)
    with pytest.raises(ValueError, match="warmup"):
        time_calls(lambda: None, 1, warmup=-1)
