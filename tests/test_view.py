"""`socdiff view`: the scene description against MuJoCo, cost colours, the captured K candidates,
the viser server over HTTP, and the page in headless Chromium (skipped without chromium).

Set SOCDIFF_VIEWER_SCREENSHOT=path.png to keep the browser test's screenshot.
"""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import io as pyio
import time
import urllib.request

import jax
import mujoco
import numpy as np
import pytest

from socdiff_jax import cli, costs, guidance, planner
from socdiff_jax.check import mujoco_model
from socdiff_jax.robot import panda
from socdiff_jax.scene import io
from socdiff_jax.viewer import COLORS, browser, build_view, cost_colors, plan_with_candidates, server
from tiny_model import tiny_loaded_model


def _spec():
    goal = panda.NEUTRAL.copy()
    goal[0] += 0.9
    return io.ProblemSpec(
        scene_type="tabletop", problem_type="neutral_start", start=panda.NEUTRAL.copy(),
        goal_position=np.array([0.5, 0.0, 0.4]), goal_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]), goal_q=goal,
        target_volume=io.default_target_volume(np.array([0.5, 0.0, 0.4])),
        negative_volumes=(io.Box(np.array([0.3, -0.5, 0.3]), np.array([0.1, 0.1, 0.1]), np.array([1.0, 0, 0, 0])),),
        cuboid_centers=np.array([[0.6, 0.35, 0.2], [0.0, 0.0, -0.1], [0.9, 0.0, 0.5]]),
        cuboid_dims=np.array([[0.2, 0.2, 0.4], [1.0, 1.0, 0.0], [0.1, 0.3, 0.2]]),  # 2nd: zero volume, dropped
        cuboid_quats=np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [np.cos(0.3), 0, 0, np.sin(0.3)]]),
        cylinder_centers=np.array([[0.5, -0.4, 0.15]]), cylinder_radii=np.array([0.06]),
        cylinder_heights=np.array([0.3]), cylinder_quats=np.array([[1.0, 0, 0, 0]]))


def _candidates(spec, K=6, H=8):
    """K smooth start-goal trajectories bent sideways by different amounts."""
    s = np.linspace(0, 1, H)[None, :, None]
    base = spec.start[None, None] * (1 - s) + spec.goal_q[None, None] * s
    bend = np.zeros(7)
    bend[1], bend[3] = 0.5, 0.4
    amp = np.linspace(-1, 1, K)[:, None, None]
    return base + amp * np.sin(np.pi * s) * bend[None, None]


def test_primitives_follow_the_spec():
    spec = _spec()
    v = build_view(spec, None)
    cub = [b for b in v.boxes if b.name.startswith("/obstacles/")]
    assert len(cub) == 2  # the zero-volume cuboid is dropped
    assert np.allclose(cub[1].center, [0.9, 0.0, 0.5]) and np.allclose(cub[1].dims, [0.1, 0.3, 0.2])
    assert np.allclose(cub[1].quat_wxyz, [np.cos(0.3), 0, 0, np.sin(0.3)])
    assert len(v.cylinders) == 1 and v.cylinders[0].radius == 0.06 and v.cylinders[0].height == 0.3
    assert {b.name for b in v.boxes} >= {"/volumes/target", "/volumes/negative0"}
    assert v.num_steps == 1 and np.allclose(v.trajectory[0], spec.start)  # no trajectory: rest at the start
    assert {m.link for m in v.links} == set(panda.COLLISION_LINKS)


def test_link_meshes_and_gripper_path_match_mujoco():
    spec = _spec()
    w = _candidates(spec)[1]
    v = build_view(spec, w)
    m = mujoco_model.robot_model()
    d = mujoco.MjData(m)
    by_link = {link.link: link for link in v.links}
    for step in (0, 3, 7):
        d.qpos[:] = w[step]
        mujoco.mj_kinematics(m, d)
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
            mid = m.geom_dataid[g]
            a, n = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            ref = m.mesh_vert[a:a + n] @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            ours = by_link[name].world_vertices(step)
            # every MuJoCo vertex is one of ours (MuJoCo recentres and may dedupe the OBJ's vertices)
            dist = np.linalg.norm(ref[:, None] - ours[None], axis=-1).min(1)
            assert dist.max() < 1e-4, (name, step, dist.max())
        # right_gripper = link8 then 0.1 m along its z
        b8 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_link8")
        ee = d.xpos[b8] + d.xmat[b8].reshape(3, 3) @ np.array([0.0, 0.0, 0.1])
        assert np.allclose(v.paths[-1].points[step], ee, atol=1e-5)


def test_candidate_paths_coloured_by_cost_rank():
    spec = _spec()
    cands = _candidates(spec)
    J = np.array([3e-3, 0.0, 1e-5, 0.0, 2e-3, 5e-4])
    v = build_view(spec, candidates=cands, costs=J, chosen=-1)
    assert v.chosen == 1 and np.allclose(v.trajectory, cands[1])  # lowest J (first of the ties) is played
    assert len(v.paths) == 6 and v.paths[-1].color == COLORS["chosen_path"]
    col = {p.name: p for p in v.paths[:-1]}
    red = lambda p: int(p.color[0]) - int(p.color[1])
    assert red(col["/candidates/k000"]) > red(col["/candidates/k004"]) > red(col["/candidates/k005"])
    assert col["/candidates/k003"].color == tuple(int(x) for x in cost_colors(J)[1])  # ties share a colour
    assert red(col["/candidates/k003"]) < red(col["/candidates/k002"])
    ee = io.forward_kinematics_np(cands[4])[:, panda.FRAME_INDEX["right_gripper"], :3, 3]
    assert np.allclose(col["/candidates/k004"].points, ee) and col["/candidates/k004"].cost == J[4]


class _FakePlanner:
    """Planner-shaped: plan() returns a PlanResult-like object with K candidates and K costs."""

    def __init__(self, trajs, costs_):
        self.trajs, self.costs_ = trajs, costs_

    def plan(self, spec, key):
        i = int(np.argmin(self.costs_))
        out = type("PlanResult", (), {})()
        out.trajectory, out.index, out.costs, out.candidates = self.trajs[i], i, self.costs_, self.trajs
        return out


def test_plan_with_candidates_shape_checks():
    trajs = np.random.default_rng(0).normal(size=(5, 8, 7))
    J = np.array([3.0, 1.0, 2.0, 5.0, 4.0])
    r, cands = plan_with_candidates(_FakePlanner(trajs, J), None, None)
    assert np.array_equal(cands, trajs) and np.array_equal(cands[r.index], r.trajectory)
    with pytest.raises(AssertionError):  # K rows must match the K costs
        plan_with_candidates(_FakePlanner(trajs[:4], J), None, None)


@pytest.mark.slow
def test_plan_with_candidates_returns_the_chains_k():
    K, H, T = 4, 8, 8
    tiny = tiny_loaded_model(H, T)
    p = planner.Planner(cfg=planner.PlannerConfig(guidance=guidance.GuidanceConfig(K=K, clip_x0=True, start=T),
                                                  horizon=H), model=tiny)
    spec = _spec()
    r, cands = plan_with_candidates(p, spec, jax.random.PRNGKey(3))
    assert cands.shape == (K, H, 7)
    assert np.allclose(cands[r.index], r.trajectory)
    # the K costs belong to these K trajectories: recompute J at t = 0
    prob = io.to_problem(spec)
    ob = p.obstacles(prob.scene)
    J = jax.jit(jax.vmap(lambda q: costs.sum_of_costs(q, ob, 0, p.cfg.costs, p.robot, p.boxes)))(
        jax.numpy.asarray(cands, jax.numpy.float32))
    assert np.allclose(J, r.costs, rtol=1e-3, atol=1e-7), (J, r.costs)
    v = build_view(spec, r.trajectory, candidates=cands, costs=r.costs, chosen=r.index, u_curve=r.u_curve,
                   start_step=r.start_step)
    assert v.u_curve.shape == (T,) and len(v.paths) == K


def _view_with_plan():
    spec = _spec()
    cands = _candidates(spec)
    T = 64
    u = 1 - 0.8 * np.exp(-np.arange(1, T + 1) / 12.0)
    return build_view(spec, candidates=cands, costs=np.array([3e-3, 0.0, 1e-5, 2e-4, 2e-3, 5e-4]),
                      u_curve=u, start_step=40, summary=["synthetic candidates"])


def test_server_serves_the_client():
    v = _view_with_plan()
    viewer = server.serve(v, port=browser._free_port())
    try:
        with urllib.request.urlopen(viewer.url, timeout=10) as resp:
            html = resp.read().decode()
        assert resp.status == 200 and "<title>Viser</title>" in html
        viewer.show_step(5)  # poses every link frame at waypoint 5
        link8 = viewer._frames["panda_link7"]
        T = v.links[[link.link for link in v.links].index("panda_link7")].T_world_link[5]
        assert np.allclose(link8.position, T[:3, 3])
        viewer.fps.value, viewer.playing.value = 30, True
        before = int(viewer.slider.value)
        time.sleep(0.5)
        assert int(viewer.slider.value) != before  # the player advances the waypoint
    finally:
        viewer.stop()


def test_cli_view_no_block_and_bad_input(tmp_path, capsys):
    spec = _spec()
    io.save_problem(spec, tmp_path / "p.json")
    io.save_trajectory(tmp_path / "t.json", _candidates(spec)[0], start_step=12, success=True)
    port = browser._free_port()
    assert cli.main(["view", str(tmp_path / "p.json"), str(tmp_path / "t.json"), "--no-block",
                     "--port", str(port)]) == 0
    assert f"http://localhost:{port}" in capsys.readouterr().out
    assert cli.main(["view", str(tmp_path / "p.json"), str(tmp_path / "t.json"), "--plan",
                     "--no-block"]) == cli.EXIT_BAD_INPUT
    assert cli.main(["view", str(tmp_path / "p.json"), "--expert", "--no-block"]) == cli.EXIT_BAD_INPUT
    assert "test-set" in capsys.readouterr().err


def test_page_in_headless_chromium():
    if browser.find_chromium() is None:
        pytest.skip("chromium is not installed (Debian: apt-get install -y chromium)")
    from PIL import Image

    v = _view_with_plan()

    def drawn(png):  # the played path's magenta is on screen (the scene is drawn, not just the panel)
        im = np.asarray(Image.open(pyio.BytesIO(png)).convert("RGB")).astype(int)
        return (np.abs(im - np.asarray(COLORS["chosen_path"])).max(-1) < 40).sum() > 30

    out = browser.screenshot_view(v, os.environ.get("SOCDIFF_VIEWER_SCREENSHOT"), width=800, height=600,
                                  port=browser._free_port(), settle_s=3.0, timeout=90.0, until=drawn)
    assert out["title"] == "Viser"
    text = out["text"]
    assert server.PANEL_HEADING in text and v.title in text and "K = 6 candidates" in text
    assert "U_t (guidance start s = 40)" in text  # the U_t chart's label
    img = np.asarray(Image.open(pyio.BytesIO(out["png"])).convert("RGB")).astype(int)
    assert img.shape == (600, 800, 3)
    assert img.reshape(-1, 3).std(0).min() > 10  # not blank

    def near(rgb, tol=40):
        return (np.abs(img - np.asarray(rgb)).max(-1) < tol).sum()

    # Unlit lines keep their colours: the played path and the cheapest / dearest candidates.
    cc = cost_colors(v.costs)
    assert near(COLORS["chosen_path"]) > 30
    assert near(cc[np.argmax(v.costs)]) > 10 and near(cc[3]) > 10
