"""A recovery behaviour for a controller that has stopped making progress, as Nav2's progress checker
hands a stuck robot to its recovery behaviours.

The progress checker: an agent that has not moved `RADIUS` cells from where it last did for `patience`
steps is stuck. A stuck agent then steers for `patience` steps towards the centre of the next cell of the
guidance's plan (the geodesic field's steepest neighbouring cell on the cells the body fits in, as the
replanner steps, `controllers.next_cell`; the goal itself once its cell is next), then its own controller
acts again. A learned policy that cuts a corner ends in a cell the body does not fit, where the field's
descent runs parallel to the wall it touches: following it, or the policy that sees the same observation
every step, pushes on. The next cell's centre has the body's clearance, and so does the straight line
from most places beside it. Under the shield (`shield.wrap`) the behaviour is checked like any other
action. Under euclidean guidance there is no plan: the behaviour follows the goal vector
(`controllers.follow_act`).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav.control.controllers import Kinematics, follow_act, head_for, kinematics, next_cell, step_target
from jaxnav.env import nav
from jaxnav.maps import geodesic

RADIUS = 1.0  # cells an agent must move to count as progress


@struct.dataclass
class Plan:
    """What the behaviour steers by: the guidance's fields and the robot's kinematics."""

    fields: jax.Array  # the environment's geodesic table (`MapParams.fields`)
    slot_row0: jax.Array  # each field's first row in the bank
    kinematics: Kinematics | None  # diff drive's (None: holonomic)
    geodesic: bool = struct.field(pytree_node=False, default=True)


def plan_of(env_params: nav.EnvParams) -> Plan:
    """The behaviour's plan for an environment's params."""
    m = env_params.map
    return Plan(fields=m.fields, slot_row0=m.slot_row0, kinematics=kinematics(env_params),
                geodesic=env_params.guidance == "geodesic")


@struct.dataclass
class Progress:
    """The progress checker's memory, per agent."""

    anchor: jax.Array  # float32[B, 2], where the agent last made progress
    still: jax.Array  # int32[B], steps since then
    left: jax.Array  # int32[B], steps of the behaviour still to run (0: the controller acts)


def start(state: nav.EnvState) -> Progress:
    """The memory at a batch's start: progress made where each agent stands."""
    n = state.pos.shape[0]
    return Progress(anchor=state.pos, still=jnp.zeros(n, jnp.int32), left=jnp.zeros(n, jnp.int32))


def check(m: Progress, pos: jax.Array, patience: int) -> Progress:
    """The memory before a step from `pos` [B, 2]: progress, or the behaviour running, resets the anchor;
    `patience` steps without either start the behaviour (for `patience` steps), which counts down
    otherwise: the controller gets `patience` steps again after it."""
    moved = (jnp.sum((pos - m.anchor) ** 2, axis=-1) >= RADIUS * RADIUS) | (m.left > 0)
    still = jnp.where(moved, 0, m.still + 1)
    stuck = still >= patience
    return Progress(anchor=jnp.where((moved | stuck)[:, None], pos, m.anchor), still=jnp.where(stuck, 0, still),
                    left=jnp.where(stuck, patience, jnp.maximum(m.left - 1, 0)))


def waypoint(p: Plan, state: nav.EnvState) -> tuple[jax.Array, jax.Array]:
    """One agent's (target [2], whether the plan has one): the centre of the next cell of the plan from its
    cell, or the goal once the goal's cell is next to its own (`controllers.step_target`); none where no
    cell around it is on the plan (the body left the cells it fits in through a gap the plan does not pass)."""
    local = jnp.floor(state.pos - jnp.stack([p.slot_row0[state.slot], 0.0])).astype(jnp.int32)
    corner = (state.slot, local[0] - 1 + geodesic.FIELD_PAD, local[1] - 1 + geodesic.FIELD_PAD)
    win = jax.lax.dynamic_slice(p.fields, corner, (1, 3, 3))[0]
    step, ok = next_cell(win >= geodesic.BIG / 2, win, jnp.array([1, 1]))
    target, near = step_target(state, step)
    return target, ok | near


def steer(p: Plan, state: nav.EnvState, obs: nav.Observation) -> jax.Array:
    """The behaviour's actions [B, 2]: towards each agent's `waypoint` at full speed (pursued under diff
    drive); without one, or without a plan (euclidean guidance), along the goal vector."""
    follow = follow_act(p.kinematics, obs)
    if not p.geodesic:
        return follow

    def one(s):
        target, ok = waypoint(p, s)
        return head_for(p.kinematics, s, target), ok

    toward, ok = jax.vmap(one)(state)
    return jnp.where(ok[:, None], toward, follow)


def act(m: Progress, p: Plan, state: nav.EnvState, obs: nav.Observation, action: jax.Array) -> jax.Array:
    """The batch's actions [B, 2]: the behaviour's where it runs, `action` elsewhere."""
    return jnp.where((m.left > 0)[:, None], steer(p, state, obs), action)
