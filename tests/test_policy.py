"""The Policy for use outside the project: the same actions as the evaluation's, on NumPy, from a map."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import checkpoint, ddpg, env, policy, run, trainer
from jaxnav.config import TrainConfig
from jaxnav.maps import load_map, resolve_map_path

SMALL = TrainConfig(map="room16.png", num_envs=4, buffer_size=16, conv="4x3x2", hidden="32", goal_features=8,
                    min_goal_dist=4.0)


def saved(tmp_path, **changes) -> str:
    """A checkpoint of a freshly initialised run (the Policy does not care whether it was trained, and
    reads only the learner: the rest of the state is zeros of its shapes, compiled for nothing)."""
    cfg = dataclasses.replace(SMALL, **changes)
    maps = run.bank_for(cfg)
    params = run.env_params_for(maps, cfg)
    keys = jnp.stack([jax.random.PRNGKey(1)])
    shapes = jax.eval_shape(jax.vmap(lambda k: trainer.init_state(k, params, cfg)), keys)
    learner = jax.jit(jax.vmap(lambda k: ddpg.init_learner(k, cfg, params.patch_size)))(keys)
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
    nets = ddpg.make_networks(loaded.config)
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
    params = env.make_params(m)
    pos, goal = np.array([3.3, 4.6], np.float32), np.array([12.5, 11.2], np.float32)
    state = env.states_at(jax.random.PRNGKey(0), jnp.asarray([pos]), jnp.asarray([goal]), params)
    obs = jax.vmap(env.observe, (0, None))(state, params)
    want = pi(np.asarray(obs.patch[0]), np.asarray(obs.goal[0]))
    np.testing.assert_allclose(pi.act(m.blocked, pos, goal), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(pi.act(m.blocked.tolist(), pos.tolist(), goal.tolist()), want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("changes", [{"guidance": "geodesic"}, {"obstacles": 2}])
def test_act_under_geodesic_guidance_and_with_obstacles(tmp_path, changes):
    pi = policy.load(saved(tmp_path, **changes))
    m = load_map(resolve_map_path("room16.png"), min_goal_dist=4.0)
    pos, goal = np.array([3.3, 4.6], np.float32), np.array([12.5, 11.2], np.float32)
    cells = np.floor(np.concatenate([pos, goal]))[None].astype(np.int32)
    params = env.make_bank_params([m], [cells], guidance=pi.config.guidance, n_obstacles=pi.config.obstacles)
    centres = jnp.array([[7.5, 7.5], [10.0, 3.0]])
    o = env.obstacles.Obstacles(pos=centres[: pi.config.obstacles], vel=jnp.zeros((pi.config.obstacles, 2)),
                                prev=centres[: pi.config.obstacles] - 0.3)
    state = env.EnvState(pos=jnp.asarray(pos), goal=jnp.asarray(goal), time=jnp.int32(0), slot=jnp.int32(0), obstacles=o)
    obs = env.observe(state, params)
    want = pi(np.asarray(obs.patch), np.asarray(obs.goal))
    got = pi.act(m.blocked, pos, goal, *((o.pos, o.prev) if pi.config.obstacles else ()))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    if pi.config.obstacles:
        with pytest.raises(ValueError, match="moving obstacles"):
            pi.act(m.blocked, pos, goal)


def test_load_refuses_what_it_cannot_use(run_dir, tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="not found"):
        policy.load(str(tmp_path / "nothing"))
    with pytest.raises(ValueError, match="seeds 0 to 0"):
        policy.load(run_dir, seed=3)
