"""provenance.cited: how result files cite a path (relative to the repo inside it, absolute outside)."""
from __future__ import annotations

import os
import pathlib

from socdiff_jax.provenance import cited


def test_cited_inside_and_outside(tmp_path):
    repo = tmp_path / "repo"
    (repo / "data").mkdir(parents=True)
    outside = tmp_path / "elsewhere" / "x.h5"
    assert cited(repo / "data" / "x.h5", repo) == "data/x.h5"
    assert cited(outside, repo) == str(outside.resolve())
    assert cited(repo, repo) == "."


def test_cited_reads_relative_paths_from_the_working_directory(tmp_path):
    """A relative path inside the repo (the case guide_gradients' old inline check raised ValueError on) cites
    the same way whatever directory it was given from."""
    repo = tmp_path / "repo"
    (repo / "data").mkdir(parents=True)
    (tmp_path / "other").mkdir()
    here = pathlib.Path.cwd()
    try:
        os.chdir(repo)
        from_root = cited("data/x.h5", repo)
        os.chdir(tmp_path / "other")
        from_other = cited("../repo/data/x.h5", repo)
        outside = cited("y.h5", repo)
    finally:
        os.chdir(here)
    assert from_root == from_other == "data/x.h5"
    assert outside == str((tmp_path / "other" / "y.h5").resolve())
