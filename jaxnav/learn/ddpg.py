"""The DDPG learner (Lillicrap et al. 2016), with TD3's three changes as options.

One gradient step is `update(state, batch, key, nets)`: a pure function of a named `LearnerState`.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxnav.env import nav
from jaxnav.env.robot import Robot
from jaxnav.learn import losses
from jaxnav.learn.networks import Actor, Critic


@dataclasses.dataclass(frozen=True)
class LearnerSpec:
    """What the learner depends on: its networks' shapes, what it observes, its scalars (hashable: the
    networks are static in the compiled program, the scalars become `Hyper`'s traced leaves)."""

    conv: tuple[tuple[int, int, int], ...] = ((8, 4, 1), (16, 2, 2))  # features x kernel x stride
    hidden: tuple[int, ...] = (128, 128)
    goal_features: int = 32  # width of the goal (and action) branch
    robot: Robot = Robot()  # its sensor and drive set the observation's shapes
    discs_seen: int = 0  # discs in its view: the patch's second channel when > 0
    td3: bool = False  # twin critics, target-policy smoothing, delayed actor updates
    policy_delay: int = 2  # TD3: critic steps per actor step
    updates: int = 1  # gradient steps of the whole run: the learning rates' schedules span them
    gamma: float = 0.99
    tau: float = 0.005
    expl_noise: float = 0.2
    target_noise: float = 0.2  # TD3 only
    noise_clip: float = 0.5  # TD3 only
    reward_scale: float = 0.1
    action_reg: float = 0.01
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    lr_decay: float = 0.1
    max_grad_norm: float = 10.0
    SCALARS: ClassVar[tuple[str, ...]] = ("gamma", "tau", "expl_noise", "target_noise", "noise_clip", "reward_scale",
                                          "action_reg", "actor_lr", "critic_lr", "lr_decay", "max_grad_norm")


@struct.dataclass
class Schedule:
    """A learning rate decaying linearly over `steps` updates, lr(t) = end + span * (1 - min(t, steps) / steps),
    as traced leaves: optax.linear_schedule's arithmetic, with span and end rounded to float32 once."""

    span: jax.Array  # start - end
    end: jax.Array
    steps: jax.Array  # int32, at least 1


@struct.dataclass
class Hyper:
    """The learner's sweepable scalars, traced leaves (vmap over them works). The optimisers' settings are
    among them, so a run resumed with another --total-steps (hence another schedule), or a sweep over
    learning rates, runs the program already compiled."""

    gamma: jax.Array
    tau: jax.Array
    expl_noise: jax.Array
    target_noise: jax.Array  # 0 without target-policy smoothing
    noise_clip: jax.Array
    reward_scale: jax.Array
    action_reg: jax.Array  # weight of the pre-tanh penalty in the actor loss
    actor_lr: Schedule
    critic_lr: Schedule
    max_grad_norm: jax.Array


@struct.dataclass
class LearnerState:
    """Parameters, target parameters and optimiser states of actor and critic(s)."""

    actor: dict
    critic: dict  # leaves stacked over critics: [n_critics, ...]
    actor_target: dict
    critic_target: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    updates: jax.Array  # int32[], gradient steps taken
    hyper: Hyper


class Batch(NamedTuple):
    """A sampled minibatch with observations rebuilt."""

    patch: jax.Array
    goal: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    next_patch: jax.Array
    next_goal: jax.Array


class Networks(NamedTuple):
    """Modules and apply functions (static: closed over by the compiled program)."""

    actor: Actor
    critic: Critic
    actor_fn: Callable  # (params, patch, goal) -> action [B, 2]
    actor_pre_fn: Callable  # (params, patch, goal) -> (action [B, 2], pre-tanh [B, 2])
    critic_fn: Callable  # (stacked params, patch, goal, action) -> Q [n_critics, B]
    n_critics: int
    policy_delay: int
    axis_name: str | None = None  # data parallel: gradients are averaged over this mapped axis


def make_networks(spec: LearnerSpec, axis_name: str | None = None) -> Networks:
    """Networks for a learner (`axis_name`: the devices' axis of a data-parallel run)."""
    scan = spec.robot.sensor == "lidar"
    actor = Actor(spec.conv, spec.hidden, spec.goal_features, scan)
    critic = Critic(spec.conv, spec.hidden, spec.goal_features, scan)

    def critic_fn(params, patch, goal, action):
        return jax.vmap(critic.apply, in_axes=(0, None, None, None))(params, patch, goal, action)

    return Networks(actor=actor, critic=critic, actor_fn=actor.apply,
                    actor_pre_fn=lambda p, patch, goal: actor.apply(p, patch, goal, pre_tanh=True), critic_fn=critic_fn,
                    n_critics=2 if spec.td3 else 1,
                    policy_delay=spec.policy_delay if spec.td3 else 1, axis_name=axis_name)


def averaged(tree, nets: Networks):
    """Gradients (or figures) averaged over the data-parallel devices; unchanged on one device. With equal
    shards the mean of the shards' mean gradients is the whole batch's, and every device applies it."""
    return tree if nets.axis_name is None else jax.lax.pmean(tree, nets.axis_name)


def make_schedule(lr: float, decay: float, steps: int) -> Schedule:
    """`lr` decaying to `lr * decay` over `steps` updates (span and end computed in double, as optax does)."""
    end = lr * decay
    return Schedule(span=jnp.float32(lr - end), end=jnp.float32(end), steps=jnp.int32(max(steps, 1)))


def learning_rate(s: Schedule) -> Callable:
    """The schedule as a function of the update count: optax.linear_schedule's arithmetic as XLA compiles
    it when the length is a constant (the division by it a product with its float32 reciprocal), so that
    the traced schedule gives the same learning rates."""
    return lambda count: s.span * (1 - jnp.clip(count, 0, s.steps) * (1 / s.steps)) + s.end


def optimizer(lr: Schedule, max_grad_norm: jax.Array) -> optax.GradientTransformation:
    """Adam on globally clipped gradients, its learning rate following `lr`."""
    return optax.chain(optax.clip_by_global_norm(max_grad_norm),
                       optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate(lr)))


def make_hyper(spec: LearnerSpec) -> Hyper:
    """The traced scalars of a learner."""
    f = lambda x: jnp.asarray(x, jnp.float32)
    return Hyper(gamma=f(spec.gamma), tau=f(spec.tau), expl_noise=f(spec.expl_noise),
                 target_noise=f(spec.target_noise if spec.td3 else 0.0), noise_clip=f(spec.noise_clip),
                 reward_scale=f(spec.reward_scale), action_reg=f(spec.action_reg),
                 actor_lr=make_schedule(spec.actor_lr, spec.lr_decay, spec.updates),
                 critic_lr=make_schedule(spec.critic_lr, spec.lr_decay, spec.updates),
                 max_grad_norm=f(spec.max_grad_norm))


def patch_template(spec: LearnerSpec, patch_size: int) -> jax.Array:
    """A zero sensor batch of one with the learner's channels (two with moving obstacles)."""
    return jnp.zeros((1,) + nav.patch_shape(patch_size, spec.discs_seen, spec.robot))


def goal_template(spec: LearnerSpec) -> jax.Array:
    """A zero goal batch of one: [1, 2], or [1, 4] under diff drive."""
    return jnp.zeros((1, nav.goal_size(spec.robot)))


def init_learner(key: jax.Array, spec: LearnerSpec, patch_size: int) -> LearnerState:
    """Fresh parameters (targets equal to them) and optimiser states."""
    nets = make_networks(spec)
    patch, goal, two = patch_template(spec, patch_size), goal_template(spec), jnp.zeros((1, 2))
    k_a, k_c = jax.random.split(key)
    a_params = nets.actor.init(k_a, patch, goal)
    c_params = jax.vmap(lambda k: nets.critic.init(k, patch, goal, two))(jax.random.split(k_c, nets.n_critics))
    h = make_hyper(spec)
    return LearnerState(actor=a_params, critic=c_params, actor_target=a_params, critic_target=c_params,
                        actor_opt=optimizer(h.actor_lr, h.max_grad_norm).init(a_params),
                        critic_opt=optimizer(h.critic_lr, h.max_grad_norm).init(c_params), updates=jnp.int32(0), hyper=h)


POLICY_FIELDS = {"target": "actor_target", "online": "actor"}  # --policy -> LearnerState field


def greedy_act(nets: Networks) -> Callable:
    """The greedy policy as a controller, `(actor_params, Observation, state) -> action` (the state unused)."""
    return lambda params, obs, state=None: nets.actor_fn(params, obs.patch, obs.goal)


def policy_params(ls: LearnerState, policy: str) -> dict:
    """The actor parameters a run evaluates and reports (`--policy`: target or online)."""
    return getattr(ls, POLICY_FIELDS[policy])


def polyak(target, online, tau: jax.Array):
    """theta' <- tau * theta + (1 - tau) * theta'."""
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def update(ls: LearnerState, batch: Batch, key: jax.Array, nets: Networks) -> tuple[LearnerState, dict]:
    """One gradient step of the critic(s), then (every `policy_delay` steps) the actor and the targets."""
    h = ls.hyper
    a_next = losses.smoothed_target_action(
        nets.actor_fn(ls.actor_target, batch.next_patch, batch.next_goal), key, h.target_noise, h.noise_clip)
    q_next = nets.critic_fn(ls.critic_target, batch.next_patch, batch.next_goal, a_next)
    y = losses.td_target(batch.reward, batch.terminated, q_next, h.gamma, h.reward_scale)
    (c_loss, q_mean), c_grad = jax.value_and_grad(losses.critic_loss, has_aux=True)(
        ls.critic, nets.critic_fn, batch.patch, batch.goal, batch.action, y)
    c_grad = averaged(c_grad, nets)
    c_upd, c_opt = optimizer(h.critic_lr, h.max_grad_norm).update(c_grad, ls.critic_opt, ls.critic)
    critic = optax.apply_updates(ls.critic, c_upd)

    a_loss, a_grad = jax.value_and_grad(losses.actor_loss)(
        ls.actor, nets.actor_pre_fn, critic, nets.critic_fn, batch.patch, batch.goal, h.action_reg)
    a_grad = averaged(a_grad, nets)
    a_upd, a_opt = optimizer(h.actor_lr, h.max_grad_norm).update(a_grad, ls.actor_opt, ls.actor)
    actor = optax.apply_updates(ls.actor, a_upd)
    new = ls.replace(actor=actor, critic=critic, actor_opt=a_opt, critic_opt=c_opt,
                     actor_target=polyak(ls.actor_target, actor, h.tau),
                     critic_target=polyak(ls.critic_target, critic, h.tau), updates=ls.updates + 1)
    if nets.policy_delay > 1:  # TD3: actor and targets move only every policy_delay-th step
        keep = ls.updates % nets.policy_delay != 0
        pick = lambda old, fresh: jax.tree_util.tree_map(lambda o, f: jnp.where(keep, o, f), old, fresh)
        new = new.replace(actor=pick(ls.actor, new.actor), actor_opt=pick(ls.actor_opt, new.actor_opt),
                          actor_target=pick(ls.actor_target, new.actor_target),
                          critic_target=pick(ls.critic_target, new.critic_target))
    return new, averaged({"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q_mean}, nets)
