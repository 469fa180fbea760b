"""Map banks and geodesic guidance: sampling, stacking, guidance in a U-trap, and learning with it."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import learning_jit

from jaxnav.config import PAPER, TrainConfig
from jaxnav.control import rollout
from jaxnav.env import nav, obstacles, physics
from jaxnav.learn import ddpg
from jaxnav.maps import geodesic, mapgen
from jaxnav.maps.grid import build_map, goal_pairs, wall_distance
from jaxnav.train import bank, trainer

BANK_SHAPES = [(16, 16), (20, 24), (18, 14)]


@pytest.fixture(scope="module")
def map_bank(room_map):
    maps = [room_map] + [build_map(mapgen.scattered(h, w, seed=k, target=0.12, r_min=1.0, r_max=2.0),
                                   name=f"m{k}", min_goal_dist=4.0) for k, (h, w) in enumerate(BANK_SHAPES[1:])]
    tables = [goal_pairs(m, 6, 16, seed=0, min_goal_dist=4.0) for m in maps]
    return maps, nav.make_bank_params(maps, tables, guidance="geodesic")


def test_bank_of_one_map_is_make_params(room_map):
    one = nav.make_bank_params([room_map], [room_map.pairs])
    ref = nav.make_params(room_map)
    for a, b in zip(jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(ref)):
        np.testing.assert_array_equal(a, b)
    assert nav.num_maps(one) == 1 and nav.map_shape(one) == room_map.blocked.shape


@pytest.mark.slow
def test_bank_resets_and_steps_stay_in_their_map(map_bank):
    maps, params = map_bank
    n = 512
    pitch = params.map.hw[0] + 2 * physics.PAD
    obs, state = jax.jit(lambda k: nav.vector_reset(k, params, n))(jax.random.PRNGKey(0))
    idx = np.floor(np.asarray(state.pos[:, 0]) / pitch).astype(int)
    assert nav.num_maps(params) == 3 and set(idx) == {0, 1, 2}  # every map drawn, none out of range
    step = jax.jit(lambda k, s, a: nav.vector_step(k, s, a, params))
    key = jax.random.PRNGKey(1)
    for t in range(40):
        key, k_a, k_s = jax.random.split(key, 3)
        first = state
        obs, state, r, term, trunc, info = step(k_s, state, nav.random_actions(k_a, n))
        for s in (first, state):
            pos, goal = np.asarray(s.pos), np.asarray(s.goal)
            k = np.floor(pos[:, 0] / pitch).astype(int)
            assert np.all((k >= 0) & (k < 3)) and np.all(np.floor(goal[:, 0] / pitch).astype(int) == k)
            for e in range(0, n, 37):  # a sample of envs: position and goal free and connected in their own map
                m = maps[k[e]]
                a = np.floor(pos[e] - [k[e] * pitch, 0]).astype(int)
                b = np.floor(goal[e] - [k[e] * pitch, 0]).astype(int)
                assert not m.blocked[tuple(a)] and m.labels[tuple(a)] == m.labels[tuple(b)]
    # a bank env's patch is the single map's patch at the local position (two programs: bilinear weights of
    # values in [0, 1], to a few units in fp32's last place; measured equal)
    e = int(np.nonzero(k == 1)[0][0])
    single = nav.make_params(maps[1])
    local = state.pos[e] - jnp.array([pitch, 0.0])
    np.testing.assert_allclose(obs.patch[e], physics.patch_slice(single.map.occupancy, local, 11), rtol=0, atol=1e-6)


def test_geodesic_sample_at_cell_centres_equals_the_field(map_bank):
    maps, params = map_bank
    m = maps[1]
    slot = int(np.nonzero(np.asarray(params.map.slot_row0) > 0)[0][0])  # a field of map 1
    pad = geodesic.FIELD_PAD
    field = np.asarray(params.map.fields[slot])[pad:-pad, pad:-pad]
    cells = np.argwhere(field < geodesic.BIG / 2)
    assert len(cells) > 50 and not m.blocked[cells[:, 0], cells[:, 1]].any()  # reachable cells are free in map 1
    got = jax.jit(jax.vmap(lambda c: geodesic.sample(params.map.fields, slot, c + 0.5)[0]))(jnp.asarray(cells, jnp.float32))
    np.testing.assert_allclose(np.asarray(got), field[cells[:, 0], cells[:, 1]], rtol=1e-6)


def test_gradient_never_reads_across_a_thin_wall():
    # two corridors separated by a one-cell wall, joined only at the far left: the goal is at the top right,
    # so beside the wall in the bottom corridor the distance is large and across the wall small
    blocked = np.zeros((7, 20), bool)
    blocked[3, 2:] = True
    fields = geodesic.field_table(blocked, np.array([[1, 18]]))
    d, g = geodesic.sample(fields, 0, jnp.array([4.5, 15.5]))
    assert float(d) > 20
    top = geodesic.sample(fields, 0, jnp.array([2.5, 15.5]))[0]
    assert float(d) - float(top) > 20  # across the wall the field is far lower ...
    assert abs(float(g[0])) < 0.5  # ... yet it does not pull through the wall (a finite difference across it would)
    assert float(g[1]) > 0.9  # descent is to the left, along the corridor, towards the opening


def test_geodesic_guidance_in_a_u_trap_points_away_from_the_goal():
    blocked = mapgen.utrap_map(40)
    m = build_map(blocked, name="utrap")
    start, goal = np.array([20, 20]), np.array([6, 20])  # inside the U (open at the bottom), goal above its top
    table = np.array([[*start, *goal]], np.int32)
    geo = nav.make_bank_params([m], [table], guidance="geodesic")
    euc = nav.make_bank_params([m], [table])
    s = nav.EnvState(pos=jnp.asarray(start + 0.5, jnp.float32), goal=jnp.asarray(goal + 0.5, jnp.float32),
                     time=jnp.int32(0), slot=jnp.int32(0), obstacles=obstacles.none())
    g_geo, g_euc = nav.observe(s, geo).goal, nav.observe(s, euc).goal
    assert float(g_euc[0]) < 0 and float(g_geo[0]) > 0  # straight line: up; geodesic: down, out of the U
    # the reward's distance is the shortest path, longer than the straight line
    _, d_geo = nav.goal_signal(s.pos, s.goal, s.slot, geo)
    assert float(d_geo) > np.linalg.norm(start - goal) + 10


def test_procedural_maps_are_varied_and_usable():
    kinds = set()
    for seed in range(10):
        kind, blocked = mapgen.procedural_map(48, seed)
        kinds.add(kind)
        build_map(blocked, name=kind)  # raises when a map has no valid start/goal pair
        assert blocked.shape[0] <= 48 and blocked.shape[1] <= 48
    assert kinds == {"scattered", "rooms", "corridors", "traps", "maze"}


def test_narrow_mazes_have_six_cell_corridors_and_join_the_bank_first():
    widest = lambda b: float(wall_distance(b)[~b].max())  # 3.5 where 6-cell corridors meet; 7-9 give 4.5 or more
    assert widest(mapgen.procedural_map(64, 4)[1]) >= 4.5  # the bank's own mazes
    for seed in (mapgen.NARROW_SEED, mapgen.NARROW_SEED + 1):
        b, wall = mapgen.narrow_maze_map(64, seed), 1 + seed % 2
        assert b[:wall].all() and not b[wall].all() and b.shape[0] <= 64  # walls 1 or 2 thick as the seed is even or odd
        assert widest(b) == 3.5
        build_map(b, name="narrow")  # its junctions hold starts and goals 3 cells from the walls
    cfg = TrainConfig(narrow_mazes=2, procedural=1)
    names = [m.name for m in bank.bank_for(cfg)]
    assert cfg.generated_maps == 3 == len(names)
    assert names == [f"narrow-maze-{mapgen.NARROW_SEED}", f"narrow-maze-{mapgen.NARROW_SEED + 1}", "procedural-0-scattered"]
    assert TrainConfig(narrow_mazes=2, procedural=0).map_names == []  # no train.png added beside them
    assert TrainConfig(map="room16.png", narrow_mazes=1).procedural_maps == 0


# A short run on a tiny map: constant learning rates and a longer random warm-up than the defaults keep it
# from collapsing early (the actor saturating at a corner of the action box before the critic has learned
# anything), which with the defaults' settings happened in 3 of 8 seeds.
UTRAP_LEARN = TrainConfig(**PAPER, num_envs=64, total_steps=64 * 500, batch_size=128, updates_per_iter=4,
                          buffer_size=20_000, warmup_steps=6400, lr_decay=1.0, conv="8x3x2", hidden="64,64",
                          goal_features=16,
                          max_steps=100, min_goal_dist=4.0, min_clearance=2.0, goals_per_map=256)


def trap_episodes(size: int, n: int) -> np.ndarray:
    """Start cells inside the U of `mapgen.utrap_map(size)`, goal cells above its closed top."""
    rng = np.random.default_rng(0)
    a, b = size // 4, 3 * size // 4
    starts = np.stack([rng.integers(a + 4, b, n), rng.integers(a + 3, b - 3, n)], 1)
    goals = np.stack([rng.integers(2, a - 2, n), rng.integers(a + 2, b - 2, n)], 1)
    return np.concatenate([starts, goals], 1).astype(np.int32)


def trap_success(guidance: str, seeds) -> np.ndarray:
    """Per seed (trained vmapped in one program): the target actor's success rate on 64 episodes that start
    inside the U with the goal behind its closed top."""
    m = build_map(mapgen.utrap_map(24), name="utrap", min_goal_dist=4.0, min_clearance=2.0)
    cfg = dataclasses.replace(UTRAP_LEARN, guidance=guidance)
    params = bank.env_params_for([m], cfg)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    ts, _ = learning_jit(jax.vmap(trainer.make_train(cfg, params)))(keys)
    trap = trap_episodes(24, 64)
    ev = nav.make_bank_params([m], [trap], guidance=guidance, max_steps=150)
    centres = jnp.asarray(trap + 0.5, jnp.float32)
    starts = nav.states_at(jax.random.PRNGKey(0), centres[:, :2], centres[:, 2:], ev, slot=ev.map.pair_slot)
    act = ddpg.greedy_act(ddpg.make_networks(cfg.learner))
    run_one = lambda p: rollout.run_greedy(act, p, ev, jax.random.PRNGKey(0), 64, starts=starts).success
    return np.asarray(learning_jit(jax.vmap(run_one))(ts.learner.actor_target)).mean(axis=1)


ESCAPED = 0.5  # a seed that reaches the goal from inside the U in at least this share of episodes


@pytest.mark.slow
def test_u_trap_learning_with_geodesic_guidance():
    """Trained 32,000 steps per seed on a 24x24 map with one U-trap, geodesic guidance gets out of the trap:
    at least one of 4 seeds reaches the goal from inside the U in at least half the episodes (straight-line
    guidance, below, never does).

    Measured with `tests/learning_margins.py` (seeds 0-15 on an Intel Xeon with AVX-512, under the project's
    compiler options and under JAXNAV_XLA_DEFAULTS=1). As the suite compiles: 23 of the 32 runs reach >=
    98%, the others 59%, 56%, 56%, 55%, 28%, 16%, 0%, 0%, 0% (seed 11 fails under both settings). As a
    user's run compiles (JAXNAV_TEST_XLA_FLAGS=): 27 of 32 >= 98%, the others 72%, 59%, 59%, 0%, 0%. So a
    seed stays below 50% with probability about 0.16 (5 of 32; 7 of all 64), and all 4 do with probability
    about 0.0007 (at least 2 of 6 seeds would fail with about 0.0005, for half as much training again). This
    test's own program (seeds 0-3, four at a time; another program than the 16 at a time above, so other
    roundings) gives 4 x 100% with the project's options and with XLA's defaults, as the suite compiles
    (`learning_margins.py --only trap --seeds 4`), and again with XLA's generated code held to AVX2, as on a
    CPU without AVX-512 (`XLA_FLAGS=--xla_cpu_max_isa=AVX2`; the 16 seeds gave the figures above again)."""
    rates = trap_success("geodesic", range(4))
    assert np.sum(rates >= ESCAPED) >= 1, f"geodesic guidance: trap success per seed {np.round(rates, 3)}"


@pytest.mark.slow
def test_u_trap_defeats_straight_line_guidance():
    """The paper's straight-line guidance, trained the same way, stays in the trap: two seeds, both below
    30%; measured 0% in all 64 runs above (seeds 0-15, both compiler settings, as the suite and as a
    user's run compile), and in this test's own program under both settings with XLA's generated code held
    to AVX2 (`XLA_FLAGS=--xla_cpu_max_isa=AVX2`)."""
    rates = trap_success("euclidean", range(2))
    assert np.all(rates <= 0.3), f"euclidean guidance escaped the trap: success per seed {np.round(rates, 3)}"
