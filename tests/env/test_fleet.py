"""Fleets: placement, robot-robot collision over a step, what each robot sees, both modes, the metrics."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.control import controllers, fleet_rollout
from jaxnav.env import fleet, nav
from jaxnav.env.robot import Robot
from jaxnav.maps.grid import build_map

RADIUS = 0.5
slow = pytest.mark.slow  # compiles a fleet's step or rollout (the quick tier keeps one cheap test)


def open_map(size=24, **kw):
    blocked = np.zeros((size, size), bool)
    blocked[0], blocked[-1], blocked[:, 0], blocked[:, -1] = True, True, True, True
    return build_map(blocked, name="open", min_clearance=1.5, min_goal_dist=6.0, body=RADIUS, **kw)


@functools.lru_cache
def fleet_params(agents=4, mode="episodic", size=24, horizon=60, drive="holonomic", max_steps=400, sensor="patch"):
    m = open_map(size)
    env = nav.make_params(m, robot=Robot(radius=RADIUS, drive=drive, sensor=sensor, beams=16), max_steps=max_steps)
    return fleet.make_fleet_params(env, [m], agents, mode, horizon), m


def f32(p):
    return jnp.asarray(p, jnp.float32)


@functools.lru_cache
def jitted():
    return (jax.jit(fleet.step_env), jax.jit(fleet.step), jax.jit(fleet.reset_state),
            jax.jit(fleet.fleet_at))


def brute_collision(p0, a0, p1, a1, hit, n=2000):
    """Whether two straight motions (start, displacement over the step) come within `hit`, by sampling."""
    t = np.linspace(0, 1, n)[:, None]
    d = (p0 + t * a0) - (p1 + t * a1)
    return bool(np.min(np.linalg.norm(d, axis=1)) < hit)


@slow
def test_robot_robot_collision_matches_brute_force():
    """Two robots' straight moves across an open room collide exactly when subdividing the step finds
    them closer than the sum of their radii, including crossings where both ends are far apart."""
    fp, _ = fleet_params(agents=2)
    step_env, _, _, at = jitted()
    rng = np.random.default_rng(0)
    agree, hits = 0, 0
    for trial in range(60):
        p0 = rng.uniform(8, 14, 2)
        angle = rng.uniform(0, 2 * np.pi)
        p = np.stack([p0, p0 + rng.uniform(1.0, 3.0) * np.array([np.sin(angle), np.cos(angle)])])
        a = rng.uniform(-1, 1, (2, 2))
        if np.linalg.norm(p[0] - p[1]) < 2 * RADIUS + 0.01:
            continue
        fs = at(jax.random.PRNGKey(trial), fp, f32(p), f32(p + 5.0))
        _, _, _, info = step_env(fs, jnp.asarray(a, jnp.float32), fp)
        want = brute_collision(p[0], a[0], p[1], a[1], 2 * RADIUS)
        got = np.asarray(info["collision"])
        assert got[0] == got[1] == want, (p, a)
        agree += 1
        hits += want
    assert agree > 40 and 5 < hits < agree - 5  # both outcomes were tested


@slow
def test_no_two_robots_start_or_aim_within_the_separation():
    fp, m = fleet_params(agents=8, size=32)
    reset = jitted()[2]
    sep = float(fp.separation)
    valid_goals = {tuple(c) for c in np.asarray(fp.env.map.pairs)[:, 2:]}
    for seed in range(20):
        fs = reset(jax.random.PRNGKey(seed), fp)
        for pts in (np.asarray(fs.robots.pos), np.asarray(fs.robots.goal)):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(8) * 1e9
            assert d.min() >= sep
        assert {tuple(c) for c in np.floor(np.asarray(fs.robots.goal)).astype(int)} <= valid_goals
        assert np.asarray(fs.active).all()


def test_too_small_a_map_for_the_fleet_is_one_error_naming_it():
    m = open_map(12)
    env = nav.make_params(m, robot=Robot(radius=RADIUS))
    with pytest.raises(fleet.FleetError, match="map open: .* too few for --agents 40"):
        fleet.make_fleet_params(env, [m], 40)
    with pytest.raises(fleet.FleetError, match="robot-radius"):
        fleet.make_fleet_params(nav.make_params(m), [m], 2)


@slow
def test_a_robots_patch_shows_the_others_where_they_are_and_were():
    """Robot 0's obstacle channels: robot 1 two cells below it now, and one cell further one step earlier."""
    fp, _ = fleet_params(agents=2)
    _, step, _, at = jitted()
    p = np.array([[10.5, 10.5], [12.5, 10.5]])
    fs = at(jax.random.PRNGKey(0), fp, f32(p), f32(p[::-1] + np.array([[0.0, 6.0], [0.0, 6.0]])))
    obs = fleet.observe(fs, fp)
    c = fp.env.patch_size // 2
    now = np.asarray(obs.patch[0, :, :, 0])
    assert now[c + 2, c] == 1.0 and now[c - 2, c] == 0.0 and now[c, c + 2] == 0.0
    action = jnp.array([[0.0, 0.0], [1.0, 0.0]])  # robot 1 moves one cell down
    obs, fs, _, _, _, _ = step(jax.random.PRNGKey(1), fs, action, fp)
    now, before = np.asarray(obs.patch[0, :, :, 0]), np.asarray(obs.patch[0, :, :, 1])
    assert now[c + 3, c] == 1.0 and now[c + 2, c] < 1.0
    assert before[c + 2, c] == 1.0 and before[c + 3, c] < 1.0


@slow
def test_a_robots_lidar_sees_the_others():
    """Robot 0's first beam (along +col) meets robot 1's body 3 cells away at 3 - r; a finished robot is
    seen by no one."""
    fp, _ = fleet_params(agents=2, sensor="lidar")
    p = np.array([[10.5, 10.5], [10.5, 13.5]])
    fs = jitted()[3](jax.random.PRNGKey(0), fp, f32(p), f32(p + np.array([[6.0, 0.0], [6.0, 0.0]])))
    scan = np.asarray(fleet.observe(fs, fp).patch)  # [N, beams, 2]: now, one step earlier
    assert scan.shape == (2, 16, 2)
    np.testing.assert_allclose(scan[0, 0], (3.0 - RADIUS) / float(fp.env.robot.lidar_range), atol=1e-5)
    np.testing.assert_allclose(scan[1, 8], (3.0 - RADIUS) / float(fp.env.robot.lidar_range), atol=1e-5)  # beam 8: -col
    alone = jax.jit(fleet.with_view)(fs.robots, fs.prev, jnp.array([True, False]), fs.clock, fp)
    assert float(fleet.observe(alone, fp).patch[0, 0, 0]) == 1.0  # robot 1 removed: nothing within range


@slow
def test_episodic_robots_leave_at_their_goal_and_the_fleet_ends_when_all_have():
    fp, _ = fleet_params(agents=2)
    step_fn = jitted()[1]
    at = jitted()[3]
    p = np.array([[5.5, 5.5], [15.5, 15.5]])
    g = np.array([[5.5, 7.0], [15.5, 7.5]])  # robot 0 reaches its goal on the first step, robot 1 later
    fs = at(jax.random.PRNGKey(0), fp, f32(p), f32(g))
    toward = lambda fs: jnp.clip(fs.robots.goal - fs.robots.pos, -1, 1)
    obs, fs, r, term, trunc, info = step_fn(jax.random.PRNGKey(1), fs, toward(fs), fp)
    assert bool(term[0]) and not bool(term[1]) and np.asarray(info["valid"]).all()
    assert not bool(fs.active[0]) and bool(fs.active[1])
    assert np.asarray(fs.robots.pos[0]).min() < -1000  # removed: parked far off the map
    # the finished robot adds no transitions, and is no one's obstacle
    obs, fs, r, term, trunc, info = step_fn(jax.random.PRNGKey(2), fs, toward(fs), fp)
    assert not bool(info["valid"][0]) and bool(info["valid"][1]) and float(r[0]) == 0.0
    for k in range(3, 20):
        obs, fs, r, term, trunc, info = step_fn(jax.random.PRNGKey(k), fs, toward(fs), fp)
        if bool(term[1]):
            break
    assert bool(term[1])
    assert int(fs.clock) == 0 and np.asarray(fs.active).all()  # all finished: a fresh fleet


@slow
def test_lifelong_renewal_keeps_goals_valid_apart_and_in_reach():
    """Robots driven straight at their goals get new goals at once: each a goal cell of the table, apart
    from the others' goals, in the robot's component; the fleet ends after its horizon."""
    fp, m = fleet_params(agents=6, mode="lifelong", size=32, horizon=80)
    step_fn, reset = jitted()[1], jitted()[2]
    fs = reset(jax.random.PRNGKey(0), fp)
    valid_goals = {tuple(c) for c in np.asarray(fp.env.map.pairs)[:, 2:]}
    sep = float(fp.separation)
    renewed = 0
    for k in range(79):
        act = controllers.full_speed(fs.robots.goal - fs.robots.pos)
        old = np.asarray(fs.robots.goal)
        _, fs, _, term, trunc, info = step_fn(jax.random.PRNGKey(k + 1), fs, act, fp)
        goals = np.asarray(fs.robots.goal)
        changed = np.any(goals != old, axis=1)
        renewed += int(changed.sum())
        assert np.array_equal(changed, np.asarray(term | trunc))
        d = np.linalg.norm(goals[:, None] - goals[None], axis=-1) + np.eye(6) * 1e9
        assert d.min() >= sep
        assert {tuple(c) for c in np.floor(goals).astype(int)} <= valid_goals
        assert np.asarray(fs.active).all() and int(fs.clock) == k + 1
    assert renewed >= 6
    _, fs, _, _, trunc, _ = step_fn(jax.random.PRNGKey(99), fs, jnp.zeros((6, 2)), fp)
    assert np.asarray(trunc).all() and int(fs.clock) == 0  # the horizon: every robot truncated, a fresh fleet


@slow
def test_a_lifelong_collision_puts_both_robots_back_apart():
    fp, _ = fleet_params(agents=2, mode="lifelong")
    step_fn, at = jitted()[1], jitted()[3]
    p = np.array([[10.5, 10.0], [10.5, 11.2]])
    fs = at(jax.random.PRNGKey(0), fp, f32(p), f32(p + np.array([[8.0, 0.0], [-8.0, 0.0]])))
    _, fs2, r, term, _, info = step_fn(jax.random.PRNGKey(1), fs, jnp.array([[0.0, 1.0], [0.0, -1.0]]), fp)
    assert np.asarray(info["collision"]).all() and np.asarray(term).all()
    assert np.all(np.asarray(r) < -20)  # the collision penalty
    pos = np.asarray(fs2.robots.pos)
    assert np.linalg.norm(pos[0] - pos[1]) >= float(fp.separation)
    assert np.array_equal(np.asarray(fs2.prev), pos)  # put back: no trail from where they were


@slow
def test_metrics_on_hand_made_fleets():
    """A robot that reaches its goal at step 2, one that is held still (a deadlock, no goal): success,
    lengths, makespan and sum of costs at the limit, deadlock counted."""
    fp, _ = fleet_params(agents=2, max_steps=80)
    at = jitted()[3]
    p = np.array([[5.5, 5.5], [15.5, 15.5]])
    g = np.array([[5.5, 8.0], [15.5, 5.5]])
    fs = jax.tree_util.tree_map(lambda x: x[None], at(jax.random.PRNGKey(0), fp, f32(p), f32(g)))

    def act(params, obs, state):  # robot 0 straight at its goal, robot 1 still
        go = controllers.full_speed(state.goal - state.pos)
        return go.at[1].set(0.0)

    run = jax.jit(fleet_rollout.run, static_argnums=(0, 5))
    ep, path, goal, on_map, _ = run(act, None, fp, fs, jax.random.PRNGKey(1), 90)
    assert np.asarray(ep.success).tolist() == [True, False]
    assert np.asarray(ep.length).tolist() == [2, 80]
    assert np.asarray(ep.deadlocked).tolist() == [False, True]
    assert int(ep.makespan[0]) == 80 and int(ep.steps[0]) == 80
    s = fleet_rollout.summary(ep, fp)
    assert s["success"] == 0.5 and s["sum_of_costs"] == 82 and s["deadlock"] == 0.5
    assert np.isnan(np.asarray(path)[3, 0]).all() and not np.isnan(np.asarray(path)[3, 1]).any()
    assert np.isnan(np.asarray(path)[81:]).all()  # past the fleet's end no robot is drawn (zeros drew to the corner)


@slow
def test_lifelong_throughput_counts_goals_per_robot_per_thousand_steps():
    fp, _ = fleet_params(agents=4, mode="lifelong", size=32, horizon=100)
    fs = fleet_rollout.starts(jax.random.PRNGKey(0), fp, 2)
    follow = controllers.follow()
    ep = jax.jit(fleet_rollout.run, static_argnums=(0, 5))(follow.act, follow.params, fp, fs, jax.random.PRNGKey(1), 0)[0]
    s = fleet_rollout.summary(ep, fp)
    assert int(np.asarray(ep.steps).min()) == 100
    assert s["throughput"] == pytest.approx(np.asarray(ep.goals).mean() * 10.0)
    assert s["throughput"] > 20  # an open room: a goal every few dozen steps


def sequential_order(p, env_params, robots):
    """Prioritized replanning one robot after another, in index order: the reference."""
    seen = robots.obstacles
    who = jnp.argmin(jnp.sum((seen.pos[:, :, None] - robots.pos[None, None]) ** 2, axis=-1), axis=-1)

    def body(carry, i):
        vel, decided = carry
        me = jax.tree_util.tree_map(lambda x: x[i], robots)
        known = jnp.where(decided[who[i]][:, None], vel[who[i]], seen.vel[i])
        a = controllers.replan_one(p, me.replace(obstacles=me.obstacles.replace(vel=known)))
        moved = nav.agent_motion(me, a, env_params)[0]
        return (vel.at[i].set(moved - me.pos), decided.at[i].set(True)), a

    n = robots.pos.shape[0]
    return jax.lax.scan(body, (jnp.zeros((n, 2), jnp.float32), jnp.zeros(n, bool)), jnp.arange(n))[1]


@slow
def test_prioritized_replanning_equals_robot_by_robot_and_avoids_the_others():
    """Its batched rounds choose what planning robot by robot would, on fleets of 8 in motion (velocities
    from a few follower steps); over whole fleets it collides less than the follower, and reaches goals."""
    fp, m = fleet_params(agents=8, size=24, max_steps=120)
    fs = fleet_rollout.starts(jax.random.PRNGKey(5), fp, 6)
    step = jax.jit(jax.vmap(fleet.step, (0, 0, 0, None)))
    moved = fs
    for k in range(3):
        act = controllers.full_speed(moved.robots.goal - moved.robots.pos)
        _, moved, *_ = step(jax.random.split(jax.random.PRNGKey(k), 6), moved, act, fp)
    goals = np.unique(np.asarray(fp.env.map.pairs)[:, 2:], axis=0) + 0.5
    rp = controllers.replan(fp.env, m.blocked, goals, window=8, horizon=6)
    rounds = jax.jit(jax.vmap(lambda r: controllers._fleet_order(rp.params, fp.env, r)))(moved.robots)
    one_by_one = jax.jit(jax.vmap(lambda r: sequential_order(rp.params, fp.env, r)))(moved.robots)
    np.testing.assert_allclose(np.asarray(rounds), np.asarray(one_by_one), atol=1e-5)
    assert np.abs(np.asarray(rounds)).max() > 0.5  # they move
    pri = controllers.prioritized(rp, fp.env, fp.agents)
    run = jax.jit(fleet_rollout.run, static_argnums=(0, 5))
    follow = controllers.follow()
    ep_f = run(follow.act, follow.params, fp, fs, jax.random.PRNGKey(1), 0)[0]
    ep_p = run(pri.act, pri.params, fp, fs, jax.random.PRNGKey(1), 0)[0]
    assert float(np.mean(ep_p.collided)) < float(np.mean(ep_f.collided))
    assert float(np.mean(ep_p.success)) > 0.5


@slow
def test_the_batched_step_equals_stepping_each_fleet():
    """`vector_step` (the exact collision test only for pairs that may meet, a body's swept test only near
    walls, resets only where a fleet ended) gives what `step` gives each fleet, over 40 random steps of
    crowded fleets with collisions and wall contacts: every flag and count equal, every number to 1e-5
    (two programs round their own ways)."""
    fp, _ = fleet_params(agents=8, size=20, max_steps=30)
    n = 16
    obs, fs = jax.jit(fleet.vector_reset, static_argnums=2)(jax.random.PRNGKey(0), fp, n)
    one = fs
    vec, each = jax.jit(fleet.vector_step), jax.jit(jax.vmap(fleet.step, (0, 0, 0, None)))
    hits = resets = contacts = 0
    for t in range(40):
        key = jax.random.PRNGKey(100 + t)
        a = jax.random.uniform(jax.random.fold_in(key, 7), (n * 8, 2), minval=-1.0, maxval=1.0)
        out_v = vec(key, fs, a, fp)
        out_e = each(jax.random.split(key, n), one, a.reshape(n, 8, 2), fp)
        flat_e = (fleet.flat(out_e[0], n, 8), out_e[1], *fleet.flat(out_e[2:], n, 8))
        for x, y in zip(jax.tree_util.tree_leaves(out_v), jax.tree_util.tree_leaves(flat_e)):
            x, y = np.asarray(x), np.asarray(y)
            if x.dtype.kind == "f":  # two programs: the same operations, fused and rounded their own ways
                np.testing.assert_allclose(x, y, atol=1e-5)
            else:
                np.testing.assert_array_equal(x, y)
        fs, one = out_v[1], out_e[1]
        hits += int(np.sum(out_v[5]["collision"]))
        contacts += int(np.sum(out_v[5]["contact"]))
        resets += int(np.sum(np.asarray(fs.clock) == 0))
    assert hits > 10 and resets > 0 and contacts > 10
