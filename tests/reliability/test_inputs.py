"""Bad input through the CLI: exit 3, a message naming the file and the field, nothing written.

Layer: `socdiff check / plan / train / evaluate` run in-process (conftest.run_cli), so any
exception other than InputError fails the test (a traceback would have reached the user).
tests/test_scene_io.py covers the library messages of single malformed fields; here the cases
are whole-file corruptions, type confusions, infeasible problems (collisions, unreachable
goals), trajectories, model directories and training / test-set data files.
"""
from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest

from socdiff_jax import cli
from socdiff_jax.robot import panda

from .conftest import EXAMPLE, TINY_T, run_cli, straight_line, write_json
from json_edit import DELETE as _DELETE, set_path as _set  # shared by the input tests



def _assert_bad_input(rc, out, err, *needles):
    assert rc == cli.EXIT_BAD_INPUT, (rc, out, err)
    assert "Traceback" not in err and "error:" in err, err
    for n in needles:
        assert n in err, (n, err)


# ----------------------------------------------------------------------------- problem files

# (field path, value, text the message must contain) beyond tests/test_scene_io.py's cases
PROBLEM_CASES = [
    ("format", _DELETE, "'format': missing"),
    ("scene_type", _DELETE, "'scene_type': missing"),
    ("scene_type", 3, "'scene_type': expected str"),
    ("problem_type", ["task_oriented"], "'problem_type': expected str"),
    ("start", "0,0,0,0,0,0,0", "'start': expected list"),
    ("start", [[0.0] * 7], "'start': expected shape 7"),
    ("start", ["a"] * 7, "'start': not numeric"),
    ("start", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, float("inf")], "'start': contains NaN or inf"),
    ("start", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, None], "'start'"),
    ("start", [0.0, 3.0, 0.0, -1.0, 0.0, 1.0, 0.0], "'start': joint 2"),
    ("goal", _DELETE, "'goal': missing"),
    ("goal", [1, 2, 3], "'goal': expected dict"),
    ("goal.pose", "up", "'goal.pose': expected dict"),
    ("goal.pose.position", _DELETE, "'goal.pose.position': missing"),
    ("goal.pose.position", [0.5, float("nan"), 0.3], "'goal.pose.position': contains NaN"),
    ("goal.pose.quaternion_wxyz", [0.0, 0.0, 0.0, 0.0], "'goal.pose.quaternion_wxyz': quaternion norm 0"),
    ("goal.pose.quaternion_wxyz", [float("nan"), 0.0, 0.0, 1.0], "'goal.pose.quaternion_wxyz': contains NaN"),
    ("goal.pose.quaternion_wxyz", [2.0, 0.0, 0.0, 0.0], "'goal.pose.quaternion_wxyz': quaternion norm 2"),
    ("goal.pose.quaternion_wxyz", [1.0, 0.0, 0.0], "'goal.pose.quaternion_wxyz': expected shape 4"),
    ("goal.q", [0.0] * 7, "'goal.q': joint 4"),
    ("goal.q", [float("nan")] * 7, "'goal.q': contains NaN"),
    ("target_volume", "cube", "'target_volume': expected an object"),
    ("target_volume.center", _DELETE, "'target_volume.center': missing"),
    ("target_volume.quaternion_wxyz", [0.0, 0.0, 0.5, 0.0], "'target_volume.quaternion_wxyz': quaternion norm"),
    ("negative_volumes", {"center": [0, 0, 0]}, "'negative_volumes': expected list"),
    ("negative_volumes", [7], "'negative_volumes[0]': expected an object"),
    ("obstacles", [], "'obstacles': expected dict"),
    ("obstacles.cuboids.0", 5, "'obstacles.cuboids[0]': expected an object"),
    ("obstacles.cuboids.0.center", [1e400, 0, 0], "'obstacles.cuboids[0].center': contains NaN or inf"),
    ("obstacles.cuboids.0.dims", [-0.1, 0.1, 0.1], "'obstacles.cuboids[0].dims': negative size"),
    ("obstacles.cuboids.1.quaternion_wxyz", [1.0, 1.0, 0.0, 0.0], "'obstacles.cuboids[1].quaternion_wxyz'"),
    ("obstacles.cylinders", [{"center": [0, 0, 0], "radius": [0.1], "height": 0.2}],
     "'obstacles.cylinders[0].radius': expected shape scalar"),
    ("obstacles.cylinders", ["pipe"], "'obstacles.cylinders[0]': expected an object"),
]


@pytest.mark.parametrize("path, value, expect", PROBLEM_CASES, ids=[f"{c[0]}={str(c[1])[:20]}" for c in PROBLEM_CASES])
def test_malformed_problem_field_exits_3(tmp_path, problem_dict, trajectory_file, path, value, expect):
    _set(problem_dict, path, value)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(problem_dict))  # json writes NaN / Infinity literals, as other writers may
    _assert_bad_input(*run_cli(["check", f, trajectory_file]), str(f), expect)


WHOLE_FILE_CASES = [
    ("empty", b"", "not valid JSON"),
    ("truncated", None, "not valid JSON"),
    ("null", b"null", "expected a JSON object"),
    ("list", b"[1, 2, 3]", "expected a JSON object"),
    ("binary", bytes(range(256)), "not UTF-8"),
    ("latin1", '{"format": "caf\u00e9"}'.encode("latin-1"), "not UTF-8"),
    ("deep", b"[" * 200_000 + b"]" * 200_000, "not valid JSON"),
    ("nan_literal", b'{"format": NaN}', "'format': expected str"),
]


@pytest.mark.parametrize("name, content, expect", WHOLE_FILE_CASES, ids=[c[0] for c in WHOLE_FILE_CASES])
def test_corrupt_problem_file_exits_3(tmp_path, problem_dict, trajectory_file, name, content, expect):
    f = tmp_path / f"{name}.json"
    if content is None:
        text = json.dumps(problem_dict)
        content = text[: len(text) // 2].encode()
    f.write_bytes(content)
    _assert_bad_input(*run_cli(["check", f, trajectory_file]), str(f), expect)


def test_missing_or_folder_problem_path_exits_3(tmp_path, trajectory_file):
    _assert_bad_input(*run_cli(["check", tmp_path / "nope.json", trajectory_file]), "no such file")
    _assert_bad_input(*run_cli(["check", tmp_path, trajectory_file]), "is a folder")


def test_problem_set_hdf5_with_mismatched_rows_exits_3(tmp_path, problem_dict):
    from socdiff_jax.scene import io

    spec = io.spec_from_dict(problem_dict)
    f = tmp_path / "set.h5"
    io.save_problem_set([spec, spec], f)
    with h5py.File(f, "a") as h:
        del h["goal_position"]
        h["goal_position"] = np.zeros((1, 3))  # one row for two problems
    with pytest.raises(cli.InputError, match="goal_position"):
        io.load_problem_set(f)
    with h5py.File(f, "a") as h:
        del h["goal_position"]
        h["goal_position"] = np.zeros((2, 3))
        h["num_cuboids"][0] = 99  # more obstacles than the padded arrays hold
    with pytest.raises(cli.InputError, match=r"num_cuboids\[0\]"):
        io.load_problem_set(f)
    raw = f.read_bytes()
    f.write_bytes(raw[: len(raw) // 3])  # torn
    with pytest.raises(cli.InputError, match=str(f)):
        io.load_problem_set(f)


# ----------------------------------------------------------------------------- infeasible problems


def _gripper_box(q, side=0.2):
    """A cuboid (centre, dims, quat) around the right_gripper of configuration q."""
    from socdiff_jax.scene import io

    p, _ = io.right_gripper_pose(np.asarray(q, float))
    return {"center": p.tolist(), "dims": [side] * 3, "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]}


def _plan(tmp_path, problem, model_dir, *extra):
    f = write_json(tmp_path / "p.json", problem)
    out = tmp_path / "plan.json"
    res = run_cli(["plan", f, "--out", out, "--model", model_dir, "--k", 4, *extra])
    return res, out


def test_start_in_collision_exits_3(tmp_path, problem_dict, tiny_model_dir):
    from socdiff_jax.check import MeshChecker, report
    from socdiff_jax.scene import io

    problem_dict["obstacles"]["cuboids"].append(_gripper_box(problem_dict["start"]))
    # the independent check: MuJoCo says the start collides
    spec = io.spec_from_dict(problem_dict)
    assert not MeshChecker(report.problem_fields(spec)["scene"]).config_report(spec.start[None])["env_free"][0]
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    _assert_bad_input(rc, out, err, "field 'start'", "collides with the scene")
    assert not written.exists()


def test_goal_q_in_collision_exits_3(tmp_path, problem_dict, tiny_model_dir):
    problem_dict["obstacles"]["cuboids"].append(_gripper_box(problem_dict["goal"]["q"]))
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    _assert_bad_input(rc, out, err, "field 'goal.q'", "collides with the scene")
    assert not written.exists()


def test_self_colliding_start_exits_3(tmp_path, problem_dict, tiny_model_dir):
    from socdiff_jax.check import MeshChecker

    q = np.zeros(7)
    q[3] = panda.JOINT_LIMITS[3, 1]  # within limits; the wrist folds into link5 (tests/test_check_mesh.py)
    assert not MeshChecker(None).config_report(q[None])["self_free"][0]
    problem_dict["start"] = q.tolist()
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    _assert_bad_input(rc, out, err, "field 'start'", "collides with itself")
    assert not written.exists()


def test_goal_beyond_reach_exits_3(tmp_path, problem_dict, tiny_model_dir):
    problem_dict["goal"] = {"pose": {"position": [1.5, 0.0, 0.3], "quaternion_wxyz": [0.0, 1.0, 0.0, 0.0]}}
    del problem_dict["target_volume"]
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    _assert_bad_input(rc, out, err, "field 'goal.pose.position'", "beyond the arm's reach")
    assert not written.exists()


def test_reach_bound_holds_for_random_configurations():
    """Monte Carlo reference: no configuration within the limits puts the gripper past reach_bound."""
    from socdiff_jax.scene import io

    origin, radius = io.reach_bound()
    rng = np.random.default_rng(0)
    q = rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (5000, 7))
    p = io.forward_kinematics_np(q)[:, panda.FRAME_INDEX["right_gripper"], :3, 3]
    d = np.linalg.norm(p - origin, axis=1)
    assert d.max() <= radius and d.max() > 0.8 * radius  # a bound, and not a vacuous one


@pytest.mark.slow  # IK compiles (~20-40 s on 2 loaded cores)
def test_goal_pose_ik_cannot_reach_exits_3(tmp_path, problem_dict, tiny_model_dir):
    # 0.97 m straight above the shoulder: inside the triangle-inequality bound (1.086 m), but the
    # arm cannot straighten (joint 4 <= -0.07 rad), so IK has no exact solution.
    problem_dict["goal"] = {"pose": {"position": [0.0, 0.0, 1.30], "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]}}
    del problem_dict["target_volume"]
    problem_dict["obstacles"] = {}
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    _assert_bad_input(rc, out, err, "field 'goal.pose'", "IK found no configuration")
    assert not written.exists()


@pytest.mark.parametrize("opt, value, expect", [
    ("--k", 0, "--k"), ("--lam", 0, "--lam"), ("--lam", "nan", "--lam"), ("--w", "inf", "--w"),
    ("--seed", -1, "--seed"), ("--seed", 2**70, "--seed"),
])
def test_plan_options_that_cannot_plan_exit_3(tmp_path, problem_dict, tiny_model_dir, opt, value, expect):
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir, opt, value)
    _assert_bad_input(rc, out, err, expect)
    assert not written.exists()


def test_plan_out_is_a_folder_exits_3(tmp_path, problem_dict, tiny_model_dir):
    f = write_json(tmp_path / "p.json", problem_dict)
    _assert_bad_input(*run_cli(["plan", f, "--out", tmp_path, "--model", tiny_model_dir]), "--out")


def test_plan_bad_variant_exits_3(tmp_path, problem_dict, tiny_model_dir):
    f = write_json(tmp_path / "p.json", problem_dict)
    base = ["plan", f, "--out", tmp_path / "o.json", "--model", tiny_model_dir, "--k", 4]
    _assert_bad_input(*run_cli(base + ["--variant", "dynamic%nrm"]), "--variant", "unknown cost variant")
    _assert_bad_input(*run_cli(base + ["--variant", "dynamc"]), "--variant")
    _assert_bad_input(*run_cli(base + ["--variant", "dynamic+rad", "--on", "xt"]), "--variant", "--start/--on")
    _assert_bad_input(*run_cli(base + ["--variant", "dynamic", "--step-space", "model"]), "--variant", "--step-space")
    assert not (tmp_path / "o.json").exists()


def test_plan_with_a_variant_writes_its_trajectory(tmp_path, problem_dict, tiny_model_dir):
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir, "--variant", "fixed:3+rad%norm")
    assert rc in (cli.EXIT_OK, 1), (rc, out, err)  # 1: planned, but no candidate passed the check
    d = json.loads(written.read_text())
    assert d["format"] == "socdiff.trajectory/1"
    assert (d["variant"], d["step_space"]) == ("fixed:3+rad%norm", "radians")


def test_plan_steps_respace_the_chain_and_refuse_more_than_the_model_has(tmp_path, problem_dict, tiny_model_dir):
    """--steps S < T plans an S-step chain (the file says so); more than the model's T, fewer than 2, or a
    variant's own steps:N that differs are bad input."""
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir, "--steps", "4", "--start", "off")
    assert rc in (cli.EXIT_OK, 1), (rc, out, err)
    d = json.loads(written.read_text())
    assert (d["chain_steps"], d["model_steps"], d["start_step"]) == (4, TINY_T, 0)
    (rc2, out, err), again = _plan(tmp_path, problem_dict, tiny_model_dir, "--steps", "4", "--start", "off",
                                   "--ik-device", "cpu")  # on this machine the CPU is the default device: the same
    assert rc2 == rc and json.loads(again.read_text())["waypoints"] == d["waypoints"], (rc2, out, err)
    for args, needle in ((["--steps", str(TINY_T + 1)], "exceeds the model's T"), (["--steps", "1"], ">= 2"),
                         (["--steps", "4", "--variant", "off+steps:2"], "differ"),
                         (["--steps", "4", "--start", "5"], "the chain's 4 steps")):
        (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir, *args)
        _assert_bad_input(rc, out, err, needle)


def test_plan_step_space_is_radians_unless_asked_and_the_file_says_which(tmp_path, problem_dict, tiny_model_dir):
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir, "--step-space", "model")
    assert rc in (cli.EXIT_OK, 1), (rc, out, err)
    assert json.loads(written.read_text())["step_space"] == "model"
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    assert json.loads(written.read_text())["step_space"] == "radians"


def test_too_many_obstacles_for_the_planner_exits_3(tmp_path, problem_dict, tiny_model_dir):
    far = {"center": [-3.0, -3.0, 0.0], "dims": [0.01] * 3, "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0]}
    problem_dict["obstacles"]["cuboids"] += [far] * 41
    (rc, out, err), written = _plan(tmp_path, problem_dict, tiny_model_dir)
    _assert_bad_input(rc, out, err, "obstacles.cuboids", "MAX_CUBOIDS")
    assert not written.exists()


# ----------------------------------------------------------------------------- trajectories

TRAJECTORY_CASES = [
    ("no_format", lambda w: {"waypoints": w}, "'format'"),
    ("other_format", lambda w: {"format": "mpinets", "waypoints": w}, "'format'"),
    ("no_waypoints", lambda w: {"format": "socdiff.trajectory/1"}, "'waypoints': missing"),
    ("empty", lambda w: {"format": "socdiff.trajectory/1", "waypoints": []}, "'waypoints'"),
    ("six_joints", lambda w: {"format": "socdiff.trajectory/1", "waypoints": [r[:6] for r in w]}, "'waypoints'"),
    ("ragged", lambda w: {"format": "socdiff.trajectory/1", "waypoints": [w[0], w[1][:3]]}, "'waypoints': not numeric"),
    ("nan", lambda w: {"format": "socdiff.trajectory/1", "waypoints": [w[0], [math.nan] * 7]}, "NaN or inf"),
    ("strings", lambda w: {"format": "socdiff.trajectory/1", "waypoints": [["x"] * 7]}, "not numeric"),
    ("list", lambda w: w, "expected a JSON object"),
    ("far_apart", lambda w: {"format": "socdiff.trajectory/1", "waypoints": [[0.0] * 7, [1e30] * 7]},
     "'waypoints': at --resolution"),
]


@pytest.mark.parametrize("name, make, expect", TRAJECTORY_CASES, ids=[c[0] for c in TRAJECTORY_CASES])
def test_malformed_trajectory_exits_3(tmp_path, problem_dict, name, make, expect):
    p = write_json(tmp_path / "p.json", problem_dict)
    w = straight_line(problem_dict["start"], problem_dict["goal"]["q"]).tolist()
    t = write_json(tmp_path / "t.json", make(w))
    _assert_bad_input(*run_cli(["check", p, t]), str(t), expect)


@pytest.mark.parametrize("res", ["0", "-0.1", "nan", "inf", "1e-12"])
def test_check_resolution_that_cannot_run_exits_3(problem_dict, tmp_path, trajectory_file, res):
    p = write_json(tmp_path / "p.json", problem_dict)
    _assert_bad_input(*run_cli(["check", p, trajectory_file, "--resolution", res]), "--resolution")


def test_out_of_limits_or_one_waypoint_trajectory_is_checked_not_refused(tmp_path, problem_dict):
    """Out-of-limit waypoints are a result (within_joint_limits false, exit 0), not bad input."""
    p = write_json(tmp_path / "p.json", problem_dict)
    w = straight_line(problem_dict["start"], problem_dict["goal"]["q"])
    w[3, 3] = 0.5  # joint 4 upper limit is -0.0698
    t = write_json(tmp_path / "t.json", {"format": "socdiff.trajectory/1", "waypoints": w.tolist()})
    rc, out, err = run_cli(["check", p, t])
    assert rc == 0 and json.loads(out)["within_joint_limits"] is False, err
    t1 = write_json(tmp_path / "t1.json", {"format": "socdiff.trajectory/1", "waypoints": w[:1].tolist()})
    rc, out, err = run_cli(["check", p, t1])
    assert rc == 0 and json.loads(out)["num_waypoints"] == 1, err


# ----------------------------------------------------------------------------- model directories


def _copy_model(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def _npz_rewrite(path, fn):
    with np.load(path) as z:
        flat = {k: z[k] for k in z.files}
    flat = fn(flat)
    with open(path, "wb") as f:
        np.savez(f, **flat)


def _break_config(field, value):
    def fn(d, tmp_path):
        doc = json.loads((d / "config.json").read_text())
        _set(doc, field, value)
        (d / "config.json").write_text(json.dumps(doc))
    return fn


def _truncate(name, frac=0.5):
    def fn(d, tmp_path):
        raw = (d / name).read_bytes()
        (d / name).write_bytes(raw[: int(len(raw) * frac)])
    return fn


def _other_config(d, tmp_path):
    doc = json.loads((d / "config.json").read_text())
    doc["model"]["dims"] = [8, 16, 32]  # the params were written for (8, 16)
    (d / "config.json").write_text(json.dumps(doc))


def _nan_param(d, tmp_path):
    def fn(flat):
        k = min(flat)
        flat[k] = flat[k].copy()
        flat[k].flat[0] = np.nan
        return flat
    _npz_rewrite(d / "params.npz", fn)


def _drop_param(d, tmp_path):
    _npz_rewrite(d / "params.npz", lambda flat: {k: v for k, v in list(flat.items())[1:]})


def _pickled_param(d, tmp_path):
    _npz_rewrite(d / "params.npz", lambda flat: {**flat, "evil": np.array([{"a": 1}], dtype=object)})


MODEL_CASES = [
    ("missing_dir", None, "has no config.json"),
    ("no_config", lambda d, t: (d / "config.json").unlink(), "has no config.json"),
    ("config_not_json", lambda d, t: (d / "config.json").write_text("{"), "cannot read model config"),
    ("config_list", lambda d, t: (d / "config.json").write_text("[]"), "expected a JSON object"),
    ("config_no_model", _break_config("model", _DELETE), "field 'model' missing"),
    ("config_bad_dims", _break_config("model.dims", [8, 15]), "field 'model'"),
    ("config_bad_T", _break_config("diffusion.T", 0), "diffusion.T"),
    ("config_bad_schedule", _break_config("diffusion.kind", "quadratic"), "field 'diffusion'"),
    ("config_bad_betas", _break_config("diffusion.beta_start", -0.1), "betas must lie in (0, 1)"),
    ("config_other_format", _break_config("format", "torch"), "field 'format'"),
    ("no_params", lambda d, t: (d / "params.npz").unlink(), "no params.npz"),
    ("truncated_params", _truncate("params.npz"), "cannot read parameters"),
    ("empty_params", _truncate("params.npz", 0.0), "cannot read parameters"),
    ("other_config", _other_config, "written for another config"),
    ("missing_param", _drop_param, "missing"),
    ("nan_param", _nan_param, "contains NaN or inf"),
    ("pickled_param", _pickled_param, "cannot read parameters"),
]


@pytest.mark.parametrize("name, breaker, expect", MODEL_CASES, ids=[c[0] for c in MODEL_CASES])
def test_bad_model_directory_exits_3(tmp_path, problem_dict, tiny_model_dir, name, breaker, expect):
    d = tmp_path / "model"
    if breaker is not None:
        _copy_model(tiny_model_dir, d)
        breaker(d, tmp_path)
    (rc, out, err), written = _plan(tmp_path, problem_dict, d)
    _assert_bad_input(rc, out, err, expect)
    assert not written.exists()


def test_checkpoint_error_is_both_input_and_value_error(tmp_path):
    from socdiff_jax import checkpoint

    with pytest.raises(cli.InputError):
        checkpoint.load_model(tmp_path / "nothing")
    with pytest.raises(ValueError):  # older callers catch ValueError
        checkpoint.load_model(tmp_path / "nothing")


# ----------------------------------------------------------------------------- training data / test sets


def _train(tmp_path, data):
    return run_cli(["train", "--data", data, "--out", tmp_path / "run", "--steps", 2, "--batch", 2,
                    "--dims", "8", "--T", 4, "--quiet"])


def _good_solutions(n=3, H=50):
    rng = np.random.default_rng(0)
    a, b = rng.uniform(panda.JOINT_LIMITS[:, 0], panda.JOINT_LIMITS[:, 1], (2, n, 1, 7))
    return (a + (b - a) * np.linspace(0, 1, H)[None, :, None]).astype(np.float32)


DATA_CASES = [
    ("missing", None, "not found"),
    ("truncated_h5", "trunc", "cannot read"),
    ("no_solutions", {"other": np.zeros((3, 50, 7))}, "missing"),
    ("nan", {"global_solutions": np.full((3, 50, 7), np.nan, np.float32)}, "non-finite"),
    ("six_joints", {"global_solutions": np.zeros((3, 50, 6), np.float32)}, "want (N, H, 7)"),
    ("flat", {"global_solutions": np.zeros((3, 350), np.float32)}, "want (N, H, 7)"),
]


@pytest.mark.parametrize("name, content, expect", DATA_CASES, ids=[c[0] for c in DATA_CASES])
def test_bad_training_data_exits_3(tmp_path, name, content, expect):
    f = tmp_path / "data.h5"
    if content == "trunc":
        with h5py.File(f, "w") as h:
            h["global_solutions"] = _good_solutions(200)
        raw = f.read_bytes()
        f.write_bytes(raw[: len(raw) // 2])
    elif content is not None:
        with h5py.File(f, "w") as h:
            for k, v in content.items():
                h[k] = v
    rc, out, err = _train(tmp_path, f)
    _assert_bad_input(rc, out, err, str(f), expect)
    assert not (tmp_path / "run" / "checkpoints").exists() or not any((tmp_path / "run" / "checkpoints").iterdir())


def test_pickled_npy_training_data_is_refused(tmp_path):
    f = tmp_path / "data.npy"
    np.save(f, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    _assert_bad_input(*_train(tmp_path, f), str(f))


def test_bad_test_set_file_exits_3(tmp_path, tiny_model_dir):
    """`socdiff evaluate --set FILE`: torn, missing fields, NaN starts -> exit 3 before any planning."""
    from socdiff_jax.scene import io

    spec = io.load_problem(EXAMPLE)
    f = tmp_path / "set.h5"
    io.save_problem_set([spec, spec], f)
    base = ["evaluate", "--set", f, "--model", tiny_model_dir, "--k", 4, "--out", tmp_path / "ev", "--no-progress"]
    with h5py.File(f, "a") as h:
        h["start"][1, 2] = np.nan
    _assert_bad_input(*run_cli(base), "problem 1", "'start'", "NaN")
    with h5py.File(f, "a") as h:
        del h["start"]
    _assert_bad_input(*run_cli(base), "'start'", "missing")
    f.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # an HDF5 signature, nothing after it
    _assert_bad_input(*run_cli(base), str(f))
    assert not (tmp_path / "ev" / "summary.json").exists()


def test_corrupt_generation_config_exits_3(tmp_path):
    """A resumed `socdiff data generate` whose config.json was torn (e.g. by another writer)."""
    out = tmp_path / "gen"
    out.mkdir()
    (out / "config.json").write_text('{"scenes": ["toy"], "n": 4')  # torn
    rc, o, e = run_cli(["data", "generate", "--scenes", "toy", "--n", 2, "--shard-size", 1, "--out", out,
                        "--no-merge", "--time-limit", 1])
    _assert_bad_input(rc, o, e, "config.json")


def test_merge_with_a_torn_foreign_shard_exits_3(tmp_path):
    out = tmp_path / "gen"
    (out / "shards").mkdir(parents=True)
    (out / "shards" / "shard_00000.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 64)
    _assert_bad_input(*run_cli(["data", "merge", "--out", out]), "shard_00000.h5")
