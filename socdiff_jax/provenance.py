"""Where a measured number came from: machine or card, date, commit, versions.

Every result file under benchmarks/results/ and experiments/results/ carries this dict.
On the GPU machine the working tree travels without .git, so the commit is read from
``SOCDIFF_COMMIT`` (set by benchmarks/device/common.sh) before asking git.
"""
from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import subprocess


def cpu_name() -> str:
    """'cpu: <model name> x<N> cores' from /proc/cpuinfo."""
    name = platform.processor() or "cpu"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"cpu: {name} x{os.cpu_count()} cores"


def machine() -> str:
    """The JAX default device in words: the card's name on a GPU, the CPU model otherwise."""
    try:
        import jax

        dev = jax.devices()[0]
    except Exception:  # jax missing or no backend: still say which CPU
        return cpu_name()
    if dev.platform == "cpu":
        return cpu_name()
    return f"{dev.platform}: {dev.device_kind}"


def commit() -> str:
    """Short commit of the checkout (or SOCDIFF_COMMIT), 'unknown' when neither is there."""
    if os.environ.get("SOCDIFF_COMMIT"):
        return os.environ["SOCDIFF_COMMIT"]
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
            cwd=pathlib.Path(__file__).parent,
        ).stdout.strip()
    except OSError:
        out = ""
    return out or "unknown"


def provenance() -> dict:
    """machine, card (same as machine), date (UTC ISO), commit, jax and python versions."""
    info = {"machine": machine()}
    info["card"] = info["machine"]
    info["date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    info["commit"] = commit()
    try:
        import jax

        info["jax"] = jax.__version__
    except ImportError:
        pass
    info["python"] = platform.python_version()
    return info


def cited(path, root) -> str:
    """A path as result files cite it: relative to ``root`` (the repo) when it lies inside, else absolute.

    Relative paths are read from the working directory first, so ``data/x.h5`` given from the repo root and
    ``../main/data/x.h5`` given from elsewhere cite the same ``data/x.h5``."""
    path, root = pathlib.Path(path).resolve(), pathlib.Path(root).resolve()
    return str(path.relative_to(root)) if path.is_relative_to(root) else str(path)


def run_calls(folder) -> list[dict]:
    """The calls an evaluation folder's run.json records (`evaluate`: one dict a call that planned into it, with
    its card, commit and date), in the order they ran; [] without a readable run.json. No jax: the table scripts
    read it too."""
    try:
        calls = json.loads((pathlib.Path(folder) / "run.json").read_text()).get("calls") or []
    except (OSError, ValueError, AttributeError):
        return []
    return [c for c in calls if isinstance(c, dict)] if isinstance(calls, list) else []
