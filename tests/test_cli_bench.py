"""`socdiff bench`: finds the repository's benchmarks, runs one with its own arguments, refuses unknown names."""
import subprocess
import sys

from socdiff_jax.commands import bench


def _socdiff(*args):
    return subprocess.run([sys.executable, "-m", "socdiff_jax", *args], capture_output=True, text=True, timeout=120,
                          env={"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"})


def test_lists_the_repository_benchmarks():
    names = bench.available()
    assert {"plan", "costs", "check"} <= set(names)
    assert all((bench.BENCH_DIR / f"bench_{n}.py").is_file() for n in names)


def test_unknown_name_is_bad_input_and_args_reach_the_script():
    r = _socdiff("bench", "no_such_bench")
    assert r.returncode == 3 and "unknown benchmark 'no_such_bench'" in r.stderr
    r = _socdiff("bench", "plan", "--help")
    assert r.returncode == 0 and "--sections" in r.stdout and "bench_plan.py" in r.stdout
