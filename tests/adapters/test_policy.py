"""The Policy for use outside the project: the same actions as the evaluation's, on NumPy, from a map."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.adapters import policy
from jaxnav.config import PAPER, TrainConfig
from jaxnav.env import nav
from jaxnav.learn import ddpg
from jaxnav.maps.files import resolve_map_path
from jaxnav.maps.grid import load_map
from jaxnav.train import bank, checkpoint, trainer

SMALL = TrainConfig(**PAPER, map="room16.png", num_envs=4, buffer_size=16, conv="4x3x2", hidden="32", goal_features=8,
                    min_goal_dist=4.0)


def saved(tmp_path, **changes) -> str:
    """A checkpoint of a freshly initialised run (the Policy does not care whether it was trained, and
    reads only the learner: the rest of the state is zeros of its shapes, compiled for nothing)."""
    cfg = dataclasses.replace(SMALL, **changes)
    maps = bank.bank_for(cfg)
    params = bank.env_params_for(maps, cfg)
    keys = jnp.stack([jax.random.PRNGKey(1)])
    shapes = jax.eval_shape(jax.vmap(lambda k: trainer.init_state(k, params, cfg)), keys)
    learner = jax.jit(jax.vmap(lambda k: ddpg.init_learner(k, cfg.learner, params.patch_size)))(keys)
    ts = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), shapes).replace(learner=learner)
    path = str(tmp_path / "checkpoint.ckpt")
    checkpoint.save(path, cfg, [(m.name, m.blocked) for m in maps], jax.device_get(ts), {"chunks": 0, "rows": [],
                                                                                         "timing": []})
    return path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return saved(tmp_path_factory.mktemp("policy"))


def test_policy_equals_the_actor_and_takes_numpy(run_dir):
    pi = policy.load(run_dir)
    loaded = checkpoint.load(run_dir)
    nets = ddpg.make_networks(loaded.config.learner)
    target = jax.tree_util.tree_map(lambda x: jnp.asarray(x[0]), loaded.state["learner"]["actor_target"])
    rng = np.random.default_rng(0)
    patches = rng.uniform(0, 1, (5, 11, 11)).astype(np.float32)
    goals = rng.uniform(-0.7, 0.7, (5, 2)).astype(np.float32)
    want = np.asarray(nets.actor_fn(target, jnp.asarray(patches), jnp.asarray(goals)))
    got = pi(patches, goals)
    assert isinstance(got, np.ndarray) and got.shape == (5, 2)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(pi(patches[2], goals[2]), want[2], rtol=1e-5, atol=1e-6)  # one, unbatched


def test_act_builds_the_environments_observation(run_dir):
    pi = policy.load(run_dir)
    m = load_map(resolve_map_path("room16.png"), min_goal_dist=4.0)
    params = nav.make_params(m)
    pos, goal = np.array([3.3, 4.6], np.float32), np.array([12.5, 11.2], np.float32)
    state = nav.states_at(jax.random.PRNGKey(0), jnp.asarray([pos]), jnp.asarray([goal]), params)
    obs = jax.vmap(nav.observe, (0, None))(state, params)
    want = pi(np.asarray(obs.patch[0]), np.asarray(obs.goal[0]))
    np.testing.assert_allclose(pi.act(m.blocked, pos, goal), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(pi.act(m.blocked.tolist(), pos.tolist(), goal.tolist()), want, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("changes", [{"guidance": "geodesic"}, {"disc_count": 2},
                                     {"guidance": "geodesic", "guidance_descent": "upwind"}])
def test_act_under_geodesic_guidance_and_with_obstacles(tmp_path, changes):
    pi = policy.load(saved(tmp_path, **changes))
    m = load_map(resolve_map_path("room16.png"), min_goal_dist=4.0)
    pos, goal = np.array([3.3, 4.6], np.float32), np.array([12.5, 11.2], np.float32)
    cells = np.floor(np.concatenate([pos, goal]))[None].astype(np.int32)
    params = nav.make_bank_params([m], [cells], guidance=pi.config.guidance, discs=pi.config.disc_count,
                                  descent=pi.config.guidance_descent)
    centres = jnp.array([[7.5, 7.5], [10.0, 3.0]])
    o = nav.obstacles.Obstacles(pos=centres[: pi.config.disc_count], vel=jnp.zeros((pi.config.disc_count, 2)),
                                prev=centres[: pi.config.disc_count] - 0.3)
    state = nav.EnvState(pos=jnp.asarray(pos), goal=jnp.asarray(goal), time=jnp.int32(0), slot=jnp.int32(0), obstacles=o)
    obs = nav.observe(state, params)
    want = pi(np.asarray(obs.patch), np.asarray(obs.goal))
    got = pi.act(m.blocked, pos, goal, *((o.pos, o.prev) if pi.config.disc_count else ()))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    if pi.config.guidance_descent == "upwind":  # the two descents differ here: the policy used its own
        central = nav.observe(state, params.replace(descent="central")).goal
        assert np.abs(np.asarray(central) - np.asarray(obs.goal)).max() > 1e-3
    if pi.config.disc_count:
        with pytest.raises(ValueError, match="moving obstacles"):
            pi.act(m.blocked, pos, goal)


@pytest.mark.slow
def test_new_goals_are_built_at_once_and_compile_nothing_new(tmp_path):
    """Under geodesic guidance the fields of a call's new goal cells are built in one batched call and kept;
    a call with another number of distinct goals reuses the compiled observation, and gives each agent the
    action it gets alone."""
    path = saved(tmp_path, guidance="geodesic")
    pi, fresh = policy.load(path), policy.load(path)  # `fresh` sees each goal alone
    m = load_map(resolve_map_path("room16.png"), min_goal_dist=4.0)
    free = np.argwhere(~m.blocked)[::7] + 0.5
    pos = np.repeat(free[:1], 5, axis=0).astype(np.float32)
    pi.act(m.blocked, pos, free[1:6])  # 5 distinct goals: one compilation
    compiled = policy.observations._cache_size()
    got = pi.act(m.blocked, pos, free[[3, 8, 9, 9, 10]])  # 4 distinct, 3 of them new
    assert policy.observations._cache_size() == compiled
    table, index = next(iter(pi._fields.values()))
    assert len(index) == 8 and table.shape[0] == 64  # one batch of rows holds them all
    for k, g in enumerate(free[[3, 8, 9, 9, 10]]):
        np.testing.assert_allclose(got[k], fresh.act(m.blocked, pos[k], g), rtol=1e-5, atol=1e-6)


def test_load_refuses_what_it_cannot_use(run_dir, tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="not found"):
        policy.load(str(tmp_path / "nothing"))
    with pytest.raises(ValueError, match="seeds 0 to 0"):
        policy.load(run_dir, seed=3)


@pytest.mark.slow
def test_act_takes_a_batch_of_agents_and_names_a_wrong_shape(run_dir, tmp_path):
    """n agents at once give the n single answers; geodesic guidance gives each agent its own goal's field."""
    for pi in (policy.load(run_dir), policy.load(saved(tmp_path, guidance="geodesic"))):
        m = load_map(resolve_map_path("room16.png"), min_goal_dist=4.0)
        pos = np.array([[3.3, 4.6], [8.2, 9.9], [12.1, 3.4]], np.float32)
        goal = np.array([[12.5, 11.2], [3.5, 3.5], [12.5, 11.2]], np.float32)
        both = pi.act(m.blocked, pos, goal)
        assert both.shape == (3, 2)
        for k in range(3):
            np.testing.assert_allclose(both[k], pi.act(m.blocked, pos[k], goal[k]), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"expected a patch \[11, 11\] and a goal \[2\].*got a patch \[5, 5\]"):
        pi(np.zeros((5, 5)), np.zeros(2))
    with pytest.raises(ValueError, match=r"got a patch \[3, 11, 11\] and a goal \[4, 2\]"):
        pi(np.zeros((3, 11, 11)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"act: expected a position and a goal .* got \[3\] and \[2\]"):
        pi.act(m.blocked, np.zeros(3), np.zeros(2))
