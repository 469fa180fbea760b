"""MPPI on a hand-drawn map: its critics against a brute-force sum, and episodes it must finish."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_controllers import episodes

from jaxnav.control import controllers, mppi, rollout
from jaxnav.env import drive, nav
from jaxnav.env.robot import Robot
from jaxnav.maps import geodesic
from jaxnav.maps.grid import build_map, wall_distance

# a room with a wall across its middle, open at one end
WALLED = np.zeros((16, 16), bool)
WALLED[7:9, :12] = True


def bilinear(grid, p, outside):
    """A plain bilinear sample of a cell-centred grid at (row, col), cells past the edge valued `outside`."""
    h, w = grid.shape
    at = lambda i, j: grid[i, j] if 0 <= i < h and 0 <= j < w else outside
    r, c = p[0] - 0.5, p[1] - 0.5
    r0, c0 = int(np.floor(r)), int(np.floor(c))
    fr, fc = r - r0, c - c0
    return ((1 - fr) * (1 - fc) * at(r0, c0) + (1 - fr) * fc * at(r0, c0 + 1) + fr * (1 - fc) * at(r0 + 1, c0)
            + fr * fc * at(r0 + 1, c0 + 1))


def brute_cost(p, spec, field, wd, pos, actions, prev, centres, vel, hit):
    """The critics written out step by step in NumPy (holonomic model)."""
    near = lambda c, w: mppi.COLLISION if c < spec.margin else w * max(spec.inflation - c, 0.0)
    total, q, last = 0.0, np.array(pos, np.float64), np.array(prev, np.float64)
    for t, a in enumerate(np.clip(actions, -1, 1)):
        q = q + float(p.max_speed) * a
        total += spec.w_goal * bilinear(field, q, float(np.max(p.fields))) / len(actions)
        total += near(bilinear(wd, q, -0.5) - float(p.radius), spec.w_wall)
        if len(centres):
            d = np.min(np.linalg.norm(centres + (t + 1) * vel - q, axis=1)) - hit
            total += near(d, spec.w_disc)
        total += spec.w_smooth * np.sum((a - last) ** 2)
        last = a
    return total


def test_critics_equal_a_brute_force_sum_on_a_hand_drawn_map():
    spec = mppi.MppiSpec(horizon=6)
    m, params, state = episodes(WALLED, (3.5, 3.5), (12.5, 3.5), [(4.5, 8.5)])
    state = jax.tree_util.tree_map(lambda x: x[0], state)
    state = state.replace(obstacles=state.obstacles.replace(vel=jnp.array([[0.3, -0.2]])))
    p = mppi.make(params, m.blocked, np.asarray([state.goal]), spec)
    field = np.asarray(p.fields[0])[1:-1, 1:-1]
    wd = np.where(WALLED, -wall_distance(~WALLED), wall_distance(WALLED))  # signed: < 0 in a wall
    rng = np.random.default_rng(0)
    for _ in range(8):
        actions = rng.uniform(-1.2, 1.2, (spec.horizon, 2)).astype(np.float32)  # some leave the map
        prev = rng.uniform(-1, 1, 2).astype(np.float32)
        got = float(mppi.critics(p, state, p.fields[0], jnp.asarray(actions), jnp.asarray(prev)))
        want = brute_cost(p, spec, field, wd, state.pos, actions, prev, np.asarray(state.obstacles.pos),
                          np.asarray(state.obstacles.vel), float(nav.hit_radius(params)))
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)


def test_the_filled_field_is_the_geodesic_distance_where_it_is_finite_and_finite_everywhere():
    f = np.asarray(geodesic.distance_field(jnp.asarray(WALLED), jnp.array([12, 3])))
    g = mppi.filled(f)
    np.testing.assert_array_equal(g[np.isfinite(f)], f[np.isfinite(f)])
    assert np.isfinite(g).all() and (g[WALLED] > 0).all()


def test_the_diff_drive_model_is_the_environments_arc():
    m = build_map(np.zeros((12, 12), bool), name="open", min_goal_dist=2.0, min_clearance=1.0)
    robot = Robot(drive="diff", max_accel=0.3)
    params = nav.make_params(m, robot=robot)
    p = mppi.make(params, m.blocked, np.array([[9.5, 9.5]]))
    state = nav.reset(jax.random.PRNGKey(0), params)[1]
    actions = jnp.array([[1.0, 0.5], [0.2, -1.0], [1.0, 0.0]])
    got = mppi.roll(p, state, actions)
    d, q = state.drive, state.pos
    for k, a in enumerate(actions):
        v, w = drive.command(a, d, robot.max_speed, robot.max_turn, False, 0.3, 0.0)
        q = drive.arc_point(q, d.heading, v, w, 1.0)
        d = drive.Drive(heading=drive.wrap(d.heading + w), speed=v, turn=w)
        np.testing.assert_allclose(got[k], q, atol=1e-5)


@pytest.mark.slow
def test_mppi_goes_round_the_wall_and_a_disc_where_following_the_line_would_not():
    # the goal lies behind the wall; a disc stands beyond the gap, on the shortest way round
    m, params, state = episodes(WALLED, (3.5, 3.5), (12.5, 3.5), [(11.0, 10.0)], max_steps=80)
    ctrl = mppi.controller(params, m.blocked, np.asarray(state.goal))
    go = jax.jit(lambda cp, s: rollout.run_greedy(ctrl.act, cp, params, jax.random.PRNGKey(0), 1, starts=s,
                                                  init=ctrl.init))
    ep = go(ctrl.params, state)
    assert bool(ep.success[0]) and not bool(ep.collided[0])
    assert int(ep.length[0]) < 45  # about 26 cells round the wall's end at up to 1.41 a step (30 measured)
    follow = controllers.follow()
    ep = jax.jit(lambda s: rollout.run_greedy(follow.act, None, params, jax.random.PRNGKey(0), 1, starts=s))(state)
    assert not bool(ep.success[0])  # the straight line ends on the wall


def test_the_warm_start_is_the_new_nominal_shifted_one_step():
    m, params, state = episodes(WALLED, (3.5, 3.5), (12.5, 3.5), [])
    spec = mppi.MppiSpec(samples=16, horizon=5)
    p = mppi.make(params, m.blocked, np.asarray(state.goal), spec)
    mem = mppi.init(p, state)
    obs = jax.vmap(nav.observe, (0, None))(state, params)
    a, new = jax.jit(mppi.act)(p, obs, state, mem)  # compiled: op by op it takes seconds
    keys = jax.vmap(jax.random.split)(mem.key)
    nominal = jax.jit(mppi.plan_one)(p, jax.tree_util.tree_map(lambda x: x[0], state), mem.nominal[0], keys[0, 0])
    np.testing.assert_allclose(a[0], nominal[0], atol=1e-6)
    np.testing.assert_allclose(new.nominal[0, :-1], nominal[1:], atol=1e-6)
    np.testing.assert_allclose(new.nominal[0, -1], nominal[-1], atol=1e-6)
