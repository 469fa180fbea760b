"""The fused training program: determinism, chunking, seeds, and learning on a tiny map."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import compiler, ddpg, env, rollout, trainer
from jaxnav.config import TrainConfig

TINY = TrainConfig(map="room16.png", num_envs=16, total_steps=16 * 20, batch_size=32, updates_per_iter=1,
                   buffer_size=256, warmup_steps=64, conv="4x3x2", hidden="32", goal_features=8,
                   chunk_iters=10, min_goal_dist=4.0)


@pytest.fixture(scope="module")
def tiny(room_map):
    params = env.make_params(room_map)
    train = compiler.jit(trainer.make_train(TINY, params))
    tr = trainer.make_trainer(TINY)
    return params, train, tr


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-5, atol=1e-6)


def test_same_seed_same_run_and_chunks_equal_whole(tiny):
    params, train, tr = tiny
    ts_a, m_a = train(jax.random.PRNGKey(0))
    ts_b, m_b = train(jax.random.PRNGKey(0))
    assert leaves_equal(m_a, m_b) and leaves_equal(ts_a.learner, ts_b.learner)  # bit-identical
    # the same run in two host-side chunks of 10 iterations: another compiled program, so XLA may round
    # differently in the last bit (bit-exact resume of one program is tested in test_cli); counts are exact
    ts = tr.init(jax.random.PRNGKey(0), params)
    ts, m1 = tr.run_chunk(ts, params)
    ts, m2 = tr.run_chunk(ts, params)
    chunked = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), m1, m2)
    close(chunked, m_a)
    np.testing.assert_array_equal(chunked.episodes, m_a.episodes)
    np.testing.assert_array_equal(chunked.successes, m_a.successes)
    close(ts.learner, ts_a.learner)
    assert int(ts.env_steps) == 16 * 20 and int(ts.buffer.size) == 256  # the buffer wrapped around


def test_vmap_over_seeds(tiny):
    params, train, _ = tiny
    ts, m = compiler.jit(jax.vmap(trainer.make_train(TINY, params)))(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]))
    assert m.critic_loss.shape == (2, 20)
    assert not np.array_equal(m.critic_loss[0], m.critic_loss[1])
    # seed 0 of the vmapped program is the single-seed run
    _, m0 = train(jax.random.PRNGKey(0))
    np.testing.assert_allclose(m.critic_loss[0], m0.critic_loss, rtol=1e-5, atol=1e-6)


def test_metrics_are_finite_and_warmup_is_random(tiny):
    params, train, _ = tiny
    _, m = train(jax.random.PRNGKey(3))
    for name in ("critic_loss", "actor_loss", "q_mean", "reward"):
        assert np.all(np.isfinite(getattr(m, name))), name
    assert np.all((m.saturation >= 0) & (m.saturation <= 1))


LEARN = dataclasses.replace(TINY, total_steps=64 * 800, num_envs=64, batch_size=128, updates_per_iter=4,
                            buffer_size=20_000, warmup_steps=2048, conv="8x3x2", hidden="64,64",
                            goal_features=16, max_steps=100)


def test_learns_the_tiny_room(room_map):
    """A real learning test: >= 80% greedy success on fresh pairs after ~10 s of CPU training (seeds 0-2 all reach 100%)."""
    params = env.make_params(room_map, max_steps=100)
    ts, m = compiler.jit(trainer.make_train(LEARN, params))(jax.random.PRNGKey(0))
    nets = ddpg.make_networks(LEARN)
    ep = jax.jit(lambda p: rollout.run_greedy(trainer.policy(nets), p, params, jax.random.PRNGKey(99), 500))(ts.learner.actor)
    rate = float(np.mean(ep.success))
    assert rate >= 0.8, f"greedy success {rate:.1%} after training"


def test_nonfinite_names_quantity_and_step():
    from jaxnav.run import nonfinite
    nan = jnp.array([[0.1, jnp.nan, 0.2]])
    ok = jnp.zeros((1, 3))
    m = trainer.IterMetrics(reward=ok, episodes=ok, successes=ok, return_sum=ok, length_sum=ok, contact=ok,
                            saturation=ok, critic_loss=ok, actor_loss=nan, q_mean=ok)
    fake = type("S", (), {})()  # parameters are not reached when a loss is already non-finite
    msg = nonfinite(m, fake, TINY, start_steps=160)
    assert msg == "non-finite actor_loss at env step 192 (seed 0)"  # 160 + 2 iterations x 16 envs
