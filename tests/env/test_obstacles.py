"""Moving obstacles: bouncing off walls, wandering, tumbling, exact collision over a step, the patch's channels, resets."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import learning_jit, reset
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxnav.config import PAPER, TrainConfig
from jaxnav.control import controllers, rollout
from jaxnav.env import nav, obstacles, physics
from jaxnav.env.discs import Discs
from jaxnav.evaluation import evaluate
from jaxnav.learn import ddpg
from jaxnav.maps import mapgen
from jaxnav.maps.grid import build_map, wall_distance
from jaxnav.train import bank, trainer

OPEN = np.zeros((21, 21), bool)


def padded(blocked):
    return jnp.asarray(physics.pad_occupancy(blocked))


@functools.partial(jax.jit, static_argnames="steps")
def _walk(grid, pos, vel, turn=0.0, tumble=0.0, stop=0.0, top=0.5, steps=40):
    """`steps` steps of obstacles on a padded centre grid, each turned first by up to `turn` radians
    (`obstacles.wander`), then given a new heading with probability `tumble` (`obstacles.tumble`), then
    halted or set off at up to `top` cells a step with probability `stop` (`obstacles.stop_and_go`; all
    0: straight): their centres, velocities and knots after every step."""
    def body(o, t):
        key = jax.random.fold_in(jax.random.PRNGKey(0), t)
        o = obstacles.tumble(obstacles.wander(o, turn, key), tumble, jax.random.fold_in(key, 1))
        o = obstacles.stop_and_go(o, stop, top, jax.random.fold_in(key, 2))
        o, _, points = obstacles.advance(grid, o)
        return o, (o.pos, o.vel, points)
    return jax.lax.scan(body, obstacles.Obstacles(pos=pos, vel=vel, prev=pos), jnp.arange(steps))[1]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), density=st.floats(0.0, 0.3), speed=st.floats(0.1, 2.0),
       turn=st.sampled_from([0.0, 0.5, np.pi]), tumble=st.sampled_from([0.0, 0.3]), stop=st.sampled_from([0.0, 0.3]))
def test_discs_never_touch_static_walls(seed, density, speed, turn, tumble, stop):
    """On random maps, every obstacle centre at every step and every knot of its motion (the bounce points)
    stays at least a radius from every blocked square, so no disc overlaps a wall: on straight courses,
    wandering, tumbling and stop-and-go ones (setting off again at up to the same speed)."""
    blocked = mapgen.scattered(24, 24, seed % 10_000, target=density, r_min=1.0, r_max=2.5)
    radius = 1.0
    ok = obstacles.centre_grid(wall_distance(blocked), radius)
    if not ok.any():
        return
    rng = np.random.default_rng(seed)
    cells = np.argwhere(ok)[rng.integers(0, ok.sum(), 16)]
    pos = jnp.asarray(cells + rng.uniform(0.05, 0.95, (16, 2)), jnp.float32)
    angle = rng.uniform(0, 2 * np.pi, 16)
    vel = jnp.asarray(speed * np.stack([np.sin(angle), np.cos(angle)], 1), jnp.float32)
    centres, _, points = _walk(padded(~ok), pos, vel, turn, tumble, stop, speed)
    pts = np.concatenate([np.asarray(centres).reshape(-1, 2), np.asarray(points).reshape(-1, 2)])
    assert evaluate.clearance(blocked, pts).min() >= radius - 1e-4
    assert np.all(ok[tuple(np.floor(pts).astype(int).T)])  # and every centre is on the centre grid


def test_wandering_discs_turn_by_at_most_their_bound_at_their_speed():
    """On an open map, far from its edges, 16 discs for 10 steps: each step turns every heading by an angle
    in [-0.5, 0.5] (uniform: the 160 turns spread over it), and the speed stays (to fp32 rounding of
    a rotation). With no turn the velocities stay bit for bit."""
    grid = padded(np.zeros((41, 41), bool))
    rng = np.random.default_rng(0)
    pos = jnp.asarray(rng.uniform(17, 24, (16, 2)), jnp.float32)
    angle = rng.uniform(0, 2 * np.pi, 16)
    vel = jnp.asarray(0.5 * np.stack([np.sin(angle), np.cos(angle)], 1), jnp.float32)
    _, vels, _ = _walk(grid, pos, vel, 0.5, steps=10)
    v = np.concatenate([np.asarray(vel)[None], np.asarray(vels)])  # [11, 16, 2]
    heading = np.arctan2(v[..., 0], v[..., 1])
    turns = np.angle(np.exp(1j * np.diff(heading, axis=0)))  # wrapped to (-pi, pi]
    assert np.all(np.abs(turns) <= 0.5 + 1e-5) and np.abs(turns).max() > 0.45
    assert 0.35 < np.mean(np.abs(turns)) / 0.5 < 0.65 and 0.3 < np.mean(turns > 0) < 0.7
    np.testing.assert_allclose(np.linalg.norm(v, axis=-1), 0.5, rtol=1e-5)
    np.testing.assert_array_equal(_walk(grid, pos, vel, 0.0, steps=10)[1], np.broadcast_to(vel, (10, 16, 2)))


def test_tumbling_discs_take_new_headings_from_the_whole_circle_at_their_rate_and_speed():
    """On an open map, 16 discs for 10 steps, tumbling with probability 0.3 a step: about 30% of the 160
    steps change a heading (binomial: 48 expected, sd 5.8; asserted within 3 sd), the new headings'
    changes spread over the whole circle (beyond the wandering bound of 0.5 rad, both ways), and the
    speed stays. With probability 1 every step changes every heading."""
    grid = padded(np.zeros((41, 41), bool))
    rng = np.random.default_rng(1)
    pos = jnp.asarray(rng.uniform(17, 24, (16, 2)), jnp.float32)
    angle = rng.uniform(0, 2 * np.pi, 16)
    vel = jnp.asarray(0.5 * np.stack([np.sin(angle), np.cos(angle)], 1), jnp.float32)
    headings = lambda rate: (lambda v: np.arctan2(v[..., 0], v[..., 1]))(
        np.concatenate([np.asarray(vel)[None], np.asarray(_walk(grid, pos, vel, 0.0, rate, steps=10)[1])]))
    turns = np.angle(np.exp(1j * np.diff(headings(0.3), axis=0)))
    new = np.abs(turns) > 1e-6
    assert 48 - 3 * 5.8 < new.sum() < 48 + 3 * 5.8
    assert np.mean(np.abs(turns[new]) > 0.5) > 0.6 and 0.3 < np.mean(turns[new] > 0) < 0.7
    assert np.all(np.abs(np.diff(headings(1.0), axis=0)) > 1e-6)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(_walk(grid, pos, vel, 0.0, 0.3, steps=10)[1]), axis=-1), 0.5,
                               rtol=1e-5)


def test_stop_and_go_discs_halt_and_set_off_at_their_rate_on_fresh_courses():
    """3,000 discs, one step of `stop_and_go` at rate 0.1: of 2,000 moving ones about 200 halt (binomial sd
    13.4; asserted within 3 sd) and the others keep their velocities bit for bit; of 500 halted ones about
    50 set off (sd 6.7; measured 229 and 55) on fresh courses drawn as at reset (speeds in (0, 0.4],
    headings on both sides);
    the 500 parked ones stay parked and still. At rate 1 every moving disc halts and every halted one sets
    off. Over 20 steps of a walk a halted disc stays exactly where it is (integer draws against the rate
    and a zero motion: the same on any machine)."""
    rng = np.random.default_rng(2)
    angle = rng.uniform(0, 2 * np.pi, 2000)
    vel = np.concatenate([0.3 * np.stack([np.sin(angle), np.cos(angle)], 1), np.zeros((1000, 2))])
    pos = np.concatenate([rng.uniform(5, 15, (2500, 2)), np.full((500, 2), obstacles.PARKED)])
    o = obstacles.Obstacles(pos=jnp.asarray(pos, jnp.float32), vel=jnp.asarray(vel, jnp.float32),
                            prev=jnp.asarray(pos, jnp.float32))
    step = jax.jit(obstacles.stop_and_go)
    for rate, halts, starts in ((0.1, (200, 13.4), (50, 6.7)), (1.0, (2000, 0.0), (500, 0.0))):
        new = np.asarray(step(o, rate, 0.4, jax.random.PRNGKey(3)).vel)
        speed = np.linalg.norm(new, axis=1)
        halted = speed[:2000] == 0
        assert abs(halted.sum() - halts[0]) <= 3 * halts[1], halted.sum()
        np.testing.assert_array_equal(new[:2000][~halted], np.asarray(o.vel)[:2000][~halted])
        off = speed[2000:2500] > 0
        assert abs(off.sum() - starts[0]) <= 3 * starts[1], off.sum()
        assert speed[2000:2500].max() <= 0.4 + 1e-6 and 0.2 < np.mean(new[2000:2500][off, 0] > 0) < 0.8
        assert np.all(new[2500:] == 0.0)
    grid = padded(np.zeros((41, 41), bool))
    centres, vels, _ = _walk(grid, jnp.asarray(rng.uniform(17, 24, (16, 2)), jnp.float32),
                             jnp.asarray(vel[:16], jnp.float32), 0.0, 0.0, 0.3, 0.4, steps=20)
    centres, still = np.asarray(centres), np.all(np.asarray(vels) == 0.0, axis=-1)[1:]
    assert 0 < still.sum() < still.size  # discs halt and set off during the walk
    np.testing.assert_array_equal(centres[1:][still], centres[:-1][still])


@pytest.mark.slow
def test_every_controller_meets_the_same_wandering_and_tumbling_discs(room_map, monkeypatch):
    """The discs ignore the agent, and an evaluation draws their turns (wandering by up to 0.5 rad and
    tumbling with probability 0.2 a step) from its key per episode and step:
    so a follower and an agent that stands still meet the same wandering discs while both episodes run
    (two programs: to a few units in the last place, `same_floats`), also where the follower's last
    episodes run on alone (the rollout's tail, gathered into other rows), and those discs leave the
    straight courses they take without turns. They also stop and go (probability 0.2 a step). A step
    without the key is refused, tumbling or stopping alone too."""
    wandering = nav.make_params(room_map, discs=Discs(count=4, turn=0.5, tumble=0.2, stop=0.2),
                                max_steps=30)
    straight = nav.make_params(room_map, discs=4, max_steps=30)
    starts = reset(jax.random.PRNGKey(4), wandering, 16)[1]
    still = lambda _, obs, state: jnp.zeros_like(obs.goal)
    record = lambda act, p: jax.jit(lambda s: rollout.record_paths(act, None, p, jax.random.PRNGKey(1), 16, 30,
                                                                   starts=s))(starts)
    with monkeypatch.context() as m:
        m.setattr(rollout, "TAIL_MIN_EPISODES", 16)  # the follower's 16 episodes with a tail (read when traced)
        ep_f, _, _, c_f = record(controllers.follow_act, wandering)
    (ep_s, _, _, c_s), (_, _, _, c_0) = record(still, wandering), record(still, straight)
    ends = np.sort(np.asarray(ep_f.length))
    assert ends[-1] > ends[-3]  # the last runs on in the tail (at most 16 // 8 live; measured: 12 steps against 9)
    both = np.minimum(np.asarray(ep_f.length), np.asarray(ep_s.length))
    assert np.all(both == np.asarray(ep_f.length))  # standing still, every episode outlasts the follower's
    for e in range(16):
        same_floats(c_f[: both[e] + 1, e], c_s[: both[e] + 1, e])
    assert np.abs(np.asarray(c_s) - np.asarray(c_0))[5].max() > 0.1  # off the straight course within 5 steps
    for alone in ({}, {"tumble": 0.2}, {"stop": 0.2}):
        with pytest.raises(ValueError, match="needs a key"):
            nav.vector_step_env(starts, jnp.zeros((16, 2)), nav.make_params(room_map, discs=Discs(count=4, **alone),
                                                                            max_steps=30) if alone else wandering)
    for bad in ({"turn": 3.5}, {"tumble": 1.5}, {"tumble": -0.1}, {"stop": 1.5}):
        with pytest.raises(ValueError, match=f"--disc-{next(iter(bad))} must be"):
            nav.make_params(room_map, discs=Discs(count=4, **bad))
    none = nav.make_params(room_map, discs=Discs(turn=0.5, tumble=0.2, stop=0.2))
    assert none.discs.tumble == none.discs.stop == 0.0  # no discs


def test_bounce_reflects_off_a_wall():
    # the centre grid is free in columns 0-9: moving right at 1 cell/step from column 9.2, the disc stops at
    # the face (column 10) after 0.8 of the step, then goes back left for the remaining 0.2
    grid = np.zeros((10, 20), bool)
    grid[:, 10:] = True
    p, v, times, points = jax.jit(obstacles.bounce)(padded(grid), jnp.array([5.5, 9.2]), jnp.array([0.0, 1.0]))
    np.testing.assert_allclose(v, [0.0, -1.0])
    np.testing.assert_allclose(times[1], 0.8, atol=2e-3)
    np.testing.assert_allclose(p, [5.5, 10.0 - 0.2], atol=2e-3)


def same_floats(x, y, atol=1e-6):
    """Two compiled programs of the same operations on the same values: equal up to a few units in the last
    place, which a different fusion can change (one program fusing a multiply-add the other rounds twice).
    fp32's unit is 1.2e-7 of the value (1.9e-6 at the largest values here, positions and a -25 penalty
    near 16-32): rtol 1e-6 allows 8 of them, atol 1e-6 the values near 0. Measured equal on the Intel Xeon."""
    np.testing.assert_allclose(x, y, rtol=1e-6, atol=atol)


timed_move = jax.jit(physics.timed_move)  # one program per shape (eagerly, one per operation)


def timed_agent(blocked, p, v):
    _, _, _, times, points = timed_move(padded(blocked), jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32))
    return times, points


def sampled_path(free: np.ndarray, p, v, n: int, bounce: bool) -> np.ndarray:
    """Brute force, written apart from the physics: the motion as n small steps, [n + 1, 2]. A step that
    would enter a cell that is not `free` drops (agent: the slide) or reflects (obstacle) the velocity
    components that caused it; if it is still blocked the body waits out that small step."""
    ok = lambda q: bool(np.all(q >= 0) and np.all(q < free.shape) and free[tuple(np.floor(q).astype(int))])
    q, vel = np.array(p, np.float64), np.array(v, np.float64)
    out = [q.copy()]
    for _ in range(n):
        step = vel / n
        if not ok(q + step):
            hit = [ax for ax in (0, 1) if not ok(q + step * (np.arange(2) == ax))] or [0, 1]
            vel[hit] = -vel[hit] if bounce else 0.0
            step = vel / n
        if ok(q + step):
            q = q + step
        out.append(q.copy())
    return np.array(out)


def brute_approach(blocked, grid, p, v, c, u, n=1000) -> float:
    a = sampled_path(~blocked, p, v, n, bounce=False)
    o = sampled_path(~grid, c, u, n, bounce=True)
    return float(np.linalg.norm(a - o, axis=1).min())


@pytest.mark.slow
@pytest.mark.parametrize("walls", [False, True])
def test_collision_matches_brute_force(walls):
    """Random fast pairs (agent up to sqrt(2) cells a step, obstacle up to 2): the exact closest approach
    over the step agrees with finely subdivided motion, with and without a wall that stops the agent
    and bounces the obstacle (and the map's border, which bounces it too); no missed and no false
    collisions."""
    blocked = np.zeros((20, 20), bool)
    if walls:
        blocked[:, 12:] = True
    grid = ~obstacles.centre_grid(wall_distance(blocked), 1.0)
    rng = np.random.default_rng(1 + walls)
    exact = jax.jit(lambda p, v, c, u: obstacles.closest_approach(
        *physics.timed_move(padded(blocked), p, v)[3:], *obstacles.bounce(padded(grid), c, u)[2:]))
    hits = misses = 0
    for _ in range(60):
        p = rng.uniform(4, 8 if walls else 16, 2).astype(np.float32)
        if walls:
            p[1] = rng.uniform(9.5, 11.9)
        v = rng.uniform(-1, 1, 2).astype(np.float32)
        v[1] = abs(v[1]) if walls else v[1]  # towards the wall
        c = (p + rng.uniform(-2.5, 2.5, 2)).astype(np.float32)
        c = np.clip(c, 2.5, [17.5, 9.4 if walls else 17.5]).astype(np.float32)
        u = rng.uniform(-2, 2, 2).astype(np.float32)
        d_exact = float(exact(jnp.asarray(p), jnp.asarray(v), jnp.asarray(c), jnp.asarray(u)))
        d_brute = brute_approach(blocked, grid, p, v, c, u)
        # the same closest approach, up to the sampling (steps of at most 3e-3 cells) and the 1e-3 by which
        # a stop at a wall is placed inside the cell (`physics.EDGE_EPS`) ...
        assert abs(d_exact - d_brute) <= 5e-3, (p, v, c, u, d_exact, d_brute)
        if abs(d_brute - 1.0) > 0.02:  # ... and on the same side of the radius
            assert (d_exact < 1.0) == (d_brute < 1.0), (p, v, c, u, d_exact, d_brute)
            hits += d_brute < 1.0
            misses += d_brute >= 1.0
    assert hits >= 5 and misses >= 5


@jax.jit
def disc_against_agent(times, points, c, u):
    """Closest approach of a disc bounced from c with velocity u to the agent's motion, and whether a disc of
    radius 1 collides (one program)."""
    o_times, o_points = obstacles.bounce(padded(OPEN), c, u)[2:]
    return (obstacles.closest_approach(times, points, o_times, o_points),
            obstacles.collides(times, points, o_times[None], o_points[None], 1.0))


def test_no_tunnelling_when_both_are_fast():
    # head on: agent at column 2 moving +1.0, obstacle at column 4.5 moving -2.0; they are 2.5 and 0.5 apart at
    # the ends of the step, but meet at t = 2.5 / 3 (closest approach 0)
    times, points = timed_agent(OPEN, (10.5, 2.0), (0.0, 1.0))
    approach, hit = disc_against_agent(times, points, jnp.array([10.5, 4.5]), jnp.array([0.0, -2.0]))
    assert float(approach) < 1e-4 and bool(hit)
    # passing 1.2 rows apart: no collision with radius 1
    approach, hit = disc_against_agent(times, points, jnp.array([11.7, 4.5]), jnp.array([0.0, -2.0]))
    np.testing.assert_allclose(approach, 1.2, atol=1e-5)
    assert not bool(hit)


@pytest.mark.slow
def test_batched_step_bounces_and_tests_only_the_discs_that_need_it():
    """`batch_step` runs `bounce` and the exact collision test only for the discs that `glide` cannot
    vouch for or that `may_touch` the agent, 4 at a time: the same obstacles, knots and collisions as
    bouncing and testing every disc, for 64 agents with 8 discs each on a map with a wall (agent up to
    sqrt(2) cells a step, discs up to 1.5, so bends, bounces and fast discs occur). Two compiled programs
    of the same operations: flags equal, floats to a few units in the last place (`same_floats`). (Each
    reference is compiled whole: eagerly, every operation would be a program of its own.)"""
    blocked = np.zeros((20, 20), bool)
    blocked[:, 12:] = True
    grid = padded(~obstacles.centre_grid(wall_distance(blocked), 1.0))
    rng = np.random.default_rng(3)
    p = jnp.asarray(rng.uniform([2, 2], [18, 11.9], (64, 2)), jnp.float32)
    c = jnp.asarray(rng.uniform([2.5, 2.5], [17.5, 9.4], (64, 8, 2)), jnp.float32)
    v = jnp.asarray(rng.uniform(-1, 1, (64, 2)), jnp.float32)
    u = jnp.asarray(rng.uniform(-1.5, 1.5, (64, 8, 2)), jnp.float32)
    times, points = jax.jit(jax.vmap(lambda p, v: physics.timed_move(padded(blocked), p, v)[3:]))(p, v)
    o = obstacles.Obstacles(pos=c, vel=u, prev=c)
    moved, o_times, o_points = jax.jit(jax.vmap(obstacles.advance, (None, 0)))(grid, o)
    every = jax.jit(jax.vmap(lambda *a: obstacles.collides(*a, 1.0)))(times, points, o_times, o_points)
    some = jax.jit(lambda o, t, q: obstacles.batch_step(grid, o, t, q, 1.0, 4))(o, times, points)
    for x, y in zip(jax.tree_util.tree_leaves(some[0]), jax.tree_util.tree_leaves(moved)):
        same_floats(x, y)
    np.testing.assert_array_equal(some[1], every)
    near = np.asarray(jax.jit(jax.vmap(jax.vmap(lambda q, c, u: obstacles.may_touch(q, c, u, 1.0), (None, 0, 0))))(
        points, c, u))
    free = np.asarray(jax.jit(obstacles.glide)(grid, c.reshape(-1, 2), u.reshape(-1, 2))[1]).reshape(64, 8)
    bounced = np.any(np.asarray(moved.vel) != np.asarray(u), axis=-1)
    assert 8 < int(np.sum(every)) < int(np.sum(near)) < 0.5 * near.size  # hits; near misses; most pairs far
    assert 0.2 < free.mean() < 0.8 and bounced.any() and not (free & bounced).any()


def test_patch_shows_the_disc_now_and_one_step_earlier():
    m = build_map(OPEN, name="open", min_goal_dist=4.0)
    params = nav.make_params(m, discs=1)
    o = obstacles.Obstacles(pos=jnp.array([[10.5, 13.5]]), vel=jnp.zeros((1, 2)), prev=jnp.array([[10.5, 12.5]]))
    patch = np.asarray(nav.patch(params, jnp.array([10.5, 10.5]), o.pos, o.prev))
    assert patch.shape == (11, 11, 2)
    # patch[5 + di, 5 + dj] samples (10.5 + di, 10.5 + dj): the disc (radius 1) is 1 within 0.5 of its centre,
    # 0 beyond 1.5, and the walls (10.5 cells away) are outside the patch
    assert patch[5, 8, 0] == 1.0 and patch[5, 10, 0] == 0.0 and patch[5, 7, 0] == pytest.approx(0.5)
    assert patch[5, 7, 1] == 1.0 and patch[5, 9, 1] == 0.0 and patch[5, 8, 1] == pytest.approx(0.5)
    assert patch[:, :4].max() == 0.0  # nothing left of the agent in either channel
    # walls show in both channels, as in the static patch
    near = np.asarray(nav.patch(params, jnp.array([10.5, 2.5]), o.pos, o.prev))
    static = np.asarray(physics.patch_slice(params.map.occupancy, jnp.array([10.5, 2.5]), 11))
    np.testing.assert_array_equal(near[..., 0], static)
    np.testing.assert_array_equal(near[..., 1], static)


def test_reset_keeps_obstacles_off_walls_and_clear_of_start_and_goal(train_map):
    params = nav.make_params(train_map, discs=8)
    _, state = reset(jax.random.PRNGKey(0), params, 64)  # the benchmark's program (the session cache shares it)
    pos = np.asarray(state.obstacles.pos)  # [64, 8, 2]: 512 discs
    assert pos.shape == (64, 8, 2)
    for end in (state.pos, state.goal):
        assert np.linalg.norm(pos - np.asarray(end)[:, None], axis=-1).min() >= float(params.discs.clearance)
    assert evaluate.clearance(train_map.blocked, pos.reshape(-1, 2)).min() >= 1.0
    speed = np.linalg.norm(np.asarray(state.obstacles.vel), axis=-1)
    assert speed.max() <= 0.5 + 1e-6 and speed.min() < 0.1 < 0.4 < speed.max()  # uniform up to the maximum
    np.testing.assert_array_equal(state.obstacles.prev, state.obstacles.pos)


@pytest.mark.slow
def test_batched_step_resets_only_the_ended_episodes_and_equals_stepping_each(room_map):
    """`vector_step` with obstacles resets only the environments whose episode ended, n // 16 at a time;
    it gives what `step` gives each environment on its own (whose reset is computed and then kept or not),
    also on the steps where almost every episode ends at once (about 30 resets in rounds of 2). Two compiled programs:
    integers and flags equal, floats to a few units in the last place (`same_floats`)."""
    params = nav.make_params(room_map, discs=Discs(count=8, speed=1.0), max_steps=4, goal_radius=3.0)
    n = 32
    _, s0 = reset(jax.random.PRNGKey(5), params, n)
    batched = jax.jit(lambda k, s, a: nav.vector_step(k, s, a, params))
    each = jax.jit(lambda k, s, a: jax.vmap(nav.step, (0, 0, 0, None))(jax.random.split(k, n), s, a, params))
    sa = sb = s0
    ended = []
    for t in range(9):  # steps 4 and 8: those not yet restarted truncate together
        a = nav.random_actions(jax.random.PRNGKey(50 + t), n)
        out_a, out_b = batched(jax.random.PRNGKey(t), sa, a), each(jax.random.PRNGKey(t), sb, a)
        for x, y in zip(jax.tree_util.tree_leaves(out_a), jax.tree_util.tree_leaves(out_b)):
            if np.issubdtype(np.asarray(x).dtype, np.floating):
                same_floats(x, y)
            else:
                np.testing.assert_array_equal(x, y)
        sa, sb = out_a[1], out_b[1]
        ended.append(int(np.sum(out_a[3] | out_a[4])))
    assert max(ended) > n // 2 and any(0 < e <= n // 16 for e in ended)  # many rounds, and a round of a few


@pytest.mark.slow
def test_far_still_obstacles_change_nothing(room_map):
    """Obstacles that never come near the agent leave the environment as it is without them: the same
    positions, rewards, terminations, and the same wall patch in both channels. And reset draws the same
    starts and goals with or without obstacles. Two programs (with and without obstacles): positions,
    rewards and patches to 1e-4 over 30 steps of a few units in the last place each (`same_floats`), ten
    times below the 1e-3 by which a stop at a wall stays inside its cell (measured equal)."""
    static = nav.make_params(room_map, max_steps=30)
    moving = nav.make_params(room_map, discs=2, max_steps=30)
    key = jax.random.PRNGKey(3)
    _, s0 = reset(key, static, 64)
    _, s1 = reset(key, moving, 64)
    same_floats(s0.pos, s1.pos)
    same_floats(s0.goal, s1.goal)
    far = jnp.full((64, 2, 2), 1000.0, jnp.float32)  # not weakly typed: as the steps return it (one program)
    s1 = s1.replace(obstacles=obstacles.Obstacles(pos=far, vel=jnp.zeros((64, 2, 2)), prev=far))
    step0 = jax.jit(lambda k, s, a: nav.vector_step(k, s, a, static))
    step1 = jax.jit(lambda k, s, a: nav.vector_step(k, s, a, moving))
    for t in range(30):
        a = nav.random_actions(jax.random.PRNGKey(100 + t), 64)
        o0, s0, r0, te0, tr0, i0 = step0(jax.random.PRNGKey(t), s0, a)
        o1, s1, r1, te1, tr1, i1 = step1(jax.random.PRNGKey(t), s1, a)
        far_again = jnp.where(te1 | tr1, 1000.0, 0.0)[:, None, None]  # new episodes spawn new obstacles: move them away
        s1 = s1.replace(obstacles=s1.obstacles.replace(pos=s1.obstacles.pos + far_again, prev=s1.obstacles.prev + far_again))
        same_floats(s0.pos, s1.pos, atol=1e-4)
        same_floats(r0, r1, atol=1e-4)
        np.testing.assert_array_equal(te0, te1)
        assert not np.any(i1["collision"])
    kept = ~np.asarray(te1 | tr1)  # episodes that did not just restart (with obstacles not yet moved away)
    for channel in (0, 1):
        same_floats(o1.patch[..., channel][kept], o0.patch[kept], atol=1e-4)


def test_collision_ends_the_episode_with_its_penalty(room_map):
    params = nav.make_params(room_map, discs=1)
    goal = jnp.array([12.5, 12.5])
    o = obstacles.Obstacles(pos=jnp.array([[3.5, 6.0]]), vel=jnp.zeros((1, 2)), prev=jnp.array([[3.5, 6.0]]))
    s = nav.EnvState(pos=jnp.array([3.5, 3.5]), goal=goal, time=jnp.int32(0), slot=jnp.int32(0), obstacles=o)
    step = jax.jit(nav.step_env)  # one program for both steps (eagerly, one per operation)
    nxt, r, term, info = step(s, jnp.array([0.0, 1.0]), params)  # moves to (3.5, 4.5): 1.5 from the centre
    assert not bool(info["collision"]) and not bool(term)
    nxt, r, term, info = step(nxt, jnp.array([0.0, 1.0]), params)  # passes within 0.5 of it
    assert bool(info["collision"]) and bool(term)
    d_goal = float(jnp.linalg.norm(goal - nxt.pos))
    # r_dist + r_margin (0 clearance to the disc: -0.3 * 0.5^-1.75) - the collision penalty, 25
    want = -0.05 * d_goal - 0.3 * 0.5**-1.75 - 25.0
    assert float(r) == pytest.approx(want, rel=1e-5)


OBSTACLE_LEARN = TrainConfig(**PAPER, num_envs=64, total_steps=64 * 500, batch_size=128, updates_per_iter=4,
                             buffer_size=20_000, warmup_steps=6400, lr_decay=1.0, conv="8x3x2", hidden="64,64",
                             goal_features=16,
                             max_steps=100, min_goal_dist=8.0, min_clearance=2.0, disc_count=4)


def obstacle_collisions(seeds) -> tuple[np.ndarray, float]:
    """Per seed (trained vmapped in one program, 32,000 steps each, on an open 24x24 map with 4 moving
    obstacles): the fraction of 256 fixed episodes its target actor ends on an obstacle; and the same
    fraction for the no-learning follower (full speed along the goal vector) on the same episodes."""
    m = build_map(np.zeros((24, 24), bool), name="open", min_goal_dist=8.0, min_clearance=2.0)
    params = bank.env_params_for([m], OBSTACLE_LEARN)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    ts, _ = learning_jit(jax.vmap(trainer.make_train(OBSTACLE_LEARN, params)))(keys)
    ev = nav.make_params(m, discs=4, max_steps=100)
    starts = reset(jax.random.PRNGKey(7), ev, 256)[1]
    act = ddpg.greedy_act(ddpg.make_networks(OBSTACLE_LEARN.learner))
    one = lambda p: rollout.run_greedy(act, p, ev, jax.random.PRNGKey(0), 256, starts=starts).collided
    learned = np.asarray(learning_jit(jax.vmap(one))(ts.learner.actor_target)).mean(axis=1)
    follow = controllers.follow()
    follow_one = lambda p, s: rollout.run_greedy(follow.act, None, p, jax.random.PRNGKey(0), 256, starts=s).collided
    followed = float(np.mean(learning_jit(follow_one, project_options=False)(ev, starts)))  # compiled whole: as eager
    return learned, followed


@pytest.mark.slow
def test_learned_agent_collides_less_than_the_follower():
    """Two seeds trained 32,000 steps each (vmapped) on an open 24x24 map with 4 moving obstacles; on the
    same 256 episodes every seed's target actor ends fewer of them on an obstacle than the no-learning
    follower (full speed along the goal vector).

    Measured with `tests/learning_margins.py` (seeds 0-15 on an Intel Xeon with AVX-512, under the project's
    compiler options and under JAXNAV_XLA_DEFAULTS=1): the follower collides in 13.3% of the episodes; the
    learned seeds, as the suite compiles, in 0-3.1% (median 0.8%) with the project's options and 0-5.9%
    (median 1.4%) with XLA's defaults; as a user's run compiles (JAXNAV_TEST_XLA_FLAGS=; measured after the
    collision test moved to piece overlaps), 0-8.2% (median 1.0%) and 0-6.6% (median 1.2%). All 64 runs
    below the follower, so any two seeds pass. With XLA's generated code held to AVX2, as on a CPU without AVX-512
    (`XLA_FLAGS=--xla_cpu_max_isa=AVX2`), the 16 seeds gave those figures again, and this
    test's own program (seeds 0-2) 0%, 0.4%, 0.4% with the project's options and 1.2%, 0.8%, 0% with XLA's
    defaults."""
    learned, followed = obstacle_collisions((0, 1))
    assert followed >= 0.05, f"the follower collided in only {followed:.1%}: the test map is too easy"
    assert np.all(learned < followed), f"learned collision rates {np.round(learned, 3)}, follower {followed:.3f}"


def active_discs(o: obstacles.Obstacles) -> np.ndarray:
    """bool[n, K]: the discs in their episode (not parked); with the parked ones asserted still and parked."""
    active = np.asarray(o.pos[..., 0]) > obstacles.PARKED / 2
    for leaf in (o.pos, o.prev):
        np.testing.assert_array_equal(np.asarray(leaf)[~active], obstacles.PARKED)
    np.testing.assert_array_equal(np.asarray(o.vel)[~active], 0.0)
    np.testing.assert_array_equal(active, np.arange(active.shape[1]) < active.sum(1, keepdims=True))  # the first ones
    return active


@pytest.mark.slow
def test_a_mix_of_densities_draws_every_count_and_parked_discs_change_nothing(room_map):
    """With `min_count` each episode draws how many of its K discs take part, uniformly in [min, K]:
    over 256 resets every count of 0-4 occurs about 51 times (integer draws, the same on any machine),
    the first `count` discs are the ones in the episode and the others wait parked and still, through the
    batched step's motion and resets. A parked disc changes nothing: the episodes with at most 2 discs
    step as the same episodes do in a program with K = 2 (their first two discs), until they end: the same
    positions, rewards, terminations and collisions, and the same patches (another program: to 1e-4, as in
    the test above)."""
    with pytest.raises(ValueError, match="--disc-min-count"):
        nav.make_params(room_map, discs=Discs(count=4, min_count=5))
    assert nav.make_params(room_map, discs=Discs(count=4, min_count=4)).discs.min_count == -1  # all: the fixed program
    mixed = nav.make_params(room_map, discs=Discs(count=4, min_count=0), max_steps=30)
    counts = np.bincount(active_discs(reset(jax.random.PRNGKey(5), mixed, 256)[1].obstacles).sum(1), minlength=5)
    assert len(counts) == 5 and np.all((counts >= 30) & (counts <= 75)), counts  # binomial sd 6.4: 3 sd and more
    few = nav.make_params(room_map, discs=2, max_steps=30)
    _, s4 = reset(jax.random.PRNGKey(3), mixed, 256)
    s2 = s4.replace(obstacles=jax.tree_util.tree_map(lambda x: x[:, :2], s4.obstacles))
    alive = active_discs(s4.obstacles).sum(1) <= 2  # the episodes both programs hold, until they end
    assert 0.5 < alive.mean() < 0.7
    step4 = jax.jit(lambda k, s, a: nav.vector_step(k, s, a, mixed))
    step2 = jax.jit(lambda k, s, a: nav.vector_step(k, s, a, few))
    hits = 0
    for t in range(30):
        a = nav.random_actions(jax.random.PRNGKey(100 + t), 256)
        o4, s4, r4, te4, tr4, i4 = step4(jax.random.PRNGKey(t), s4, a)
        o2, s2, r2, te2, tr2, i2 = step2(jax.random.PRNGKey(t), s2, a)
        active_discs(s4.obstacles)
        same_floats(np.asarray(r4)[alive], np.asarray(r2)[alive], atol=1e-4)
        np.testing.assert_array_equal(np.asarray(te4)[alive], np.asarray(te2)[alive])
        np.testing.assert_array_equal(np.asarray(i4["collision"])[alive], np.asarray(i2["collision"])[alive])
        hits += int(np.sum(np.asarray(i4["collision"])[alive]))
        alive &= ~np.asarray(te4 | tr4)  # an episode that ended is followed by a new one, drawn differently
        same_floats(np.asarray(s4.pos)[alive], np.asarray(s2.pos)[alive], atol=1e-4)
        same_floats(np.asarray(o4.patch)[alive], np.asarray(o2.patch)[alive], atol=1e-4)
    assert hits > 0  # the discs that take part were met: 12 collisions under both settings, and compiled as a user's run is
