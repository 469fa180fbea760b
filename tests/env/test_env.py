"""The environment: invariants under random play, sampling, vmap, determinism, tracing."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import reset
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxnav.env import nav, physics
from jaxnav.maps.grid import components


def segment_enters_square(p0, p1, cell, depth=1e-5):
    """Whether the segment p0-p1 passes more than `depth` inside the open unit square at `cell`.

    Written independently of the env: clip the segment's parameter to the square shrunk by `depth`
    (Liang-Barsky) and see whether anything is left.
    """
    lo, hi = 0.0, 1.0
    for ax in range(2):
        a, b = cell[ax] + depth, cell[ax] + 1 - depth
        d = p1[ax] - p0[ax]
        if abs(d) < 1e-12:
            if not (a < p0[ax] < b):
                return False
            continue
        t0, t1 = sorted(((a - p0[ax]) / d, (b - p0[ax]) / d))
        lo, hi = max(lo, t0), min(hi, t1)
    return lo < hi


def check_step(blocked, labels, p0, bend, p1):
    h, w = blocked.shape
    for q in (bend, p1):
        i, j = np.floor(q).astype(int)
        assert 0 <= i < h and 0 <= j < w and not blocked[i, j], f"agent inside blocked cell at {q}"
    assert labels[tuple(np.floor(p1).astype(int))] == labels[tuple(np.floor(p0).astype(int))], "changed component"
    pad = np.pad(blocked, 1, constant_values=True)
    for a, b in ((p0, bend), (bend, p1)):
        lo = np.floor(np.minimum(a, b)).astype(int) - 1
        hi = np.floor(np.maximum(a, b)).astype(int) + 1
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                if pad[i + 1, j + 1]:
                    assert not segment_enters_square(a, b, (i, j)), f"segment {a}->{b} crosses cell {(i, j)}"


N_AGENTS, N_STEPS, SIZE = 32, 16, 12


@jax.jit
def random_walk(occ, starts, actions):
    """N_AGENTS agents, N_STEPS moves each: positions before, bend points, positions after."""
    def body(pos, a):
        new, bend, _ = jax.vmap(physics.move, (None, 0, 0))(occ, pos, a)
        return new, (pos, bend, new)
    return jax.lax.scan(body, starts, actions)[1]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), density=st.floats(0.05, 0.45))
def test_random_play_never_enters_walls(seed, density):
    # 25 maps x 32 agents x 16 steps = 12,800 steps
    rng = np.random.default_rng(seed)
    blocked = rng.random((SIZE, SIZE)) < density
    blocked[rng.integers(SIZE), rng.integers(SIZE)] = False
    free = np.argwhere(~blocked)
    starts = free[rng.integers(len(free), size=N_AGENTS)] + rng.uniform(0.01, 0.99, (N_AGENTS, 2))
    actions = rng.uniform(-1.3, 1.3, (N_STEPS, N_AGENTS, 2))
    # some exact diagonals and axis-aligned moves, the cases where corners and faces are hit exactly
    actions[::3, ::2] = np.sign(actions[::3, ::2])
    starts[::4] = np.floor(starts[::4]) + 0.5
    out = random_walk(jnp.asarray(physics.pad_occupancy(blocked)), jnp.asarray(starts, jnp.float32),
                      jnp.asarray(actions, jnp.float32))
    p0, bend, p1 = (np.asarray(x, np.float64) for x in out)
    labels = components(blocked)
    for t in range(N_STEPS):
        for k in range(N_AGENTS):
            check_step(blocked, labels, p0[t, k], bend[t, k], p1[t, k])


def test_start_goal_table_is_valid(train_map):
    m = train_map
    s, g = m.pairs[:, :2], m.pairs[:, 2:]
    assert np.all(~m.blocked[s[:, 0], s[:, 1]]) and np.all(~m.blocked[g[:, 0], g[:, 1]])
    assert np.all(m.wall_dist[s[:, 0], s[:, 1]] >= 3.0) and np.all(m.wall_dist[g[:, 0], g[:, 1]] >= 3.0)
    assert np.all(m.labels[s[:, 0], s[:, 1]] == m.labels[g[:, 0], g[:, 1]])
    assert np.all(np.linalg.norm(s - g, axis=1) >= 10.0)
    assert len(np.unique(m.pairs, axis=0)) > 0.9 * len(m.pairs)  # a real spread, not a few repeated pairs


def test_reset_samples_valid_points(train_map):
    params = nav.make_params(train_map)
    _, state = reset(jax.random.PRNGKey(3), params, 2000)
    pos, goal = np.asarray(state.pos), np.asarray(state.goal)
    for q in (pos, goal):
        cell = np.floor(q).astype(int)
        assert np.all(~train_map.blocked[cell[:, 0], cell[:, 1]])
        assert np.all(train_map.wall_dist[cell[:, 0], cell[:, 1]] >= 3.0)
    assert np.all(np.linalg.norm(pos - goal, axis=1) >= 10.0 - np.sqrt(2))
    ci, cg = np.floor(pos).astype(int), np.floor(goal).astype(int)
    assert np.all(train_map.labels[ci[:, 0], ci[:, 1]] == train_map.labels[cg[:, 0], cg[:, 1]])


def test_fresh_states_are_the_reset_states(train_map):
    """Evaluation's compiled starts are `vector_reset`'s states (another program, which also computes the
    observations: its floats may round differently, its cells and counts are exact); so are `given_states`
    those of `states_at`."""
    params = nav.make_params(train_map, discs=3)
    key = jax.random.PRNGKey(5)
    ours, theirs = nav.fresh_states(key, params, 64), reset(key, params, 64)[1]
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(theirs)):
        assert a.shape == b.shape and a.dtype == b.dtype
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(np.floor(ours.pos), np.floor(theirs.pos))
    given = nav.given_states(key, theirs.pos, theirs.goal, params)
    np.testing.assert_array_equal(given.pos, theirs.pos)
    assert given.obstacles.pos.shape == (64, 3, 2) and np.all(given.time == 0)


@pytest.fixture(scope="module")
def rollout(train_map):
    params = nav.make_params(train_map)
    traces = []

    def step(key, state, action):
        traces.append(1)
        return nav.vector_step(key, state, action, params)

    step = jax.jit(step)
    return params, step, traces


def run(params, step, key, n, steps):
    obs, state = reset(key, params, n)
    out = []
    for k in jax.random.split(key, steps):
        a = nav.random_actions(jax.random.fold_in(k, 1), n)
        obs, state, r, te, tr, info = step(k, state, a)
        out.append((np.asarray(state.pos), np.asarray(r)))
    return obs, state, r, te, tr, info, out


def test_vmap_shapes_and_dtypes(rollout):
    params, step, _ = rollout
    obs, state, r, te, tr, info, _ = run(params, step, jax.random.PRNGKey(0), 512, 3)
    assert obs.patch.shape == (512, 11, 11) and obs.patch.dtype == jnp.float32
    assert obs.goal.shape == (512, 2) and obs.goal.dtype == jnp.float32
    assert state.pos.dtype == jnp.float32 and state.goal.dtype == jnp.float32 and state.time.dtype == jnp.int32
    assert r.shape == (512,) and r.dtype == jnp.float32
    assert te.dtype == jnp.bool_ and tr.dtype == jnp.bool_ and info["contact"].dtype == jnp.bool_
    assert info["final_obs"].patch.shape == (512, 11, 11)
    # reset and step give identical pytrees (structure, shapes, dtypes)
    _, fresh = reset(jax.random.PRNGKey(1), params, 512)
    spec = lambda t: jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), t)
    assert spec(fresh) == spec(state)


def test_same_key_same_trajectory_and_one_trace(rollout):
    params, step, traces = rollout
    *_, a = run(params, step, jax.random.PRNGKey(7), 512, 60)
    *_, b = run(params, step, jax.random.PRNGKey(7), 512, 60)
    *_, c = run(params, step, jax.random.PRNGKey(8), 512, 60)
    for (pa, ra), (pb, rb) in zip(a, b):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(a[-1][0], c[-1][0])
    assert len(traces) == 1, f"step was traced {len(traces)} times"


def test_truncation_and_auto_reset(train_map):
    params = nav.make_params(train_map, max_steps=5)
    reset_one, step = jax.jit(nav.reset), jax.jit(nav.step)  # one program each (eagerly, one per operation)
    obs, state = reset_one(jax.random.PRNGKey(0), params)
    zero = jnp.zeros(2)
    for t in range(5):
        obs, state, r, te, tr, info = step(jax.random.PRNGKey(t), state, zero, params)
    assert bool(tr) and not bool(te)
    assert int(state.time) == 0 and int(info["length"]) == 5
    # the final observation is the pre-reset one: the agent never moved
    np.testing.assert_allclose(info["final_pos"], reset_one(jax.random.PRNGKey(0), params)[1].pos)


def test_reaching_goal_terminates_and_pays(train_map):
    params = nav.make_params(train_map)
    _, state = nav.reset(jax.random.PRNGKey(0), params)
    state = state.replace(goal=state.pos + jnp.array([0.0, 1.5]))
    _, nxt, r, te, tr, info = nav.step(jax.random.PRNGKey(1), state, jnp.array([0.0, 1.0]), params)
    assert bool(te) and not bool(tr)
    d_wall = float(info["d_wall"])
    expected = 10.0 - 0.05 * 0.5 + float(physics.margin_penalty(jnp.float32(d_wall), 0.3, 1.75, 6.0))
    assert float(r) == pytest.approx(expected, abs=1e-4)
    # a goal passed through mid-step still counts (the path passes within the radius)
    state = state.replace(goal=state.pos + jnp.array([0.0, 0.6]))
    _, _, _, te, _, _ = nav.step(jax.random.PRNGKey(1), state, jnp.array([0.0, 1.0]), params)
    assert bool(te)


def test_margin_switch(train_map):
    on, off = nav.make_params(train_map), nav.make_params(train_map, use_margin=0.0)
    _, state = nav.reset(jax.random.PRNGKey(0), on)
    state = state.replace(pos=jnp.array([0.5, 0.5]))  # corner of the map, next to the border
    r_on = nav.step_env(state, jnp.zeros(2), on)[1]
    r_off = nav.step_env(state, jnp.zeros(2), off)[1]
    assert float(r_on) < float(r_off)
    assert float(r_off) == pytest.approx(-0.05 * float(jnp.linalg.norm(state.goal - state.pos)), rel=1e-5)


def test_actions_are_clipped(train_map):
    params = nav.make_params(train_map)
    _, state = nav.reset(jax.random.PRNGKey(2), params)
    state = state.replace(pos=jnp.array([37.5, 37.5]))
    a = nav.step_env(state, jnp.array([5.0, -9.0]), params)[0].pos
    b = nav.step_env(state, jnp.array([1.0, -1.0]), params)[0].pos
    np.testing.assert_array_equal(a, b)


def test_unknown_constant_is_refused(train_map):
    with pytest.raises(TypeError, match="c9"):
        nav.make_params(train_map, c9=1.0)


def test_numpy_oracle_agrees(train_map):
    from jaxnav.env.numpy_env import NumpyNavEnv
    params = nav.make_params(train_map)
    ref = NumpyNavEnv(train_map)
    rng = np.random.default_rng(0)
    free = np.argwhere(~train_map.blocked)
    n = 400
    pos = (free[rng.integers(len(free), size=n)] + rng.uniform(0, 1, (n, 2))).astype(np.float32)
    goal = (free[rng.integers(len(free), size=n)] + rng.uniform(0, 1, (n, 2))).astype(np.float32)
    act = rng.uniform(-1.2, 1.2, (n, 2)).astype(np.float32)
    state = nav.states_at(jax.random.PRNGKey(0), jnp.asarray(pos), jnp.asarray(goal), params)
    nxt, r, term, info = jax.jit(jax.vmap(nav.step_env, (0, 0, None)))(state, jnp.asarray(act), params)
    obs = jax.vmap(nav.observe, (0, None))(state, params)
    for k in range(n):
        ref.pos, ref.goal, ref.t = pos[k].astype(np.float64), goal[k].astype(np.float64), 0
        patch, g = ref.observe()
        np.testing.assert_allclose(obs.patch[k], patch, atol=1e-5)
        np.testing.assert_allclose(obs.goal[k], g, atol=1e-6)
        _, rr, te, _, inf = ref.step(act[k])
        np.testing.assert_allclose(nxt.pos[k], inf["final_pos"], atol=1e-4, err_msg=f"case {k}")
        assert bool(term[k]) == te and bool(info["contact"][k]) == inf["contact"]
        assert float(r[k]) == pytest.approx(rr, abs=1e-3)


@pytest.mark.slow
def test_greedy_rollout_tail_equals_stepping_everyone(room_map):
    """run_greedy finishes the last few of `TAIL_MIN_EPISODES` or more episodes on their own; each
    episode's outcome is the same as when all n keep stepping until the last has ended."""
    from jaxnav.control import rollout
    params = nav.make_params(room_map, max_steps=60)
    act = lambda p, obs, state: jnp.clip(p * obs.goal, -1.0, 1.0)  # head straight for the goal: can get stuck

    def everyone(p, key, n):
        c = jax.lax.while_loop(lambda c: ~jnp.all(c.done), lambda c: rollout._advance(c, act, p, params),
                               rollout._start(key, params, n, None, 0))
        return c.ep

    key, p, n = jax.random.PRNGKey(5), jnp.float32(5.0), rollout.TAIL_MIN_EPISODES
    jaxpr = lambda n: jax.make_jaxpr(lambda p: rollout.run_greedy(act, p, params, key, n))(p)
    loops = lambda n: [e.primitive.name for e in jaxpr(n).eqns].count("while")  # at the top level
    assert (loops(n), loops(n - 1)) == (2, 1)  # fewer episodes have no tail: the step is compiled once
    fast = jax.jit(lambda p: rollout.run_greedy(act, p, params, key, n))(p)
    ref = jax.jit(lambda p: everyone(p, key, n))(p)
    assert 1 <= int(jnp.sum(ref.length == 60)) <= n // 8  # a timeout, left to the tail with a few others
    for name in ("success", "length", "contacts"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
    np.testing.assert_allclose(fast.ret, ref.ret, rtol=1e-5)
