"""DDPG and TD3 losses as pure functions: every input explicit, networks passed as apply functions.

`critic_fn(params, patch, goal, action) -> Q[n_critics, B]` (one or two critics, stacked);
`actor_fn(params, patch, goal) -> action[B, 2]`.
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp


def td_target(reward: jax.Array, terminated: jax.Array, q_next: jax.Array, gamma: jax.Array,
              reward_scale: jax.Array) -> jax.Array:
    """y = s * r + gamma * (1 - terminated) * Q'(s', a').

    Truncated steps bootstrap (terminated = 0 there); `q_next` is [n_critics, B] and its minimum over
    critics is taken (TD3's clipped double-Q; the identity with one critic).
    """
    return reward_scale * reward + gamma * (1.0 - terminated) * jnp.min(q_next, axis=0)


def smoothed_target_action(target_action: jax.Array, key: jax.Array, noise_std: jax.Array,
                           noise_clip: jax.Array) -> jax.Array:
    """a' = clip(pi'(s') + clip(N(0, std), -c, c), -1, 1): TD3's target-policy smoothing (std 0: DDPG)."""
    noise = jnp.clip(noise_std * jax.random.normal(key, target_action.shape), -noise_clip, noise_clip)
    return jnp.clip(target_action + noise, -1.0, 1.0)


def critic_loss(critic_params, critic_fn: Callable, patch, goal, action, target) -> tuple[jax.Array, jax.Array]:
    """L = mean over critics and batch of (Q_i(s, a) - y)^2; returns (L, mean Q)."""
    q = critic_fn(critic_params, patch, goal, action)
    return jnp.mean((q - jax.lax.stop_gradient(target)[None, :]) ** 2), jnp.mean(q)


def actor_loss(actor_params, actor_fn: Callable, critic_params, critic_fn: Callable, patch, goal,
               action_reg: jax.Array = 0.0) -> jax.Array:
    """L = -mean_B Q_1(s, pi(s)) + lambda * mean_B |u|^2, u the actor's pre-tanh output.

    The first term is the deterministic policy gradient through the first critic; the second keeps the
    tanh out of saturation, where its gradient vanishes and the policy stops responding to the critic.
    `actor_fn(params, patch, goal)` returns (action, u).
    """
    action, u = actor_fn(actor_params, patch, goal)
    q = critic_fn(critic_params, patch, goal, action)
    return -jnp.mean(q[0]) + action_reg * jnp.mean(jnp.sum(u**2, axis=-1))
