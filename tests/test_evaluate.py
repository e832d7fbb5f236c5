"""evaluate: hand-counted aggregation, resume == uninterrupted, atomic chunk files, test-set loading, CLI.

A fake planner returns hand-built trajectories whose outcomes are known by construction
(exact / 3 cm off / through a box / 20 deg off); one test runs the real Planner with a tiny
random U-Net (K=4, H=8, T=8).
"""
import json
import os
import pathlib
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import numpy as np
import pytest

from socdiff_jax import evaluate as ev
from socdiff_jax import guidance, metrics
from socdiff_jax.check import MeshChecker
from socdiff_jax.planner import PlanResult
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from socdiff_jax.scene.io import forward_kinematics_np

RG = panda.FRAME_INDEX["right_gripper"]
H = 12


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _quat(R):
    w = np.sqrt(1 + np.trace(R)) / 2
    q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    return q / np.linalg.norm(q)


def _traj(j, delta):
    q = np.tile(panda.NEUTRAL, (H, 1))
    q[:, j] += delta * np.linspace(0, 1, H) ** 2 * (3 - 2 * np.linspace(0, 1, H))  # smoothstep
    return q


# (id, scene, problem type, trajectory, goal offset m, goal rotation deg, box at the middle waypoint,
#  start step, planner time s)
CASES = [
    ("exact", "tabletop", "neutral_start", _traj(0, 0.6), (0, 0, 0), 0.0, False, 10, 0.1),
    ("3cm", "tabletop", "task_oriented", _traj(1, 0.3), (0.03, 0, 0), 0.0, False, 20, 0.2),
    ("box", "cubby", "neutral_start", _traj(0, -0.5), (0, 0, 0), 0.0, True, 0, 0.3),
    ("20deg", "dresser", "neutral_goal", _traj(2, 0.4), (0, 0, 0), 20.0, False, 40, 0.4),
]


def _spec(case):
    cid, scene, ptype, traj, off, rot, box, *_ = case
    T = forward_kinematics_np(traj)[:, RG]
    goal_p = T[-1, :3, 3] + np.array(off, float)
    q_goal = _quat(T[-1, :3, :3] @ _axis_angle([0.2, 0.9, -0.3], np.radians(rot)))
    kw = {}
    if box:  # a 12 cm cube around the gripper at the middle waypoint: that waypoint collides
        kw = {"cuboid_centers": T[H // 2, :3, 3][None], "cuboid_dims": np.full((1, 3), 0.12),
              "cuboid_quats": np.array([[1.0, 0, 0, 0]])}
    return io.ProblemSpec(scene_type=scene, problem_type=ptype, start=traj[0], goal_position=goal_p,
                          goal_quat_wxyz=q_goal, goal_q=None, target_volume=io.default_target_volume(goal_p, q_goal),
                          extra={"fake_id": cid}, **kw)


class FakePlanner:
    """Returns each problem's hand-built trajectory; records calls; can raise on the n-th call."""

    def __init__(self, raise_on_call=None, exc=KeyboardInterrupt, bad_ids=()):
        self.by_id = {c[0]: c for c in CASES}
        self.calls = []
        self.raise_on_call, self.exc, self.bad_ids = raise_on_call, exc, set(bad_ids)

    def _result(self, spec):
        cid = spec.extra["fake_id"]
        if cid in self.bad_ids:
            raise ValueError(f"bad problem {cid}")
        c = self.by_id[cid]
        return PlanResult(trajectory=c[3].copy(), index=0, costs=np.array([1.5]), start_step=c[7],
                          u_curve=np.zeros(3), u_ema_curve=np.zeros(3), success=True, num_checked=1,
                          goal_q=c[3][-1], goal_from_ik=True, ik_ok=True,
                          timings={"ik": 0.0, "chain": c[8], "check": 0.0, "total": c[8]}, message="fake")

    def plan_batch(self, specs, key):
        self.calls.append(([s.extra["fake_id"] for s in specs], np.asarray(key)))  # raw uint32 PRNGKey
        if self.raise_on_call is not None and len(self.calls) == self.raise_on_call:
            raise self.exc("killed")
        return [self._result(s) for s in specs]

    def plan(self, spec, key):
        return self._result(spec)


class PipelinedFake(FakePlanner):
    """FakePlanner with evaluate's two-phase interface; records the launch/finish order."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.events = []

    def launch_batch(self, specs, key):
        ids = [s.extra["fake_id"] for s in specs]
        self.events.append(("launch", ids))
        return {"out": self.plan_batch(specs, key), "ids": ids}

    def finish_batch(self, handle):
        self.events.append(("finish", handle["ids"]))
        return handle["out"]


@pytest.fixture(scope="module")
def specs():
    return [_spec(c) for c in CASES]


@pytest.fixture(scope="module")
def reference_run(specs, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    planner = FakePlanner()
    s = ev.evaluate(specs, planner, jax.random.PRNGKey(0), out, chunk=2, progress=False, meta={"set": "fake"})
    return out, s, planner


def test_preconditions_by_independent_mesh_check(specs):
    # the outcomes the hand counts assume, checked waypoint by waypoint with a fresh MuJoCo checker
    for spec, c in zip(specs, CASES):
        rep = MeshChecker(io.scene_from_spec(spec)).config_report(c[3])
        assert rep["self_free"].all() and rep["within_limits"].all()
        assert rep["env_free"].all() == (not c[6])


def test_aggregation_equals_hand_counts(reference_run, specs):
    out, s, _ = reference_run
    o = s["overall"]
    assert s["complete"] and s["problems_done"] == 4 and o["n"] == 4 and o["errors"] == 0
    # exact: all good; 3cm: collision-free but misses; box: collides, ends on goal; 20deg: free, misses
    assert o["success_paper_pct"] == 75.0 and o["success_mpinets_pct"] == 25.0
    assert o["within_1cm_pct"] == 75.0 and o["within_5cm_pct"] == 100.0
    assert o["within_15deg_pct"] == 75.0 and o["within_30deg_pct"] == 100.0
    assert o["env_collision_pct"] == 25.0 and o["self_collision_pct"] == 0.0
    assert o["planner_success_pct"] == 100.0 and o["ik_failure_pct"] == 0.0
    # waypoints only (M-pi-nets' literal rule): the box sits on waypoints, so the same verdicts here
    assert o["waypoints_verdict_n"] == 4
    assert o["success_paper_waypoints_pct"] == 75.0 and o["success_mpinets_waypoints_pct"] == 25.0
    # plan time: 0.1 .. 0.4 s; p98 by linear interpolation between the 3rd and 4th sorted values
    t = o["plan_time_s"]
    assert t["mean"] == pytest.approx(0.25) and t["median"] == pytest.approx(0.25)
    assert t["p98"] == pytest.approx(0.3 + 0.94 * 0.1) and t["excluded_compiling"] == 0
    st = o["start_step"]
    assert st["mean"] == 17.5 and st["median"] == 15.0 and st["min"] == 0 and st["max"] == 40
    assert st["never_pct"] == 25.0
    # path lengths by direct FK sums; SPARC over the joint speed profile
    ee = [np.sum(np.linalg.norm(np.diff(forward_kinematics_np(c[3])[:, RG, :3, 3], axis=0), axis=1)) for c in CASES]
    assert o["ee_path_length_m"]["mean"] == pytest.approx(np.mean(ee), rel=1e-9)
    assert o["ee_path_length_m_successes"]["mean"] == pytest.approx(ee[0], rel=1e-9)
    jl = [abs(c[3][-1] - c[3][0]).sum() for c in CASES]  # one joint moves monotonically
    assert o["joint_path_length_rad"]["mean"] == pytest.approx(np.mean(jl), rel=1e-9)
    sp = [metrics.sparc(np.linalg.norm(np.diff(c[3], axis=0), axis=1) / 0.08, 0.08) for c in CASES]
    assert o["sparc_joint"]["mean"] == pytest.approx(np.mean(sp), rel=1e-12)
    # groups
    by_scene = s["by_scene_type"]
    assert set(by_scene) == {"tabletop", "cubby", "dresser"}
    assert by_scene["tabletop"]["n"] == 2 and by_scene["tabletop"]["success_mpinets_pct"] == 50.0
    assert by_scene["tabletop"]["success_paper_pct"] == 100.0 and by_scene["cubby"]["success_paper_pct"] == 0.0
    assert by_scene["dresser"]["within_15deg_pct"] == 0.0
    by_type = s["by_problem_type"]
    assert by_type["neutral_start"]["n"] == 2 and by_type["neutral_start"]["env_collision_pct"] == 50.0
    assert by_type["neutral_goal"]["success_paper_pct"] == 100.0
    # files
    saved = json.loads((out / "summary.json").read_text())
    assert saved["overall"] == o and {"device", "card", "date", "commit", "machine"} <= set(saved)
    md = (out / "summary.md").read_text()
    assert "| all | 4 | 75.00 | 25.00 |" in md and "## By scene type" in md
    assert "collisions at the waypoints only (M-pi-nets' literal rule" in md and "over 4 records: success paper 75.00%" in md
    assert sorted(p.name for p in out.glob("results_*.jsonl")) == ["results_0000.jsonl", "results_0001.jsonl"]


def test_waypoint_verdicts_aggregate_over_the_records_that_carry_them():
    """Folders written before session 22 lack the waypoint-only verdicts: the rate is over the records that
    have them (None when none does), and a collision between waypoints only counts against the main one."""
    old = {"error": None, "success_paper": True, "success_mpinets": True}
    seg = {"error": None, "success_paper": False, "success_mpinets": False, "success_paper_waypoints": True,
           "success_mpinets_waypoints": True}
    both = {"error": None, "success_paper": False, "success_mpinets": False, "success_paper_waypoints": False,
            "success_mpinets_waypoints": False}
    assert ev.aggregate([old, old])["success_paper_waypoints_pct"] is None
    a = ev.aggregate([old, seg, both])
    assert a["waypoints_verdict_n"] == 2 and a["success_paper_waypoints_pct"] == 50.0
    assert a["success_mpinets_waypoints_pct"] == 50.0 and a["success_paper_pct"] == pytest.approx(100 / 3)


def test_summary_says_a_variant_overrides_the_command_guidance_settings(specs, tmp_path):
    mds = {}
    for name, meta in (("plain", {"set": "fake", "mode": "sum"}),
                       ("named", {"set": "fake", "mode": "sum", "variant": "ensemble+rad"})):
        ev.evaluate(specs, FakePlanner(), jax.random.PRNGKey(0), tmp_path / name, chunk=2, progress=False, meta=meta)
        mds[name] = (tmp_path / name / "summary.md").read_text()
    assert "unused" not in mds["plain"]
    assert "the variant 'ensemble+rad' sets the guidance" in mds["named"] and 'run.json\'s "planner"' in mds["named"]


def test_short_last_chunk_is_padded_to_P(specs, tmp_path):
    planner = FakePlanner()
    s = ev.evaluate(specs, planner, jax.random.PRNGKey(0), tmp_path, chunk=3, progress=False)
    assert [len(ids) for ids, _ in planner.calls] == [3, 3]  # 3 + (1 padded to 3)
    assert s["problems_done"] == 4 and len(ev.read_results(tmp_path)) == 4


def _strip(summary):
    return {k: summary[k] for k in ("overall", "by_scene_type", "by_problem_type", "problems_done", "complete")}


def test_resume_after_kill_equals_uninterrupted(reference_run, specs, tmp_path):
    ref_out, ref, ref_planner = reference_run
    killed = FakePlanner(raise_on_call=2)
    with pytest.raises(KeyboardInterrupt):
        ev.evaluate(specs, killed, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "fake"})
    assert (tmp_path / "results_0000.jsonl").is_file() and not (tmp_path / "results_0001.jsonl").exists()
    assert not list(tmp_path.glob(".results_*")) and not (tmp_path / "summary.json").exists()
    again = FakePlanner()
    s = ev.evaluate(specs, again, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "fake"})
    assert [ids for ids, _ in again.calls] == [["box", "20deg"]]  # only the missing chunk
    np.testing.assert_array_equal(again.calls[0][1], ref_planner.calls[1][1])  # same chunk key
    # chunk c is planned with fold_in(key, c): distinct per chunk, independent of what ran before
    np.testing.assert_array_equal(ref_planner.calls[1][1], np.asarray(jax.random.fold_in(jax.random.PRNGKey(0), 1)))
    assert not np.array_equal(ref_planner.calls[0][1], ref_planner.calls[1][1])
    assert _strip(s) == _strip(ref)
    assert ev.read_results(tmp_path) == ev.read_results(ref_out)


def test_packed_folder_reads_and_resumes_like_chunk_files(reference_run, specs, tmp_path):
    import shutil

    ref_out, ref, _ = reference_run
    out = tmp_path / "run"
    shutil.copytree(ref_out, out)
    before = ev.read_results(out)
    assert ev.pack_results(out) == {"chunks": 2, "records": 4, "removed": 2}
    assert not list(out.glob("results_[0-9]*.jsonl")) and (out / ev.PACKED_NAME).is_file()
    assert ev.read_results(out) == before
    blob = (out / ev.PACKED_NAME).read_bytes()
    assert ev.pack_results(out)["removed"] == 0 and (out / ev.PACKED_NAME).read_bytes() == blob  # deterministic
    again = FakePlanner()
    s = ev.evaluate(specs, again, jax.random.PRNGKey(0), out, chunk=2, progress=False, meta={"set": "fake"})
    assert again.calls == [] and _strip(s) == _strip(ref)  # nothing replanned
    # other problems: the packed records are of other problems at the same indices, so the resume is refused
    # (it would plan over them; session 28) and nothing is planned or written
    other = list(reversed(specs))
    again = FakePlanner()
    with pytest.raises(ValueError, match="other problems"):
        ev.evaluate(other, again, jax.random.PRNGKey(0), out, chunk=2, progress=False, meta={"set": "fake"})
    assert again.calls == [] and not list(out.glob("results_[0-9]*.jsonl")) and ev.read_results(out) == before
    # a stale chunk file (one chunk's records lost, its file re-written short) wins over the packed copy: replanned
    ev.write_chunk(out, 1, ev.read_packed(out)[1][:1])
    again = FakePlanner()
    s = ev.evaluate(specs, again, jax.random.PRNGKey(0), out, chunk=2, progress=False, meta={"set": "fake"})
    assert len(again.calls) == 1 and _strip(s) == _strip(ref) and ev.read_results(out) == before
    # a torn packed file reads as none: every chunk is planned again
    shutil.rmtree(out)
    shutil.copytree(ref_out, out)
    ev.pack_results(out)
    (out / ev.PACKED_NAME).write_bytes(blob[: len(blob) // 2])
    assert ev.read_results(out) == []
    again = FakePlanner()
    ev.evaluate(specs, again, jax.random.PRNGKey(0), out, chunk=2, progress=False, meta={"set": "fake"})
    assert len(again.calls) == 2 and ev.read_results(out) == before
    # no resume clears it
    ev.pack_results(out)
    ev.evaluate(specs, FakePlanner(), jax.random.PRNGKey(0), out, chunk=2, progress=False, meta={"set": "fake"},
                resume=False)
    assert not (out / ev.PACKED_NAME).exists()


def test_time_limit_stops_cleanly_after_a_chunk(reference_run, specs, tmp_path):
    _, ref, _ = reference_run
    s = ev.evaluate(specs, FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False,
                    time_limit=0.0, meta={"set": "fake"})
    assert not s["complete"] and s["stopped_by_time_limit"] and s["problems_done"] == 2 and s["chunks_done"] == 1
    assert json.loads((tmp_path / "summary.json").read_text())["complete"] is False
    s = ev.evaluate(specs, FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False,
                    meta={"set": "fake"})
    assert _strip(s) == _strip(ref)


def test_chunk_file_is_never_half_written(reference_run, specs, tmp_path, monkeypatch):
    ref_out, _, _ = reference_run
    recs = ev.read_results(ref_out)
    ev.write_chunk(tmp_path, 0, recs[:2])
    good = (tmp_path / "results_0000.jsonl").read_bytes()

    def crash(fd):  # the disk write "dies" after the data went to the temporary file
        raise OSError("disk gone")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError):
        ev.write_chunk(tmp_path, 0, recs[2:])  # rewriting an existing chunk
    with pytest.raises(OSError):
        ev.write_chunk(tmp_path, 1, recs[2:])  # writing a new one
    monkeypatch.undo()
    assert (tmp_path / "results_0000.jsonl").read_bytes() == good  # old content intact
    assert not (tmp_path / "results_0001.jsonl").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


def test_torn_or_foreign_chunk_file_is_replanned(reference_run, specs, tmp_path):
    ref_out, ref, _ = reference_run
    text = (ref_out / "results_0001.jsonl").read_text()
    (tmp_path / "results_0001.jsonl").write_text(text[: len(text) // 2])  # torn by some other writer
    (tmp_path / "results_0000.jsonl").write_text((ref_out / "results_0001.jsonl").read_text())  # wrong problems
    planner = FakePlanner()
    s = ev.evaluate(specs, planner, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "fake"})
    assert len(planner.calls) == 2 and _strip(s) == _strip(ref)


def test_resume_with_other_settings_is_refused(specs, tmp_path):
    ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4})
    with pytest.raises(ValueError, match="mix runs"):
        ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False,
                    meta={"k": 8})
    s = ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False,
                    meta={"k": 8}, resume=False)
    assert s["complete"]


def test_resume_with_other_problems_is_refused_and_loses_nothing(specs, tmp_path):
    """Session 28: a v2 folder resumed with the v2_overlap10 problems (same meta, another file) planned them over its
    first chunks. Now the resume is refused before anything is planned, chunk files and packed file alike."""
    ev.evaluate(specs[:4], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "a"})
    before = ev.read_results(tmp_path)
    other = list(reversed(specs[:4]))  # the same meta, other problems at each index
    assert [ev.problem_digest(s) for s in other] != [r["digest"] for r in before]
    planner = FakePlanner()
    with pytest.raises(ValueError, match="other problems"):
        ev.evaluate(other, planner, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "a"})
    assert planner.calls == [] and ev.read_results(tmp_path) == before
    ev.pack_results(tmp_path)  # the packed form is checked the same way
    with pytest.raises(ValueError, match="other problems"):
        ev.evaluate(other, planner, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "a"})
    # a thinned-out folder (a record dropped to be re-planned) and a longer list still resume
    ev.evaluate(specs, FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "a"})
    s = ev.evaluate(other, FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "a"},
                    resume=False)
    assert s["complete"]


def test_run_json_names_the_machine_of_every_call(specs, tmp_path):
    import json

    from socdiff_jax import provenance

    def calls():
        return json.loads((tmp_path / "run.json").read_text())["calls"]

    ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4})
    (first,) = calls()
    assert set(first) == {"date", "machine", "card", "device", "commit"}
    assert first["card"] == provenance.machine() != "cpu"  # on a CPU, the processor's name, not JAX's "cpu"
    ev.evaluate(specs[:4], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4})
    assert len(calls()) == 2 and calls()[0] == first  # a resume adds its own call and keeps the earlier ones
    ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4},
                resume=False)
    assert len(calls()) == 1  # a fresh run starts a fresh log


def test_workers_sharing_a_folder_each_keep_their_call_entry(tmp_path, monkeypatch):
    """Concurrent writers of run.json (--worker I/N) read-modify-write it under a lock: no entry is lost.
    device_info sleeps between the read and the write, so without the lock the writers overwrite each other."""
    import json
    import threading

    real = ev.device_info

    def slow_info():
        time.sleep(0.05)
        return real()

    monkeypatch.setattr(ev, "device_info", slow_info)
    n = 6
    threads = [threading.Thread(target=ev._run_manifest, args=(tmp_path, 2, {"k": 4}, True)) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(json.loads((tmp_path / "run.json").read_text())["calls"]) == n


def test_radian_step_is_kept_in_meta_and_never_resumes_a_model_space_folder(specs, tmp_path):
    import json
    import types

    from socdiff_jax import guidance

    def with_step(space):
        fake = FakePlanner()
        fake.cfg = types.SimpleNamespace(guidance=guidance.GuidanceConfig(step_space=space))
        return fake

    ev.evaluate(specs[:2], with_step("model"), jax.random.PRNGKey(0), tmp_path / "m", chunk=2, progress=False,
                meta={"k": 4})
    assert "step_space" not in json.loads((tmp_path / "m" / "run.json").read_text())["meta"]  # old folders resume
    ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path / "m", chunk=2, progress=False,
                meta={"k": 4})  # a planner without cfg reads as the model-space default
    with pytest.raises(ValueError, match="mix runs"):
        ev.evaluate(specs[:2], with_step("radians"), jax.random.PRNGKey(0), tmp_path / "m", chunk=2,
                    progress=False, meta={"k": 4})
    ev.evaluate(specs[:2], with_step("radians"), jax.random.PRNGKey(0), tmp_path / "r", chunk=2, progress=False,
                meta={"k": 4})
    assert json.loads((tmp_path / "r" / "run.json").read_text())["meta"]["step_space"] == "radians"


def test_config_record_flattens_nested_configs_by_hand():
    import dataclasses
    from typing import NamedTuple

    class Pair(NamedTuple):
        a: float
        b: tuple

    @dataclasses.dataclass(frozen=True)
    class Inner:
        x: int = 3
        arr: np.ndarray = dataclasses.field(default_factory=lambda: np.array([[1.0, 2.0]]))

    @dataclasses.dataclass(frozen=True)
    class Outer:
        inner: Inner = dataclasses.field(default_factory=Inner)
        pairs: tuple = (Pair(0.5, (1, 2)), Pair(1.5, ()))
        name: str = "n"
        weights: tuple = (1.0, 2.0)
        other: object = frozenset()

    assert ev.config_record(Outer()) == {
        "inner.x": 3, "inner.arr": [[1.0, 2.0]], "pairs.0.a": 0.5, "pairs.0.b": [1, 2], "pairs.1.a": 1.5,
        "pairs.1.b": [], "name": "n", "weights": [1.0, 2.0], "other": "frozenset()"}


def test_resume_is_checked_on_every_planner_setting(specs, tmp_path):
    """run.json keeps the planner's whole config ("planner"): a resume with another guidance setting than the
    folder's is refused even where meta does not name it; execution-only fields may differ; a folder written
    before the record existed resumes and gains it."""
    import types

    from socdiff_jax import guidance, planner

    def fake(**kw):
        f = FakePlanner()
        f.cfg = planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=4, grad_clip=kw.pop("grad_clip", 0.0)),
                                      **kw)
        return f

    def run(p, **kw):
        return ev.evaluate(specs[:2], p, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4},
                           **kw)

    run(fake())
    stored = json.loads((tmp_path / "run.json").read_text())["planner"]
    assert stored["guidance.grad_clip"] == 0.0 and stored["guidance.step_space"] == "radians"
    assert stored["costs.guides.0.guide_id"] == planner.PlannerConfig().costs.guides[0].guide_id
    assert "obstacle_bucket" not in stored and "costs.kernel" not in stored
    with pytest.raises(ValueError, match=r"guidance\.grad_clip: 0\.0 -> 1\.0"):
        run(fake(grad_clip=1.0))
    with pytest.raises(ValueError, match=r"max_checks: 0 -> 5"):
        run(fake(max_checks=5))
    assert run(fake(obstacle_bucket=48, shard_problems=False, time_table=False))["complete"]  # how, not what
    how = json.loads((tmp_path / "run.json").read_text())["calls"][-1]["how"]  # each call keeps its own how
    assert (how["obstacle_bucket"], how["time_table"], how["ik_device"]) == (48, False, "auto")
    assert run(fake(ik_device="cpu"))["complete"]
    assert json.loads((tmp_path / "run.json").read_text())["calls"][-1]["how"]["ik_device"] == "cpu"
    assert run(fake(grad_clip=1.0), resume=False)["complete"]
    # a folder from before the record: its run.json has no "planner"; it resumes and then records one
    path = tmp_path / "run.json"
    old = json.loads(path.read_text())
    del old["planner"]
    path.write_text(json.dumps(old))
    assert run(fake(grad_clip=0.5))["complete"]
    assert json.loads(path.read_text())["planner"]["guidance.grad_clip"] == 0.5
    with pytest.raises(ValueError, match="mix runs"):
        run(fake(grad_clip=0.0))
    # a field the stored record lacks (added to the config later) is not compared
    old = json.loads(path.read_text())
    del old["planner"]["guidance.grad_clip"]
    path.write_text(json.dumps(old))
    assert run(fake(grad_clip=0.0))["complete"]
    duck = FakePlanner()  # a cfg that is no dataclass: checked on meta alone (step_space from its guidance)
    duck.cfg = types.SimpleNamespace(guidance=guidance.GuidanceConfig(grad_clip=7.0))
    assert run(duck)["complete"]


@pytest.mark.parametrize("planner_cls", [FakePlanner, PipelinedFake])  # plain and launch/finish paths
def test_planner_errors_are_recorded_per_problem(specs, tmp_path, planner_cls):
    with pytest.warns(UserWarning, match="plan_batch failed on chunk 0"):
        s = ev.evaluate(specs, planner_cls(bad_ids={"3cm"}), jax.random.PRNGKey(0), tmp_path, chunk=2,
                        progress=False)
    recs = ev.read_results(tmp_path)
    assert [r["error"] is not None for r in recs] == [False, True, False, False]
    assert "bad problem 3cm" in recs[1]["error"]
    assert s["overall"]["errors"] == 1 and s["overall"]["success_paper_pct"] == 50.0


def _oom_fake(base):
    class OomFake(base):
        """Runs out of device memory (XLA's message) for batches of more than `fits` problems."""

        def __init__(self, fits, **kw):
            super().__init__(**kw)
            self.fits = fits

        def plan_batch(self, specs, key):
            if len(specs) > self.fits:
                self.calls.append(([s.extra["fake_id"] for s in specs], np.asarray(key)))
                raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 28.57GiB")
            return super().plan_batch(specs, key)

    return OomFake


@pytest.mark.parametrize("pipelined", [False, True])
@pytest.mark.parametrize("fits, sizes", [(2, [4, 2, 2]), (1, [4, 2, 2])])
def test_a_chunk_out_of_memory_is_planned_in_halves(specs, tmp_path, pipelined, fits, sizes):
    planner = _oom_fake(PipelinedFake if pipelined else FakePlanner)(fits)  # launch / finish, or plan_batch only
    with pytest.warns(UserWarning) as caught:
        s = ev.evaluate(specs, planner, jax.random.PRNGKey(0), tmp_path, chunk=4, progress=False)
    said = [str(w.message) for w in caught]
    assert any("plan_batch failed on chunk 0 (RuntimeError: RESOURCE_EXHAUSTED" in m for m in said)
    assert any("ran out of device memory at 4 problems a batch; planning it in batches of 2" in m for m in said)
    assert not any("one by one" in m for m in said)  # the batch of 4 went to halves, not one at a time
    assert [len(ids) for ids, _ in planner.calls] == sizes  # 4 failed, then two halves (which fail too at fits=1)
    assert s["complete"] and s["overall"]["errors"] == 0
    assert [r["index"] for r in ev.read_results(tmp_path)] == [0, 1, 2, 3]
    keys = [tuple(k) for _, k in planner.calls[1:]]
    assert len(set(keys)) == 2  # each half its own key


def test_a_failure_that_is_not_memory_still_plans_one_by_one(specs, tmp_path):
    planner = FakePlanner(raise_on_call=1, exc=ValueError)
    with pytest.warns(UserWarning, match="plan_batch failed on chunk 0"):
        s = ev.evaluate(specs, planner, jax.random.PRNGKey(0), tmp_path, chunk=4, progress=False)
    assert len(planner.calls) == 1 and s["complete"] and s["overall"]["errors"] == 0


def _write_testset(path, rule):
    import h5py

    n, C, Y = 2, 40, 40
    rng = np.random.default_rng(0)
    sol = np.tile(panda.NEUTRAL, (n, 50, 1)).astype(np.float32)
    sol[:, :, 0] += np.linspace(0, 0.5, 50, dtype=np.float32)
    hyb = sol.copy()
    hyb[:, -1, 1] += 0.1
    a = {
        "global_solutions": sol, "hybrid_solutions": hyb, "start": sol[:, 0], "goal": sol[:, -1],
        "goal_position": rng.normal(size=(n, 3)).astype(np.float32),
        "goal_quaternion": np.tile(np.float32([0, 1, 0, 0]), (n, 1)),
        "cuboid_centers": np.zeros((n, C, 3), np.float32), "cuboid_dims": np.zeros((n, C, 3), np.float32),
        "cuboid_quaternions": np.tile(np.float32([1, 0, 0, 0]), (n, C, 1)),
        "cylinder_centers": np.zeros((n, Y, 3), np.float32), "cylinder_radii": np.zeros((n, Y, 1), np.float32),
        "cylinder_heights": np.zeros((n, Y, 1), np.float32),
        "cylinder_quaternions": np.tile(np.float32([1, 0, 0, 0]), (n, Y, 1)),
        "scene_type": np.array([1, -1], np.int8), "problem_type": np.array([2, 0], np.int8),
        "problem_index": np.array([5, 9]),
    }
    a["cuboid_centers"][0, :2] = [[0.5, 0, 0.2], [0.6, 0.1, 0.3]]
    a["cuboid_dims"][0, :2] = [[0.1, 0.2, 0.3], [0.05, 0.05, 0.05]]
    a["cylinder_centers"][1, 0] = [0.4, -0.2, 0.1]
    a["cylinder_radii"][1, 0], a["cylinder_heights"][1, 0] = 0.05, 0.2
    with h5py.File(path, "w") as f:
        for k, v in a.items():
            f.create_dataset(k, data=v)
        f.attrs["format"] = "socdiff.testset/1"
        f.attrs["rule"] = rule
        f.attrs["scene_types"] = json.dumps(["tabletop", "cubby", "merged_cubby", "dresser"])
        f.attrs["problem_types"] = json.dumps(["task_oriented", "neutral_start", "neutral_goal"])
    return a


def test_load_testset_layout(tmp_path):
    a = _write_testset(tmp_path / "hybrid.h5", "hybrid")
    path = ev.resolve_set("hybrid", tmp_path)
    specs = ev.load_problems(path)
    assert len(specs) == 2 and all(s.goal_q is None for s in specs)
    s0, s1 = specs
    assert (s0.scene_type, s0.problem_type, s0.num_cuboids, s0.num_cylinders) == ("cubby", "neutral_goal", 2, 0)
    assert (s1.scene_type, s1.extra["scene_family"], s1.problem_type, s1.num_cylinders) == (
        "tabletop", "toy", "task_oriented", 1)
    np.testing.assert_allclose(s0.goal_position, a["goal_position"][0], atol=1e-7)
    np.testing.assert_allclose(s0.cuboid_dims, a["cuboid_dims"][0, :2], atol=1e-7)
    assert s1.cylinder_radii[0] == pytest.approx(0.05) and s0.extra["problem_index"] == 5
    with_q = ev.load_problems(path, 1, use_goal_q=True)
    assert len(with_q) == 1
    np.testing.assert_allclose(with_q[0].goal_q, a["hybrid_solutions"][0, -1], atol=1e-6)  # revised set: hybrid's
    _write_testset(tmp_path / "global.h5", "global")
    np.testing.assert_allclose(ev.load_problems(tmp_path / "global.h5", use_goal_q=True)[0].goal_q,
                               a["global_solutions"][0, -1], atol=1e-6)
    from socdiff_jax.cli import InputError

    with pytest.raises(InputError, match="both.h5"):
        ev.resolve_set("both", tmp_path)


def test_cli_end_to_end_with_fake_planner(specs, tmp_path, monkeypatch, capsys):
    from socdiff_jax import cli, planner

    io.save_problem_set(specs, tmp_path / "set.jsonl")

    class CliFake(FakePlanner):
        def __init__(self, model_dir=None, cfg=None, **kw):
            super().__init__()
            self.schedule = type("S", (), {"T": 256})()
            assert cfg.guidance.K == 4 and cfg.guidance.start == "off"  # --mode off

    monkeypatch.setattr(planner, "Planner", CliFake)
    argv = ["evaluate", "--set", str(tmp_path / "set.jsonl"), "--out", str(tmp_path / "ev"), "--chunk", "3",
            "--k", "4", "--mode", "off", "--no-progress"]
    assert cli.main(argv) == 0
    text = capsys.readouterr().out
    assert "| all | 4 | 75.00 | 25.00 |" in text
    assert json.loads((tmp_path / "ev" / "summary.json").read_text())["meta"]["set"] == "set"
    argv_i = argv[:4] + [str(tmp_path / "ev_i")] + argv[5:] + ["--interleave"]
    assert cli.main(argv_i) == 0
    assert json.loads((tmp_path / "ev_i" / "summary.json").read_text())["meta"]["interleave"] is True
    assert cli.main(["evaluate", "--set", "global", "--testsets-dir", str(tmp_path)]) == cli.EXIT_BAD_INPUT
    with pytest.raises(SystemExit):
        cli.main(["evaluate", "--set", "x", "--mode", "single:x"])
    # --worker I/N: two commands share one folder and together plan every chunk
    argv_w = argv[:4] + [str(tmp_path / "ev_w")] + argv[5:]
    assert cli.main(argv_w + ["--worker", "0/2"]) == 0
    assert not json.loads((tmp_path / "ev_w" / "summary.json").read_text())["complete"]
    assert cli.main(argv_w + ["--worker", "1/2"]) == 0
    s_w = json.loads((tmp_path / "ev_w" / "summary.json").read_text())
    assert s_w["complete"] and s_w["workers"] == 2
    assert [r["worker"] for r in ev.read_results(tmp_path / "ev_w")] == [[0, 2]] * 3 + [[1, 2]]  # chunks of 3
    for bad in ("2/2", "x", "1/0"):
        with pytest.raises(SystemExit):
            cli.main(argv_w + ["--worker", bad])


def test_cli_variant_names_the_planner_config(specs, tmp_path, monkeypatch):
    from socdiff_jax import cli, planner

    io.save_problem_set(specs, tmp_path / "set.jsonl")
    seen = []

    class CliFake(FakePlanner):
        def __init__(self, model_dir=None, cfg=None, **kw):
            super().__init__()
            self.schedule = type("S", (), {"T": 256})()
            self.cfg = cfg  # evaluate() reads the guidance step's space from planner.cfg
            seen.append(cfg)

    monkeypatch.setattr(planner, "Planner", CliFake)
    base = ["evaluate", "--set", str(tmp_path / "set.jsonl"), "--chunk", "2", "--k", "4", "--no-progress"]
    assert cli.main(base + ["--out", str(tmp_path / "v"), "--variant", "fixed:32+rad%norm", "--w", "0.05"]) == 0
    g = seen[-1].guidance
    assert (g.K, g.start, g.step_space, g.w) == (4, 32, "radians", 0.05) and seen[-1].costs.apply_normalization
    meta = json.loads((tmp_path / "v" / "summary.json").read_text())["meta"]
    assert meta["variant"] == "fixed:32+rad%norm"
    assert cli.main(base + ["--out", str(tmp_path / "d")]) == 0  # no --variant: meta has none, as before
    assert "variant" not in json.loads((tmp_path / "d" / "summary.json").read_text())["meta"]
    # the default step is in radians (session 14) and the folder says so; --step-space model is the old reading,
    # whose folders carry no step_space (the committed ones resume)
    assert seen[-1].guidance.step_space == "radians"
    assert json.loads((tmp_path / "d" / "run.json").read_text())["meta"]["step_space"] == "radians"
    # the default scale is guidance.DEFAULT_W (session 18) and the folder records it; a variant keeps the paper's
    # w = 0.1, so a folder an older CLI wrote with "--variant dynamic+rad" (meta w 0.1) still resumes
    assert seen[-1].guidance.w == guidance.DEFAULT_W
    assert json.loads((tmp_path / "d" / "run.json").read_text())["meta"]["w"] == guidance.DEFAULT_W
    assert cli.main(base + ["--out", str(tmp_path / "r"), "--variant", "dynamic+rad"]) == 0
    assert seen[-1].guidance.w == 0.1 and json.loads((tmp_path / "r" / "run.json").read_text())["meta"]["w"] == 0.1
    assert cli.main(base + ["--out", str(tmp_path / "r"), "--variant", "dynamic+rad", "--w", "0.1"]) == 0  # resumes
    assert cli.main(base + ["--out", str(tmp_path / "r"), "--variant", "dynamic+rad", "--w", "0.05"]) \
        == cli.EXIT_BAD_INPUT  # another scale: no resume
    assert cli.main(base + ["--out", str(tmp_path / "m"), "--step-space", "model"]) == 0
    assert seen[-1].guidance.step_space == "model"
    assert "step_space" not in json.loads((tmp_path / "m" / "run.json").read_text())["meta"]
    assert cli.main(base + ["--out", str(tmp_path / "d"), "--step-space", "model"]) == cli.EXIT_BAD_INPUT  # no resume
    assert cli.main(base + ["--out", str(tmp_path / "z"), "--variant", "dynamic", "--step-space", "model"]) \
        == cli.EXIT_BAD_INPUT
    assert cli.main(base + ["--out", str(tmp_path / "x"), "--variant", "dynamic%nrm"]) == cli.EXIT_BAD_INPUT
    assert cli.main(base + ["--out", str(tmp_path / "y"), "--variant", "dynamic", "--mode", "off"]) == cli.EXIT_BAD_INPUT


def test_cli_steps_respaces_the_chain_with_the_detector_scaled(specs, tmp_path, monkeypatch):
    from socdiff_jax import cli, planner

    io.save_problem_set(specs, tmp_path / "set.jsonl")
    seen = []

    class CliFake(FakePlanner):
        respaced = planner.Planner.respaced  # the real respacing, building this fake again
        _checker_factory = None

        def __init__(self, model_dir=None, cfg=None, model=None, **kw):
            super().__init__()
            self.schedule = type("S", (), {"T": 256})()
            self.cfg, self.model = cfg, model if model is not None else object()
            seen.append(self)

    monkeypatch.setattr(planner, "Planner", CliFake)
    base = ["evaluate", "--set", str(tmp_path / "set.jsonl"), "--chunk", "2", "--k", "4", "--no-progress"]
    assert cli.main(base + ["--out", str(tmp_path / "s32"), "--steps", "32"]) == 0
    g0, g = seen[-2].cfg.guidance, seen[-1].cfg.guidance
    assert g0.sample_steps == 0 and g.sample_steps == 32
    assert seen[-1].model is seen[-2].model  # the loaded model reused for the respaced chain
    assert g.gamma == pytest.approx(g0.gamma ** 8) and g.epsilon_rel == pytest.approx(g0.epsilon_rel * 8)
    meta = json.loads((tmp_path / "s32" / "summary.json").read_text())["meta"]
    assert (meta["T"], meta["chain_steps"]) == (256, 32) and meta["gamma"] == pytest.approx(g0.gamma ** 8)
    # another chain length does not resume the folder; the model's T is the default chain
    assert cli.main(base + ["--out", str(tmp_path / "s32"), "--steps", "64"]) == cli.EXIT_BAD_INPUT
    assert cli.main(base + ["--out", str(tmp_path / "s256"), "--steps", "256"]) == 0
    assert seen[-1].cfg.guidance.sample_steps == 0
    assert "chain_steps" not in json.loads((tmp_path / "s256" / "summary.json").read_text())["meta"]
    n = len(seen)
    for bad in (["--steps", "1"], ["--steps", "257"], ["--steps", "32", "--start", "40"],
                ["--steps", "32", "--variant", "dynamic+steps:64"]):
        assert cli.main(base + ["--out", str(tmp_path / "bad")] + bad) == cli.EXIT_BAD_INPUT, bad
    assert not (tmp_path / "bad").exists() and len(seen) - n <= 4  # refused before any chunk was planned
    # a fixed start within the chain's steps is fine
    assert cli.main(base + ["--out", str(tmp_path / "f"), "--steps", "32", "--start", "20"]) == 0
    assert seen[-1].cfg.guidance.start == 20 and seen[-1].cfg.guidance.sample_steps == 32
    # --ik-device: the config field, kept through the respacing, and recorded in the call's "how"
    from socdiff_jax.commands import plan as plan_cmd

    assert plan_cmd.IK_DEVICES == planner.IK_DEVICES
    assert cli.main(base + ["--out", str(tmp_path / "ik"), "--steps", "32", "--ik-device", "cpu"]) == 0
    assert seen[-1].cfg.ik_device == "cpu" and seen[-1].cfg.guidance.sample_steps == 32
    assert json.loads((tmp_path / "ik" / "run.json").read_text())["calls"][-1]["how"]["ik_device"] == "cpu"
    assert cli.main(base + ["--out", str(tmp_path / "ik"), "--steps", "32"]) == 0  # resumes with the IK elsewhere
    with pytest.raises(SystemExit):
        cli.main(base + ["--out", str(tmp_path / "ik"), "--ik-device", "gpu"])
    # --check-workers: the config field (how, not what: the folder resumes across it)
    assert cli.main(base + ["--out", str(tmp_path / "ik"), "--steps", "32", "--check-workers", "2"]) == 0
    assert seen[-1].cfg.check_workers == 2 and seen[-1].cfg.ik_device == "auto"
    assert json.loads((tmp_path / "ik" / "run.json").read_text())["calls"][-1]["how"]["check_workers"] == 2
    assert cli.main(base + ["--out", str(tmp_path / "bad"), "--check-workers", "-1"]) == cli.EXIT_BAD_INPUT
    with pytest.raises(SystemExit):
        cli.main(base + ["--out", str(tmp_path / "bad"), "--check-workers", "many"])
    # by default "auto" (a real planner's count on this machine goes beside it: test_planner's auto test; this
    # fake has no check_workers_count, so none is recorded)
    assert cli.main(base + ["--out", str(tmp_path / "ik"), "--steps", "32"]) == 0
    assert seen[-1].cfg.check_workers == "auto"
    how = json.loads((tmp_path / "ik" / "run.json").read_text())["calls"][-1]["how"]
    assert how["check_workers"] == "auto" and "check_workers_used" not in how
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow  # ~75 s on 2 loaded cores: compiling the vmapped chain dominates
def test_real_planner_tiny_model(tmp_path):
    from tiny_model import tiny_loaded_model

    from socdiff_jax import guidance, planner

    K, Ht, T = 4, 8, 8
    tiny = tiny_loaded_model(Ht, T)
    cfg = planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=K, clip_x0=True, start=T), horizon=Ht)
    p = planner.Planner(cfg=cfg, model=tiny)
    specs = []
    for j, d in enumerate((0.5, -0.4)):
        goal = panda.NEUTRAL.copy()
        goal[0] += d
        pos, quat = io.right_gripper_pose(goal)
        specs.append(io.ProblemSpec(
            scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(), goal_position=pos,
            goal_quat_wxyz=quat, goal_q=goal, target_volume=io.default_target_volume(pos, quat),
            cuboid_centers=np.array([[0.45, 0.3 * (-1) ** j, 0.45]]), cuboid_dims=np.full((1, 3), 0.15),
            cuboid_quats=np.array([[1.0, 0, 0, 0]])))
    s = ev.evaluate(specs, p, jax.random.PRNGKey(1), tmp_path, chunk=2, progress=False, save_trajectories=True)
    recs = ev.read_results(tmp_path)
    assert s["complete"] and len(recs) == 2 and recs[0]["compiled"]  # the first chunk traced the chain
    for spec, r in zip(specs, recs):
        w = np.asarray(r["trajectory"])
        assert w.shape == (Ht, 7)
        np.testing.assert_allclose(w[-1], spec.goal_q, atol=1e-5)  # goal inpainted: pose error ~0
        assert r["within_1cm"] and r["orientation_error_deg"] < 0.1
        # independent re-check of the chosen trajectory with a fresh MuJoCo checker
        tr = MeshChecker(io.scene_from_spec(spec)).check_trajectory(w)
        assert r["success_paper"] == (tr.collision_free and tr.self_collision_free)
        assert r["planner_success"] == tr.valid
    assert s["overall"]["plan_time_s"]["excluded_compiling"] == 2


def test_wild_trajectory_check_is_capped(specs):
    rng = np.random.default_rng(0)
    wild = panda.NEUTRAL + rng.uniform(-300, 300, size=(H, 7))  # an untrained model's hundreds of radians
    r = ev.score_trajectory(specs[0], wild)
    assert r["num_checked_configurations"] <= ev.MAX_CHECKED_CONFIGS + H and r["check_resolution_rad"] > 0.05
    assert not r["within_joint_limits"] and not r["success_mpinets"]
    r = ev.score_trajectory(specs[0], CASES[0][3])  # an ordinary one keeps the default step
    assert r["check_resolution_rad"] == 0.05 and r["success_mpinets"]


def test_pipelined_evaluation_equals_plain(reference_run, specs, tmp_path):
    """launch/finish planners: chunk c+1 is launched before chunk c is finished; same records."""
    _, ref_summary, ref_planner = reference_run
    p = PipelinedFake()
    s = ev.evaluate(specs, p, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "fake"})
    assert [e[0] for e in p.events] == ["launch", "launch", "finish", "finish"]
    assert p.events[1][1] != p.events[2][1]  # the second launch precedes the first finish
    assert [ids for ids, _ in p.calls] == [ids for ids, _ in ref_planner.calls]
    for a, b in zip(p.calls, ref_planner.calls):
        np.testing.assert_array_equal(a[1], b[1])  # the same per-chunk keys
    assert s["overall"]["success_paper_pct"] == ref_summary["overall"]["success_paper_pct"]
    ref_recs = ev.read_results(reference_run[0])
    recs = ev.read_results(tmp_path)
    keys = ("index", "digest", "success_paper", "success_mpinets", "start_step")
    assert [{k: r.get(k) for k in keys} for r in recs] == [{k: r.get(k) for k in keys} for r in ref_recs]



def test_bucket_order_groups_like_scenes_and_keeps_indices(reference_run, specs, tmp_path):
    def with_boxes(spec, n):
        z = np.zeros((n, 3))
        return spec.replace(cuboid_centers=z, cuboid_dims=z + 0.1, cuboid_quats=np.tile([1.0, 0, 0, 0], (n, 1)))

    synth = [with_boxes(specs[0], n) for n in (9, 1, 17, 2, 8)]
    assert ev.bucket_order(synth, 8) == [1, 3, 4, 0, 2]  # buckets 16, 8, 24, 8, 8 -> stable by bucket
    # the fixture's specs reordered so that chunks change: the box-less ones first
    order = ev.bucket_order([with_boxes(s, 9 if i % 2 == 0 else 1) for i, s in enumerate(specs)], 8)
    assert order == [1, 3, 0, 2]
    p = FakePlanner()
    boxed = [with_boxes(s, 9 if i % 2 == 0 else 1) for i, s in enumerate(specs)]
    s = ev.evaluate(boxed, p, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, order_bucket=8)
    by_id = {c[0]: i for i, c in enumerate(CASES)}
    assert [by_id[cid] for ids, _ in p.calls for cid in ids] == order
    recs = ev.read_results(tmp_path)
    assert sorted(r["index"] for r in recs) == list(range(len(specs)))
    assert [r["index"] for r in recs if r["chunk"] == 0] == [1, 3]
    assert s["meta"]["order_bucket"] == 8


def test_interleaved_order_prefixes_are_spread():
    order = ev.interleaved_order(8)
    assert order == [0, 4, 2, 6, 1, 5, 3, 7]
    for total in (1, 5, 100, 1800):
        o = ev.interleaved_order(total)
        assert sorted(o) == list(range(total))
    o = ev.interleaved_order(1800)
    # a family-ordered set (first half one family, second half another): every prefix keeps the mix
    for n in (16, 100, 256):
        share = np.mean(np.asarray(o[:n]) < 900)
        assert abs(share - 0.5) < 0.1, (n, share)


def test_interleave_with_buckets_sorts_within_blocks_and_resume_checks_it(specs, tmp_path):
    def with_boxes(spec, n):
        z = np.zeros((n, 3))
        return spec.replace(cuboid_centers=z, cuboid_dims=z + 0.1, cuboid_quats=np.tile([1.0, 0, 0, 0], (n, 1)))

    synth = [with_boxes(specs[0], n) for n in (9, 1, 17, 2, 8, 1, 1, 9)]  # buckets 16 8 24 8 8 8 8 16
    plain = ev.interleaved_order(8)  # [0, 4, 2, 6, 1, 5, 3, 7]
    assert ev.evaluation_order(synth, 0, True) == plain
    # blocks of block_chunks * chunk = 4: [0,4,2,6] -> buckets 16 8 24 8 -> [4,6,0,2]; [1,5,3,7] -> [1,5,3,7]
    assert ev.evaluation_order(synth, 8, True, block_chunks=2, chunk=2) == [4, 6, 0, 2, 1, 5, 3, 7]
    assert ev.evaluation_order(synth, 8, False) == ev.bucket_order(synth, 8)
    p = FakePlanner()
    s = ev.evaluate(specs, p, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, interleave=True)
    by_id = {c[0]: i for i, c in enumerate(CASES)}
    assert [by_id[cid] for ids, _ in p.calls for cid in ids] == ev.interleaved_order(len(specs))
    assert s["meta"]["interleave"] is True
    with pytest.raises(ValueError, match="would mix runs"):
        ev.evaluate(specs, p, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False)


def test_record_keeps_the_unguided_u_prefix():
    """u_prefix = U_t for t = T .. start (what the detector saw), t = T first; whole curve if never fired."""
    from socdiff_jax.evaluate import u_prefix_of as _u_prefix

    u = np.arange(1, 257, dtype=np.float64)  # U_t = t (index t - 1)
    assert _u_prefix(u, 250) == [256.0, 255.0, 254.0, 253.0, 252.0, 251.0, 250.0]
    assert len(_u_prefix(u, 0)) == 256 and _u_prefix(u, 0)[0] == 256.0
    assert _u_prefix(np.zeros(256), 10) is None and _u_prefix(None, 10) is None


def test_start_is_warmup_flags_flat_prefixes_only():
    from socdiff_jax.evaluate import start_is_warmup

    assert start_is_warmup([1.0] * 30, 227) is True
    assert start_is_warmup([1.0, 1.0005, 1.2] + [1.0] * 20, 233) is False
    assert start_is_warmup(None, 227) is None and start_is_warmup([1.0], 0) is None


def test_named_sets_resolve_from_any_directory_and_by_build_name(tmp_path, monkeypatch):
    """The shipped sets are found outside the checkout, and a bare build name (v2) means data/testsets/v2."""
    from socdiff_jax.cli import InputError

    monkeypatch.chdir(tmp_path)
    repo = pathlib.Path(ev.__file__).resolve().parents[1]
    assert ev.resolve_set("both") == repo / "data" / "testsets" / "v2" / "both.h5"  # the default build
    assert ev.resolve_set("hybrid", "v1") == repo / "data" / "testsets" / "v1" / "hybrid.h5"
    (tmp_path / "mine").mkdir()
    _write_testset(tmp_path / "mine" / "global.h5", "global")  # the working directory comes first
    assert ev.resolve_set("global", "mine") == pathlib.Path("mine") / "global.h5"
    with pytest.raises(InputError, match="also looked for"):
        ev.resolve_set("both", "no_such_build")


def test_workers_split_chunks_and_together_equal_one_run(reference_run, specs, tmp_path):
    """worker (i, n): each plans chunks c % n == i; the union is the single run's records."""
    ref_out, ref, ref_planner = reference_run
    stale, fresh = tmp_path / ".results_0009.jsonl.old.tmp", tmp_path / ".results_0008.jsonl.live.tmp"
    for p in (stale, fresh):
        p.write_text("x")
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    w0, w1 = FakePlanner(), FakePlanner()
    s0 = ev.evaluate(specs, w0, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "fake"},
                     worker=(0, 2))
    assert not stale.exists() and fresh.exists()  # another worker's file in flight is left alone
    assert [ids for ids, _ in w0.calls] == [ids for ids, _ in ref_planner.calls][0::2]
    assert not s0["complete"] and s0["workers"] == 2
    s1 = ev.evaluate(specs, w1, jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"set": "fake"},
                     worker=(1, 2))
    assert [ids for ids, _ in w1.calls] == [ids for ids, _ in ref_planner.calls][1::2]
    for (_, k), (_, k_ref) in zip(w1.calls, ref_planner.calls[1::2]):
        np.testing.assert_array_equal(k, k_ref)  # chunk c keeps its key fold_in(key, c)
    got = ev.read_results(tmp_path)
    assert all(r["worker"] == [r["chunk"] % 2, 2] for r in got)
    assert [{k: v for k, v in r.items() if k != "worker"} for r in got] == ev.read_results(ref_out)
    assert _strip(s1) == _strip(ref) and s1["complete"]


@pytest.mark.parametrize("bad", [(2, 2), (-1, 2), (0, 0)])
def test_bad_worker_is_refused(specs, tmp_path, bad):
    with pytest.raises(ValueError, match="worker"):
        ev.evaluate(specs, FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, worker=bad)


def test_a_folder_resumed_on_another_card_says_its_cards(specs, tmp_path):
    """A folder whose calls ran on two cards: the summary lists both (its plan times mix them); one card, no list."""
    import json

    s = ev.evaluate(specs[:2], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4})
    assert "cards" not in s and "- cards:" not in (tmp_path / "summary.md").read_text()
    run = json.loads((tmp_path / "run.json").read_text())
    run["calls"][0]["card"] = "NVIDIA H200"  # as if the first call had planned on an H200
    (tmp_path / "run.json").write_text(json.dumps(run))
    s = ev.evaluate(specs[:4], FakePlanner(), jax.random.PRNGKey(0), tmp_path, chunk=2, progress=False, meta={"k": 4})
    assert s["cards"] == ["NVIDIA H200", s["card"]]
    md = (tmp_path / "summary.md").read_text()
    assert f"- cards: this folder's calls planned on NVIDIA H200, {s['card']}" in md
    assert ev.folder_cards(tmp_path / "missing") == []


def test_save_problem_subset_returns_the_sources_digests_and_refuses_a_bad_read_back(specs, tmp_path, monkeypatch):
    sub = list(specs)[::-1]  # another order than the source's: the digests follow the written order
    digests = ev.save_problem_subset(sub, tmp_path / "sub.jsonl")
    assert digests == [ev.problem_digest(s) for s in sub]
    assert [ev.problem_digest(s) for s in ev.load_problems(tmp_path / "sub.jsonl")] == digests
    real = io.save_problem_set
    monkeypatch.setattr(io, "save_problem_set", lambda s, p: real(list(s)[1:], p))  # a writer that drops one
    with pytest.raises(ValueError, match="do not read back with their source digests"):
        ev.save_problem_subset(sub, tmp_path / "bad.jsonl")
