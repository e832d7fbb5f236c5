"""The device call's argument checks (benchmarks/device/s18_call_variants.sh, VALIDATE_ONLY=1): they run before
anything is installed or planned, so a bad slot list is refused here rather than on the card."""
from __future__ import annotations

import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "device" / "s18_call_variants.sh"


def _check(**env) -> subprocess.CompletedProcess:
    base = {"PATH": "/usr/bin:/bin", "VALIDATE_ONLY": "1"}
    return subprocess.run(["bash", str(SCRIPT)], cwd=ROOT, env={**base, **env}, capture_output=True, text=True, check=False,
                          timeout=60)


def test_valid_call_passes():
    r = _check(VARIANTS="ensemble+rad ensemble+rad ensemble+rad off", VARIANT_SETS="global hybrid both both,global,hybrid",
               CHUNKS="1 1 1 1,8,8")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "arguments valid: 4 slots" in r.stdout


def test_workers_split_one_folder():
    r = _check(VARIANTS="ensemble+rad ensemble+rad ensemble+rad off", VARIANT_SETS="global global hybrid hybrid",
               SLOT_WORKERS="0/2 1/2 - -")
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("variants, sets, workers, why", [
    ("off off", "both both", "", "in two slots"),                    # the same folder twice, no workers
    ("off off", "both both", "0/2 0/2", "worker 0/2 in two slots"),
    ("off off", "both both", "0/2 1/3", "one n a folder"),
    ("off off", "both both", "0/2 -", "in two slots"),
    ("off off", "both global", "0/2 -", "its other chunks"),         # a folder with one of its two workers
    ("off", "both", "2/2", "0 <= i < n"),
    ("off", "both", "a/2", "not i/n"),
    ("off off", "both global", "0/1", "names 1 workers for 2"),
    ("off", "moon", "", "unknown set"),
    ("off off", "global,both both", "0/2 1/2", "its other chunks"),  # global has one of its two workers
])
def test_bad_slots_refused(variants, sets, workers, why):
    r = _check(VARIANTS=variants, VARIANT_SETS=sets, SLOT_WORKERS=workers)
    assert r.returncode == 2, r.stdout + r.stderr
    assert why in r.stdout, r.stdout


def test_shared_folder_needs_one_chunk():
    r = _check(VARIANTS="off off", VARIANT_SETS="global,both hybrid", CHUNKS="8,1 8")
    assert r.returncode == 0, r.stdout + r.stderr  # a chunk a set of the slot, each folder its own
    r = _check(VARIANTS="off off", VARIANT_SETS="both both", CHUNKS="8 1", SLOT_WORKERS="0/2 1/2")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "ablate/off/both is shared in chunks of 8 and 1" in r.stdout, r.stdout


def test_seeds_go_to_their_version_only():
    """A plain seed continues TS_VERSION's slots only; FOLDER@VERSION another version's (session 43: the rest of a
    chunk-1 folder, planned as its own set, must not be seeded with that folder)."""
    seed = "experiments/results/ablate_h100_s18_v2_20261222"
    common = {"VARIANTS": "ensemble+rad off", "VARIANT_SETS": "both@v2_ens_rest both", "CHUNKS": "8 1"}
    r = _check(SEED_FROM=seed, **common)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"seed ablate/off/both from {seed}/off/both" in r.stdout
    assert "ablate_v2_ens_rest" not in r.stdout  # ensemble+rad/both is in the seed, for v2 slots only
    r = _check(SEED_FROM=f"{seed}@v2_ens_rest", **common)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.splitlines()[0] == f"seed ablate_v2_ens_rest/ensemble+rad/both from {seed}/ensemble+rad/both"
    r = _check(SEED_FROM=f"{seed}@v9", **common)
    assert r.returncode == 2 and "no data/testsets/v9" in r.stdout, r.stdout
    r = _check(SEED_FROM="experiments/results/not_there", **common)
    assert r.returncode == 2 and "no folder experiments/results/not_there" in r.stdout, r.stdout
