"""The fused Pallas kernel (socdiff_jax.costs_kernel) against the XLA reference path of costs.py.

On a CPU the kernel runs in Pallas's interpreter (kernel="interpret"): the same program the GPU
compiles, so its arithmetic, padding, dead-box masking and tie rule are checked here; its speed
is measured on the device (benchmarks/bench_costs.py).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from socdiff_jax import costs, costs_kernel


def _reference(r_lo, r_hi, o_lo, o_hi, mask, coef):
    per_guide = jax.vmap(costs._overlap_sum, in_axes=(None, None, 0, 0, None))(r_lo, r_hi, o_lo, o_hi, mask)
    return jnp.sum(coef * per_guide)


def _fused(r_lo, r_hi, o_lo, o_hi, mask, coef, width=0):
    """The kernel in Pallas's interpreter; width 16: the obstacle columns summed in slices of 16 (kernel_slice)."""
    d_lo, d_hi = costs_kernel.dead_obstacles(o_lo, o_hi, mask)
    return costs_kernel.weighted_overlap_sum(r_lo, r_hi, d_lo, d_hi, coef, True, width)


def _grid_boxes(rng, n, scale=0.25):
    """Boxes on a 0.25 m grid: many exact ties (shared faces, equal corners), so the 1/2 rule is hit."""
    lo = rng.integers(0, 5, (n, 3)) * scale
    return jnp.asarray(lo, jnp.float32), jnp.asarray(lo + rng.integers(1, 4, (n, 3)) * scale, jnp.float32)


@pytest.mark.parametrize("width", [0, 16])
@pytest.mark.parametrize("N,G,B", [(5, 1, 1), (37, 5, 11), (70, 7, 40)])
def test_kernel_value_and_gradient_match_reference_with_ties(N, G, B, width):
    """B = 40 with width 16: three slices, the last one partly dead."""
    rng = np.random.default_rng(N)
    r_lo, r_hi = _grid_boxes(rng, N)
    o = [_grid_boxes(rng, B) for _ in range(G)]
    o_lo, o_hi = jnp.stack([a for a, _ in o]), jnp.stack([b for _, b in o])
    mask = jnp.asarray(rng.random(B) < 0.8).at[0].set(True)
    coef = jnp.asarray(rng.uniform(0.5, 2.0, G), jnp.float32)
    want, (gl, gh) = jax.value_and_grad(_reference, argnums=(0, 1))(r_lo, r_hi, o_lo, o_hi, mask, coef)
    got, (kl, kh) = jax.value_and_grad(_fused, argnums=(0, 1))(r_lo, r_hi, o_lo, o_hi, mask, coef, width)
    assert float(want) > 0  # the boxes do overlap, so the comparison can fail
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(kl, gl, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(kh, gh, rtol=1e-5, atol=1e-6)
    assert np.any(np.asarray(r_hi)[:, None, :] == np.asarray(o_hi).reshape(-1, 3)[None])  # ties present
    # the value alone (no differentiation) takes the value-only kernel
    np.testing.assert_allclose(_fused(r_lo, r_hi, o_lo, o_hi, mask, coef, width), want, rtol=1e-5)


@pytest.mark.parametrize("G", [5, 7])
def test_kernel_skips_padded_guides_bit_for_bit(G):
    """The kernel pads G guides to a power of two of rows but loops over the G real ones: the same J and
    gradient, to the bit, as G explicit guides plus dead ones (weight 0) up to 8, which the loop does visit."""
    rng = np.random.default_rng(G)
    r_lo, r_hi = _grid_boxes(rng, 40)
    o = [_grid_boxes(rng, 12) for _ in range(G)]
    o_lo, o_hi = jnp.stack([a for a, _ in o]), jnp.stack([b for _, b in o])
    mask = jnp.asarray(rng.random(12) < 0.8)
    coef = jnp.asarray(rng.uniform(0.5, 2.0, G), jnp.float32)
    d_lo, d_hi = costs_kernel.dead_obstacles(o_lo, o_hi, mask)
    pad = ((0, 8 - G), (0, 0), (0, 0))
    p_lo = jnp.pad(d_lo, pad, constant_values=costs_kernel._DEAD_LO)
    p_hi = jnp.pad(d_hi, pad, constant_values=costs_kernel._DEAD_HI)
    p_coef = jnp.pad(coef, (0, 8 - G))

    def vg(lo, hi, c):
        return jax.value_and_grad(lambda a, b: costs_kernel.weighted_overlap_sum(a, b, lo, hi, c, True),
                                  argnums=(0, 1))(r_lo, r_hi)

    (v, (gl, gh)), (pv, (pgl, pgh)) = vg(d_lo, d_hi, coef), vg(p_lo, p_hi, p_coef)
    assert float(v) > 0
    for a, b in ((v, pv), (gl, pgl), (gh, pgh)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_sliced_kernel_gives_the_same_bits_at_every_bucket():
    """The same 13 real boxes padded (dead) to 16, 32 and 48 columns, as the obstacle buckets do: with slices of
    16 the value and gradient agree to the bit, and at 16 they are the one-block kernel's own bits."""
    rng = np.random.default_rng(5)
    r_lo, r_hi = _grid_boxes(rng, 60)
    o = [_grid_boxes(rng, 13) for _ in range(5)]
    o_lo, o_hi = jnp.stack([a for a, _ in o]), jnp.stack([b for _, b in o])
    coef = jnp.asarray(rng.uniform(0.5, 2.0, 5), jnp.float32)

    def at(size, width):
        pad = ((0, 0), (0, size - 13), (0, 0))
        lo, hi = jnp.pad(o_lo, pad), jnp.pad(o_hi, pad)
        mask = jnp.arange(size) < 13
        return jax.value_and_grad(lambda a, b: _fused(a, b, lo, hi, mask, coef, width), argnums=(0, 1))(r_lo, r_hi)

    ref = at(16, 16)
    assert float(ref[0]) > 0
    for other in (at(32, 16), at(48, 16), at(16, 0)):
        for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(other)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="power of two"):
        at(48, 12)


@pytest.mark.parametrize("width", [0, 16])
def test_skipping_dead_blocks_gives_the_same_bits(width):
    """skip_dead (CostConfig.kernel_skip_dead) branches past a program's gradient products for a guide and slice
    with no live pair: value and gradient to the bit, on rows whose blocks (128 rows at width 16) are all dead for
    one guide, live for another, and mixed."""
    rng = np.random.default_rng(11)
    N = 300
    r_lo, r_hi = _grid_boxes(rng, N)
    far = jnp.arange(N)[:, None] < 128  # the first block: far from every obstacle
    r_lo, r_hi = jnp.where(far, r_lo + 100.0, r_lo), jnp.where(far, r_hi + 100.0, r_hi)
    near_lo, near_hi = _grid_boxes(rng, 20)
    away_lo, away_hi = near_lo - 50.0, near_hi - 50.0  # guide 1: no pair live anywhere
    o_lo, o_hi = jnp.stack([near_lo, away_lo, near_lo * 1.1]), jnp.stack([near_hi, away_hi, near_hi * 1.1])
    mask = jnp.ones(20, bool)
    coef = jnp.asarray([1.0, 2.0, 0.5], jnp.float32)
    d_lo, d_hi = costs_kernel.dead_obstacles(o_lo, o_hi, mask)

    def vg(skip):
        return jax.value_and_grad(lambda a, b: costs_kernel.weighted_overlap_sum(a, b, d_lo, d_hi, coef, True, width,
                                                                                 skip), argnums=(0, 1))(r_lo, r_hi)

    ref, got = vg(False), vg(True)
    assert float(ref[0]) > 0 and not np.any(np.asarray(ref[1][1][:128]))  # live pairs, and a dead block
    for a, b in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(got)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_the_cost_config_skip_gives_the_planner_the_same_value_and_gradient():
    """CostConfig(kernel_skip_dead=True) reaches the kernel from the planner's value and gradient: the same bits."""
    from socdiff_jax.robot import geometry, kinematics

    robot = kinematics.load_robot(jnp.float32)
    boxes = geometry.link_boxes(robot)
    rng = np.random.default_rng(2)
    traj = jnp.asarray(rng.uniform(-1.0, 1.0, (8, 7)), jnp.float32)
    obs = costs.ObstacleBoxes(lo=jnp.asarray([[0.2, -0.3, 0.0], [5.0, 5.0, 5.0]], jnp.float32),
                              hi=jnp.asarray([[0.6, 0.3, 0.5], [5.2, 5.2, 5.2]], jnp.float32),
                              mask=jnp.asarray([True, True]))
    t = jnp.asarray(120, jnp.int32)
    out = [costs.value_and_guidance_gradient(traj, obs, t, costs.CostConfig(kernel="interpret", kernel_skip_dead=s),
                                             robot, boxes) for s in (False, True)]
    assert float(out[0][0]) > 0 and np.any(np.asarray(out[0][1]))
    for a, b in zip(out[0], out[1]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_masked_and_touching_obstacles_add_exactly_zero():
    r_lo, r_hi = jnp.zeros((3, 3)), jnp.ones((3, 3))
    o_lo = jnp.asarray([[[1.0, 0, 0], [0.2, 0.2, 0.2]]])  # the first touches a face, the second is masked
    o_hi = jnp.asarray([[[2.0, 1, 1], [0.8, 0.8, 0.8]]])
    mask = jnp.asarray([True, False])
    v, (gl, gh) = jax.value_and_grad(_fused, argnums=(0, 1))(r_lo, r_hi, o_lo, o_hi, mask, jnp.ones(1))
    assert float(v) == 0.0 and not np.any(np.asarray(gl)) and not np.any(np.asarray(gh))
    v2 = _fused(r_lo, r_hi, o_lo, o_hi, jnp.asarray([True, True]), jnp.ones(1))
    np.testing.assert_allclose(v2, 3 * 0.6 ** 3, rtol=1e-6)  # unmasked, the second box counts


@pytest.fixture(scope="module")
def robot_and_boxes():
    from socdiff_jax.robot.geometry import link_boxes
    from socdiff_jax.robot.kinematics import load_robot

    robot = load_robot()
    return robot, link_boxes(robot)


@pytest.mark.parametrize("t", [0, 40, 230])
def test_sum_of_costs_and_gradient_through_kernel_match_xla(robot_and_boxes, t):
    """All twelve guides, real robot boxes, a scene padded to 16 slots with 11 boxes, vmapped over K."""
    robot, boxes = robot_and_boxes
    rng = np.random.default_rng(t)
    n = 11
    c = rng.uniform([0.2, -0.5, 0.0], [0.8, 0.5, 0.8], (n, 3))
    h = rng.uniform(0.03, 0.2, (n, 3))
    lo, hi = np.zeros((16, 3)), np.zeros((16, 3))
    lo[:n], hi[:n] = c - h, c + h
    ob = costs.ObstacleBoxes(lo=jnp.asarray(lo, jnp.float32), hi=jnp.asarray(hi, jnp.float32),
                             mask=jnp.asarray(np.arange(16) < n))
    trajs = jnp.asarray(rng.normal(0, 0.8, (4, 12, 7)), jnp.float32)
    tt = jnp.asarray(t)
    ref = costs.batched_value_and_gradient(trajs, ob, tt, costs.CostConfig(), robot, boxes)
    ker = costs.batched_value_and_gradient(trajs, ob, tt, costs.CostConfig(kernel="interpret"), robot, boxes)
    val = costs.batched_sum_of_costs(trajs, ob, tt, costs.CostConfig(kernel="interpret"), robot, boxes)
    assert float(jnp.min(ref[0])) > 0
    np.testing.assert_allclose(ker[0], ref[0], rtol=2e-5)
    np.testing.assert_allclose(val, ref[0], rtol=2e-5)
    np.testing.assert_allclose(ker[1], ref[1], rtol=2e-4, atol=2e-5 * float(jnp.max(jnp.abs(ref[1]))))


def test_kernel_vmaps_over_problems_with_their_own_obstacles():
    """vmap over P problems (obstacles batched too), as plan_batch does: each equals its own call."""
    rng = np.random.default_rng(3)
    r_lo, r_hi = _grid_boxes(rng, 20)
    P, G, B = 3, 2, 6
    o = [[_grid_boxes(rng, B) for _ in range(G)] for _ in range(P)]
    o_lo = jnp.asarray([[a for a, _ in row] for row in o])
    o_hi = jnp.asarray([[b for _, b in row] for row in o])
    mask = jnp.ones((P, B), bool)
    coef = jnp.ones(G)
    f = lambda ol, oh, m: jax.grad(_fused, argnums=1)(r_lo, r_hi, ol, oh, m, coef)
    batched = jax.vmap(f)(o_lo, o_hi, mask)
    for p in range(P):
        np.testing.assert_allclose(batched[p], jax.grad(_reference, argnums=1)(r_lo, r_hi, o_lo[p], o_hi[p],
                                                                              mask[p], coef), rtol=1e-5, atol=1e-6)


def test_kernel_choice():
    assert costs.CostConfig().use_kernel() is None  # the reference path stays the default
    assert costs.CostConfig(kernel="interpret").use_kernel() == "interpret"
    if jax.default_backend() == "cpu":
        assert costs.CostConfig(kernel="auto").use_kernel() is None
    with pytest.raises(ValueError, match="kernel"):
        costs.CostConfig(kernel="cuda").use_kernel()


def test_planner_batch_with_the_kernel_matches_xla():
    """plan_batch (vmapped over P problems and K samples, inside the detector and guided while loops)
    with the interpreted kernel gives the XLA path's candidates to float noise."""
    import dataclasses

    from reliability.conftest import planner_config, simple_spec, tiny_model  # tests/ is on sys.path

    from socdiff_jax import planner

    cfg = planner_config(w=0.5, start="dynamic", min_start_step=4)
    problems = [simple_spec(), simple_spec(box_x=0.5, goal_offset=0.5)]
    out = {}
    for kernel in ("xla", "interpret"):
        p = planner.Planner(cfg=dataclasses.replace(cfg, costs=costs.CostConfig(kernel=kernel)), model=tiny_model())
        out[kernel] = p.plan_batch(problems, jax.random.PRNGKey(1))
    for a, b in zip(out["xla"], out["interpret"]):
        assert a.start_step == b.start_step and a.index == b.index
        np.testing.assert_allclose(b.candidates, a.candidates, atol=1e-5)
        np.testing.assert_allclose(b.costs, a.costs, rtol=1e-4, atol=1e-7)


def test_planner_bits_do_not_depend_on_the_obstacle_bucket_by_default():
    """With the default kernel_slice (16) a whole plan through the interpreted kernel gives the same candidates, to
    the bit, whether its 14-box scene is padded to 16 or to 48 obstacle slots (what the H200 showed in session 20,
    benchmarks/results/bucket_agreement_h200_s20_slice16_20261223.json). With kernel_slice = 0 these candidates
    differ by up to 6.6e-6 rad (measured when the test was written): the one block's summation order follows the
    padding."""
    import dataclasses

    from reliability.conftest import planner_config, simple_spec, tiny_model  # tests/ is on sys.path

    from socdiff_jax import planner

    assert costs.CostConfig().kernel_slice == 16
    rng = np.random.default_rng(0)
    n = 14  # more live boxes than one slice holds, so the bucket could change the summation
    spec = dataclasses.replace(simple_spec(), cuboid_centers=rng.uniform([0.25, -0.5, 0.1], [0.7, 0.5, 0.8], (n, 3)),
                               cuboid_dims=rng.uniform(0.08, 0.25, (n, 3)), cuboid_quats=np.tile([1.0, 0, 0, 0], (n, 1)))
    cfg = planner_config(w=0.5, start="dynamic", min_start_step=4)
    out = {}
    for bucket in (16, 48):
        p = planner.Planner(cfg=dataclasses.replace(cfg, costs=costs.CostConfig(kernel="interpret"),
                                                    obstacle_bucket=bucket), model=tiny_model())
        out[bucket] = p.plan(spec, jax.random.PRNGKey(2))
    a, b = out[16], out[48]
    assert a.start_step == b.start_step and a.index == b.index
    np.testing.assert_array_equal(np.asarray(a.candidates), np.asarray(b.candidates))
    assert float(np.max(np.asarray(a.costs))) > 0  # the scene's boxes are in reach, so the costs do work


@pytest.mark.parametrize("kernel", ["xla", "interpret"])
def test_one_guides_cost_and_total_match_all_costs_pick_and_sum(kernel):
    """guide_cost_and_total (mode single:I's cost) against all twelve volumes with guide I picked out (the path it
    replaced): the same C_I and gradient, and J as sum_of_costs, for every guide; on the kernel's path
    (interpreter, four guides of the twelve: each interpreted kernel compiles for seconds) within float order."""
    from socdiff_jax.robot import geometry, kinematics

    robot = kinematics.load_robot(jnp.float32)
    boxes = geometry.link_boxes(robot)
    rng = np.random.default_rng(3)
    traj = jnp.asarray(rng.uniform(-1.0, 1.0, (8, 7)), jnp.float32)
    obs = costs.ObstacleBoxes(lo=jnp.asarray([[0.2, -0.3, 0.0], [-0.5, -0.2, 0.3], [5.0, 5.0, 5.0]], jnp.float32),
                              hi=jnp.asarray([[0.6, 0.3, 0.5], [-0.1, 0.3, 0.9], [5.2, 5.2, 5.2]], jnp.float32),
                              mask=jnp.asarray([True, True, True]))
    t = jnp.asarray(120, jnp.int32)
    cfg, ref_cfg = costs.CostConfig(kernel=kernel), costs.CostConfig(kernel="xla")
    G = len(cfg.guides)
    guides = range(G) if kernel == "xla" else (0, 4, 7, 11)

    @jax.jit
    def reference(q):
        def all12(x):
            return costs.all_costs(x, obs, t, ref_cfg, robot, boxes)
        return all12(q), jax.jacrev(all12)(q), costs.sum_of_costs(q, obs, t, ref_cfg, robot, boxes)

    @jax.jit
    def each_guide(q):
        return [jax.value_and_grad(lambda x, i=i: costs.guide_cost_and_total(i, x, obs, t, cfg, robot, boxes),
                                   has_aux=True)(q) for i in guides]

    want, jac, J_ref = reference(traj)
    got = each_guide(traj)
    for i, ((c, J), g) in zip(guides, got):
        np.testing.assert_allclose(c, want[i], rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(g, jac[i], rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(J, J_ref, rtol=1e-5)
    live = [i for i in guides if float(want[i]) > 0 and np.any(np.asarray(jac[i]))]
    assert len(live) >= 3  # guides with live overlaps, so the comparison can fail
    with pytest.raises(ValueError, match="outside 0..11"):
        costs.guide_cost_and_total(G, traj, obs, t, cfg, robot, boxes)
