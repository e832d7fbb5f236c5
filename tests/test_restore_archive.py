"""benchmarks/device/restore_archive.sh on a throw-away git repository: restore, keep, and refuse a bad sha256."""
import hashlib
import pathlib
import shutil
import subprocess

import pytest

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "device" / "restore_archive.sh"
pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _git(repo, *args):
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo, check=True,
                          capture_output=True, text=True).stdout.strip()


def _run(repo):
    return subprocess.run(["bash", str(repo / "restore_archive.sh")], cwd=repo, capture_output=True, text=True,
                          check=False)


@pytest.fixture()
def repo(tmp_path):
    _git(tmp_path, "init", "-q")
    shutil.copy(SCRIPT, tmp_path / "restore_archive.sh")
    (tmp_path / "data" / "archive").mkdir(parents=True)
    payload = bytes(range(256)) * 40
    (tmp_path / "data" / "archive" / "h.npz").write_bytes(payload)
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "add")
    sha_commit = _git(tmp_path, "rev-parse", "--short", "HEAD")
    _git(tmp_path, "rm", "-q", "data/archive/h.npz")
    digest = hashlib.sha256(payload).hexdigest()
    (tmp_path / "data" / "archive").mkdir(parents=True, exist_ok=True)  # git rm took the emptied folder
    (tmp_path / "data" / "archive" / "INDEX.tsv").write_text(
        "# comment line\n"
        f"{sha_commit}\tdata/archive/h.npz\t.devdata/h.npz\t{digest}\ta harvest\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "remove")
    return tmp_path, payload


def test_restores_then_keeps(repo):
    path, payload = repo
    r = _run(path)
    assert r.returncode == 0, r.stderr
    assert (path / ".devdata" / "h.npz").read_bytes() == payload and "restored" in r.stdout
    r = _run(path)
    assert r.returncode == 0 and "kept" in r.stdout


def test_wrong_file_is_replaced_and_bad_index_fails(repo):
    path, payload = repo
    (path / ".devdata").mkdir()
    (path / ".devdata" / "h.npz").write_bytes(b"stale")
    assert _run(path).returncode == 0
    assert (path / ".devdata" / "h.npz").read_bytes() == payload  # a wrong sha256 is restored over
    index = path / "data" / "archive" / "INDEX.tsv"
    index.write_text(index.read_text().replace(
        hashlib.sha256(payload).hexdigest(), "0" * 64))
    (path / ".devdata" / "h.npz").unlink()
    r = _run(path)
    assert r.returncode == 1 and "BAD SHA" in r.stderr
    assert not (path / ".devdata" / "h.npz").exists() and not (path / ".devdata" / "h.npz.part").exists()
