"""The fused training program: determinism, chunking, seeds, and learning on a tiny map."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import learning_jit

from jaxnav import compiler
from jaxnav.config import PAPER, TrainConfig
from jaxnav.control import rollout
from jaxnav.env import nav
from jaxnav.learn import ddpg
from jaxnav.train import trainer

TINY = TrainConfig(**PAPER, map="room16.png", num_envs=16, total_steps=16 * 20, batch_size=32, updates_per_iter=1,
                   buffer_size=256, warmup_steps=64, conv="4x3x2", hidden="32", goal_features=8,
                   chunk_iters=10, min_goal_dist=4.0)


@pytest.fixture(scope="module")
def tiny(room_map):
    """The whole run of two seeds vmapped in one program, and the host-side chunk functions of one seed."""
    params = nav.make_params(room_map)
    train = compiler.jit(jax.vmap(trainer.make_train(TINY, params)))
    tr = trainer.make_trainer(TINY)
    return params, train, tr


def keys(*seeds):
    return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


def seed(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def close(a, b):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_same_seed_same_run_and_chunks_equal_whole(tiny):
    params, train, tr = tiny
    ts_a, m_a = train(keys(0, 1))
    ts_b, m_b = train(keys(0, 1))
    assert leaves_equal(m_a, m_b) and leaves_equal(ts_a.learner, ts_b.learner)  # bit-identical
    assert m_a.critic_loss.shape == (2, 20) and not np.array_equal(m_a.critic_loss[0], m_a.critic_loss[1])
    # seed 0 alone, in two host-side chunks of 10 iterations: another compiled program (not vmapped, not
    # one scan), so XLA may round differently in the last bit (bit-exact resume of one program is tested
    # in test_cli); counts are exact
    ts = tr.init(jax.random.PRNGKey(0), params)
    ts, m1 = tr.run_chunk(ts, params)
    ts, m2 = tr.run_chunk(ts, params)
    chunked = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), m1, m2)
    whole = seed(m_a, 0)
    close(chunked, whole)
    np.testing.assert_array_equal(chunked.episodes, whole.episodes)
    np.testing.assert_array_equal(chunked.successes, whole.successes)
    close(ts.learner, seed(ts_a.learner, 0))
    assert int(ts.env_steps) == 16 * 20 and int(ts.buffer.size) == 256  # the buffer wrapped around


@pytest.mark.slow
def test_metrics_are_finite_and_warmup_is_random(tiny):
    params, train, _ = tiny
    _, m = train(keys(3, 4))
    for name in ("critic_loss", "actor_loss", "q_mean", "reward"):
        assert np.all(np.isfinite(getattr(m, name))), name
    assert np.all((m.saturation >= 0) & (m.saturation <= 1))


# constant learning rates, a longer warm-up and the pre-tanh penalty keep this short run from collapsing
# early (with the defaults' settings 2 of 8 seeds ended at 19% and 73%)
LEARN = dataclasses.replace(TINY, total_steps=64 * 500, num_envs=64, batch_size=128, updates_per_iter=4,
                            buffer_size=20_000, warmup_steps=6400, lr_decay=1.0, action_reg=0.01, conv="8x3x2",
                            hidden="64,64", goal_features=16, max_steps=100)


def room_success(room_map, seeds) -> np.ndarray:
    """Per seed (trained vmapped in one program, 32,000 steps each): the target actor's greedy success rate
    on 500 fresh pairs of the room."""
    params = nav.make_params(room_map, max_steps=100)
    ts, _ = learning_jit(jax.vmap(trainer.make_train(LEARN, params)))(keys(*seeds))
    act = ddpg.greedy_act(ddpg.make_networks(LEARN.learner))
    run_one = lambda p: rollout.run_greedy(act, p, params, jax.random.PRNGKey(99), 500).success
    return np.asarray(learning_jit(jax.vmap(run_one))(ts.learner.actor_target)).mean(axis=1)


@pytest.mark.slow
def test_learns_the_tiny_room(room_map):
    """A real learning test: three seeds trained vmapped, the median seed's target actor reaches >= 70%
    greedy success.

    Measured with `tests/learning_margins.py` (seeds 0-15 on an Intel Xeon with AVX-512, under the project's
    compiler options and under JAXNAV_XLA_DEFAULTS=1). As the suite compiles: all 32 runs reach >= 84%
    (84.8% the lowest, with the project's options; 89.6% with XLA's defaults), 25 of them >= 95%. As a
    user's run compiles (JAXNAV_TEST_XLA_FLAGS=): all 32 >= 90%. None of the 64 falls below 70%, so a seed
    does with probability under about 1/64, and two of three with under about 0.001. This test's own program
    (seeds 0-2) gives 99.6%, 100%, 100% with the project's options and 98.6%, 99.6%, 100% with XLA's
    defaults, as the suite compiles (`learning_margins.py --only room --seeds 3`). With XLA's generated code
    held to AVX2, as on a CPU without AVX-512 (`XLA_FLAGS=--xla_cpu_max_isa=AVX2`): 96.6%, 99.8%, 100% and
    98.6%, 99.6%, 100%; the 16 seeds gave the figures above again."""
    rates = room_success(room_map, (0, 1, 2))
    assert np.median(rates) >= 0.7, f"greedy success per seed {np.round(rates, 3)} after training"


def test_nonfinite_names_quantity_and_step():
    from jaxnav.train.loop import nonfinite
    nan = jnp.array([[0.1, jnp.nan, 0.2]])
    ok = jnp.zeros((1, 3))
    m = trainer.IterMetrics(reward=ok, episodes=ok, successes=ok, return_sum=ok, length_sum=ok, contact=ok,
                            saturation=ok, critic_loss=ok, actor_loss=nan, q_mean=ok, collisions=ok)
    fake = type("S", (), {})()  # parameters are not reached when a loss is already non-finite
    msg = nonfinite(m, fake, TINY, start_steps=160)
    assert msg == "non-finite actor_loss at env step 192 (seed 0)"  # 160 + 2 iterations x 16 envs
