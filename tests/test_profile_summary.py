"""benchmarks/profile_parts.summarise_trace: device kernels summed by name, host events left out."""
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "benchmarks"))
from profile_parts import summarise_trace  # noqa: E402


def _trace():
    meta = [{"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/host:CPU"}},
            {"ph": "M", "name": "process_name", "pid": 7, "args": {"name": "/device:GPU:0"}}]
    ev = []
    for call in range(2):  # two calls, each: fusion_a 10 us twice, fusion_b 30 us once, a host event
        base = 1000.0 * call
        ev += [{"ph": "X", "pid": 7, "name": "fusion_a", "ts": base, "dur": 10.0, "args": {"hlo_op": "fusion_a"}},
               {"ph": "X", "pid": 7, "name": "fusion_a", "ts": base + 20, "dur": 10.0},
               {"ph": "X", "pid": 7, "name": "fusion_b", "ts": base + 40, "dur": 30.0},
               {"ph": "X", "pid": 1, "name": "PjitFunction", "ts": base, "dur": 500.0}]
    return {"traceEvents": meta + ev}


def test_kernels_summed_per_call_on_the_device_only():
    s = summarise_trace(_trace(), calls=2)
    assert s["device_processes"] == ["/device:GPU:0"]
    assert s["device_busy_us_per_call"] == pytest.approx(50.0)
    assert s["launches_per_call"] == pytest.approx(3.0)
    names = [k["name"] for k in s["kernels"]]
    assert names == ["fusion_b", "fusion_a"]  # by total time
    a = s["kernels"][1]
    assert a["count_per_call"] == 2 and a["mean_us"] == pytest.approx(10.0) and a["share"] == pytest.approx(0.4)
    assert a["args"] == {"hlo_op": "fusion_a"}
    assert s["device_span_us"] == pytest.approx(1070.0)


def test_a_cpu_trace_has_no_device_time():
    t = {"traceEvents": [e for e in _trace()["traceEvents"] if e.get("pid") == 1]}
    s = summarise_trace(t, calls=2)
    assert s["device_busy_us_per_call"] == 0 and s["kernels"] == [] and s["processes"] == ["/host:CPU"]
