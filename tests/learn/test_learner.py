"""Losses (one hand-computed case each), the replay buffer, Polyak averaging, the learning-rate schedule."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxnav import compiler
from jaxnav.config import PAPER, TrainConfig
from jaxnav.env import nav
from jaxnav.learn import buffer, ddpg, losses
from jaxnav.maps.grid import build_map
from jaxnav.train import trainer


def test_td_target_bootstraps_only_without_termination():
    # y = s r + gamma (1 - term) min_i Q_i: [0.1*10 + 0.5*3, 0.1*20 + 0] = [2.5, 2.0]
    y = losses.td_target(jnp.array([10.0, 20.0]), jnp.array([0.0, 1.0]), jnp.array([[3.0, 4.0]]), 0.5, 0.1)
    np.testing.assert_allclose(y, [2.5, 2.0], rtol=1e-6)
    # twin critics: min([3, 1]) = 1, min([4, 6]) = 4 -> [1 + 0.5, 2]
    y = losses.td_target(jnp.array([10.0, 20.0]), jnp.array([0.0, 1.0]), jnp.array([[3.0, 4.0], [1.0, 6.0]]), 0.5, 0.1)
    np.testing.assert_allclose(y, [1.5, 2.0], rtol=1e-6)


def test_critic_loss_hand_computed():
    # Q = w * (a0 + a1) with w = 1.5: actions sum to [2, 2] -> Q = [3, 3]; y = [2.5, 2]
    # L = ((3 - 2.5)^2 + (3 - 2)^2) / 2 = (0.25 + 1) / 2 = 0.625; mean Q = 3
    fn = lambda w, patch, goal, a: (w * a.sum(-1))[None]
    loss, q = losses.critic_loss(1.5, fn, None, None, jnp.array([[1.0, 1.0], [2.0, 0.0]]), jnp.array([2.5, 2.0]))
    assert float(loss) == pytest.approx(0.625)
    assert float(q) == pytest.approx(3.0)
    # the gradient does not flow into the target: dL/dw = mean(2 (Q - y) * sum a) = (2*0.5*2 + 2*1*2) / 2 = 3
    g = jax.grad(lambda w: losses.critic_loss(w, fn, None, None, jnp.array([[1.0, 1.0], [2.0, 0.0]]),
                                              w * jnp.array([2.5, 2.0]) / 1.5)[0])(1.5)
    assert float(g) == pytest.approx(3.0)


def test_actor_loss_hand_computed():
    # pi(s) = theta * goal; Q(s, a) = c * (a0 + a1). goals [1, 2], [3, -1], theta = 0.5, c = 2:
    # actions [0.5, 1], [1.5, -0.5]; Q = [3, 2]; L = -(3 + 2) / 2 = -2.5
    actor = lambda th, patch, goal: (th * goal, th * goal)  # (action, pre-tanh)
    critic = lambda c, patch, goal, a: (c * a.sum(-1))[None]
    goal = jnp.array([[1.0, 2.0], [3.0, -1.0]])
    assert float(losses.actor_loss(0.5, actor, 2.0, critic, None, goal)) == pytest.approx(-2.5)
    # dL/dtheta = -c * mean(sum goal) = -2 * (3 + 2) / 2 = -5
    g = jax.grad(losses.actor_loss)(0.5, actor, 2.0, critic, None, goal)
    assert float(g) == pytest.approx(-5.0)
    # with the pre-tanh penalty, lambda = 0.1: + 0.1 * mean(|u|^2) = 0.1 * (1.25 + 2.5) / 2 = 0.1875
    assert float(losses.actor_loss(0.5, actor, 2.0, critic, None, goal, 0.1)) == pytest.approx(-2.5 + 0.1875)


def test_target_smoothing_noise_is_clipped():
    a = jnp.zeros((1000, 2))
    out = losses.smoothed_target_action(a, jax.random.PRNGKey(0), 10.0, 0.5)
    assert float(jnp.max(jnp.abs(out))) == pytest.approx(0.5)
    out = losses.smoothed_target_action(jnp.full((10, 2), 0.9), jax.random.PRNGKey(0), 10.0, 0.5)
    assert float(jnp.max(out)) <= 1.0  # and clipped to the action bounds
    np.testing.assert_array_equal(losses.smoothed_target_action(a + 0.3, jax.random.PRNGKey(0), 0.0, 0.5), a + 0.3)


def test_polyak_hand_computed():
    # tau 0.1: 0.1 * 10 + 0.9 * 0 = 1
    out = ddpg.polyak({"w": jnp.zeros(3)}, {"w": jnp.full(3, 10.0)}, 0.1)
    np.testing.assert_allclose(out["w"], 1.0)


def items(n, start=0):
    v = jnp.arange(start, start + n, dtype=jnp.float32)
    two = jnp.stack([v, -v], axis=1)
    return buffer.Transition(pos=two, goal=two, action=two, reward=v, terminated=jnp.zeros(n),
                             next_pos=two, next_goal=two, obstacles=jnp.zeros((n, 3, 0, 2)))


def test_buffer_wraps_around():
    buf = buffer.init(5)
    buf = buffer.add(buf, items(3))
    assert int(buf.size) == 3 and int(buf.insert) == 3
    buf = buffer.add(buf, items(3, start=3))  # 3, 4 fill slots 3, 4; 5 overwrites slot 0
    assert int(buf.size) == 5 and int(buf.insert) == 1
    np.testing.assert_array_equal(buf.data.reward, [5, 1, 2, 3, 4])
    np.testing.assert_array_equal(buf.data.pos[0], [5, -5])


def test_buffer_samples_only_filled_slots():
    buf = buffer.add(buffer.init(100), items(7, start=1))
    s = buffer.sample(buf, jax.random.PRNGKey(0), 5000)
    r = np.asarray(s.reward)
    assert set(np.unique(r)) == set(range(1, 8))  # every filled slot, nothing from the empty ones
    assert buffer.nbytes(buf) == 100 * (2 + 2 + 2 + 1 + 1 + 2 + 2) * 4


def test_patch_conv_equals_lax_conv():
    from jaxnav.learn.networks import PatchConv
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 11, 11, 2))
    for k, s in ((3, 1), (3, 2), (4, 2), (2, 2), (4, 1)):  # (4, 1) then (2, 2): the default network's
        mod = PatchConv(5, k, s)
        p = jax.jit(mod.init)(jax.random.PRNGKey(1), x)
        w = p["params"]["Dense_0"]["kernel"].reshape(k, k, 2, 5)  # (di, dj, channel) order of extract_patches
        ref = jax.lax.conv_general_dilated(x, w, (s, s), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC"))
        np.testing.assert_allclose(jax.jit(mod.apply)(p, x), ref + p["params"]["Dense_0"]["bias"], atol=1e-5)


def test_trunk_first_dense_is_one_layer_on_the_concatenation():
    # the two summed products (JoinDense) equal one dense layer on [conv features, goal features]
    from jaxnav.learn.networks import JoinDense, Trunk, expand_goal
    trunk = Trunk(((4, 4, 1), (6, 2, 2)), (16, 8), 5)
    patch, goal = jax.random.normal(jax.random.PRNGKey(0), (3, 11, 11)), jax.random.normal(jax.random.PRNGKey(1), (3, 2))
    p = jax.jit(trunk.init)(jax.random.PRNGKey(2), patch, goal)
    relu = jax.nn.relu

    @jax.jit  # the reference as one program (eagerly, one per operation)
    def reference(q, patch, goal):
        conv = lambda name, v, k, s: relu(jax.lax.conv_general_dilated(
            v, q[name]["Dense_0"]["kernel"].reshape(k, k, v.shape[-1], -1), (s, s), "VALID",
            dimension_numbers=("NHWC", "HWIO", "NHWC")) + q[name]["Dense_0"]["bias"])
        x = conv("PatchConv_1", conv("PatchConv_0", patch[..., None], 4, 1), 2, 2).reshape(3, -1)
        g = relu(expand_goal(goal) @ q["Dense_0"]["kernel"] + q["Dense_0"]["bias"])
        w = jnp.concatenate([q["Dense_1"]["kernel_x"], q["Dense_1"]["kernel_g"]], axis=0)
        h = relu(jnp.concatenate([x, g], -1) @ w + q["Dense_1"]["bias"])
        return relu(h @ q["Dense_2"]["kernel"] + q["Dense_2"]["bias"])
    np.testing.assert_allclose(jax.jit(trunk.apply)(p, patch, goal), reference(p["params"], patch, goal),
                               rtol=1e-5, atol=1e-5)
    # initialised like one LeCun-normal layer on all 400 + 100 inputs: std sqrt(1 / 500) in both parts
    big = JoinDense(512).init(jax.random.PRNGKey(3), jnp.zeros((1, 400)), jnp.zeros((1, 100)))["params"]
    for name in ("kernel_x", "kernel_g"):
        assert np.std(big[name]) == pytest.approx(np.sqrt(1 / 500), rel=0.03)


@pytest.mark.slow
def test_learning_rate_schedule_is_optax_linear_schedule_and_traced():
    """The traced schedule gives optax.linear_schedule's rates (to a float32 rounding: each is compiled
    in its own context), and a run that differs only in length, learning rates or clip lowers to the
    same program, so a resume with another --total-steps compiles nothing new."""
    s = ddpg.make_schedule(1e-3, 0.1, 400)
    counts = jnp.arange(0, 410, dtype=jnp.int32)
    got = np.asarray(compiler.jit(jax.vmap(ddpg.learning_rate(s)))(counts))
    want = np.asarray(jax.vmap(optax.linear_schedule(1e-3, 1e-4, 400))(counts))
    np.testing.assert_allclose(got, want, rtol=1e-6)  # measured: within 1 ulp
    np.testing.assert_allclose(got[[0, 200, 400, 409]], [1e-3, 5.5e-4, 1e-4, 1e-4], rtol=1e-6)  # flat after the end
    small = TrainConfig(**PAPER, num_envs=4, batch_size=8, buffer_size=64, conv="4x3x2", hidden="16", goal_features=4,
                        chunk_iters=2)
    other = dataclasses.replace(small, total_steps=small.total_steps * 3, actor_lr=1e-2, critic_lr=2e-2, max_grad_norm=3.0)
    params = nav.make_params(build_map(np.zeros((16, 16), bool), name="open", min_goal_dist=4.0))
    hlo = []
    for cfg in (small, other):
        ts = jax.eval_shape(lambda k: trainer.init_state(k, params, cfg), jax.random.PRNGKey(0))
        hlo.append(trainer.make_trainer(cfg).run_chunk.lower(ts, params).as_text())
    assert hlo[0] == hlo[1]
    h0, h1 = ddpg.make_hyper(small.learner), ddpg.make_hyper(other.learner)
    assert int(h1.actor_lr.steps) == 3 * int(h0.actor_lr.steps) and float(h1.max_grad_norm) == 3.0
