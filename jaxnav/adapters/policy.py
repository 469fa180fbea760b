"""A trained agent for use outside the project (a simulator, a robot, a notebook): NumPy in, NumPy out.

    from jaxnav.adapters import policy
    pi = policy.load("runs/bank-20261215-101500")       # a run folder or a checkpoint file
    action = pi(patch, goal)          # patch [11, 11] ([11, 11, 2] with obstacles), goal [2] -> action [2]
    actions = pi(patches, goals)      # or batched: [n, 11, 11], [n, 2] -> [n, 2]
    action = pi.act(blocked, position, goal)             # straight from a map (bool[H, W], True = blocked)
    action = pi.act(blocked, position, goal, heading=h, velocity=(v, w))   # a diff-drive robot's run
    safe = policy.load("runs/robot", shield=ShieldSpec())   # act's actions checked by the safety shield

A run's robot sets the shapes: a lidar run reads a scan [B] ([B, 2]) instead of the patch, a diff-drive
run a goal part [4] (the goal vector in its own frame, then its speed and turn rate over their limits).

`act` builds the observation the way the environment does: the bilinear patch around `position`
((row, col) in cells), and the goal vector under the run's guidance (the straight line, or the
geodesic field to the goal's cell, built the first time a goal cell is seen). A run trained with moving
obstacles also needs their centres now and one step earlier. The observation and the actor are each
compiled once per input shape. With a shield (`jaxnav.control.shield`), `act` checks each action against
the map's walls and the obstacles' courses (their velocity: now less one step earlier) and replaces an
unsafe one; `last_interventions` says which it replaced.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import compiler
from jaxnav.control import shield as shields
from jaxnav.env import drive, nav, obstacles
from jaxnav.env.discs import Discs
from jaxnav.env.robot import fits
from jaxnav.evaluation import evaluate
from jaxnav.learn import ddpg
from jaxnav.maps import geodesic
from jaxnav.maps.grid import PATCH_SIZE, MapData, build_map
from jaxnav.train import checkpoint


class Policy:
    """The greedy policy of one seed of a checkpoint (its --policy: the target actor by default)."""

    def __init__(self, loaded: checkpoint.Loaded, seed: int = 0, shield: shields.ShieldSpec | None = None):
        self.config = loaded.config
        if shield is not None:
            shield.check()
            if shield.recover:
                raise ValueError("shield recover: the recovery remembers each robot's progress between steps; "
                                 "Policy.act decides each step on its own (eval.py --shield-recover runs it)")
        self.shield = shield
        self.last_interventions = None  # bool[n] of the last `act` under a shield
        nets = ddpg.make_networks(self.config.learner)
        actor = evaluate.checked_actor(loaded, nets, PATCH_SIZE)
        n = jax.tree_util.tree_leaves(actor)[0].shape[0]
        if not 0 <= seed < n:
            raise ValueError(f"seed {seed}: the checkpoint holds seeds 0 to {n - 1}")
        self.params = jax.tree_util.tree_map(lambda x: jnp.asarray(x[seed]), actor)
        self._nets = nets
        self._apply = compiler.jit(nets.actor_fn)
        self._maps: dict[bytes, tuple[MapData, nav.EnvParams]] = {}  # by the map's contents
        self._fields: dict[bytes, tuple[jax.Array, dict]] = {}  # per map: (its field table, goal cell -> row)

    def __call__(self, patch, goal) -> np.ndarray:
        """Actions for observations: one ([P, P(, 2)], [2]) or a batch ([n, P, P(, 2)], [n, 2])."""
        patch, goal = jnp.asarray(patch, jnp.float32), jnp.asarray(goal, jnp.float32)
        single = goal.ndim == 1
        want = nav.patch_shape(PATCH_SIZE, self.config.discs_seen, self.config.robot)
        g = nav.goal_size(self.config.robot)
        lead = () if single else goal.shape[:1]
        if goal.shape != lead + (g,) or patch.shape != lead + want:
            what = "scan" if self.config.robot_sensor == "lidar" else "patch"
            raise ValueError(f"policy: expected a {what} {list(want)} and a goal [{g}], or n of each ([n, ...]); got "
                             f"a {what} {list(patch.shape)} and a goal {list(goal.shape)}")
        action = self._apply(self.params, patch[None] if single else patch, goal[None] if single else goal)
        return np.asarray(action[0] if single else action)

    def apply(self, patch: jax.Array, goal: jax.Array) -> jax.Array:
        """The actor on a batch, unchecked and traceable (what an export converts)."""
        return self._nets.actor_fn(self.params, patch, goal)

    def _environment(self, blocked: np.ndarray) -> tuple[bytes, MapData, nav.EnvParams]:
        key = np.packbits(blocked).tobytes() + bytes(str(blocked.shape), "ascii")
        if key not in self._maps:
            m = build_map(blocked, name="map", min_clearance=0.0, min_goal_dist=0.0, max_pairs=1)
            fleet = self.config.agents > 1  # a fleet's robot sees the others: discs of its own radius
            radius = self.config.robot_radius if fleet else self.config.disc_radius
            self._maps[key] = (m, nav.make_params(m, discs=Discs(radius=radius), robot=self.config.robot,
                                                  descent=self.config.guidance_descent))
        return (key,) + self._maps[key]

    def shield_params(self, blocked: np.ndarray, discs: int, spec: shields.ShieldSpec) -> shields.ShieldParams:
        """The shield `spec` of this policy's robot on the map `blocked` among `discs` discs."""
        return shield_for(self._environment(np.asarray(blocked, bool))[2], discs, spec)

    def _field_rows(self, key: bytes, m: MapData, cells: np.ndarray) -> tuple[jax.Array, np.ndarray]:
        """The map's geodesic field table and each goal cell's row in it ([n, 2] cells). The fields of the
        cells not seen before are built in one batched call; the table grows TABLE_BATCH rows at a time,
        so the compiled observation is reused while the number of distinct goals changes."""
        table, index = self._fields.get(key, (None, {}))
        new = [c for c in dict.fromkeys(map(tuple, cells.tolist())) if c not in index]
        if new:
            room = m.blocked if not self.config.robot_radius else ~fits(m.wall_dist, self.config.robot_radius)
            used = len(index)
            full = geodesic.field_table(room, np.array(new)) if table is None else jnp.concatenate(
                [table[:used], geodesic.field_table(room, np.array(new))])
            rows = -(-full.shape[0] // geodesic.TABLE_BATCH) * geodesic.TABLE_BATCH
            table = jnp.concatenate([full, jnp.repeat(full[:1], rows - full.shape[0], axis=0)])
            index = {**index, **{c: used + i for i, c in enumerate(new)}}
            self._fields[key] = (table, index)
        return table, np.array([index[c] for c in map(tuple, cells.tolist())], np.int32)

    def act(self, blocked, position, goal, centres=None, previous=None, heading=None, velocity=None) -> np.ndarray:
        """The action at `position` [2] with `goal` [2] on the map `blocked` (bool[H, W]), or n actions for
        n agents ([n, 2] each); for a run trained with moving obstacles, their centres `centres` [K, 2] now
        and `previous` [K, 2] one step earlier ([n, K, 2] for n agents); for a diff-drive run, the robot's
        `heading` (radians, `jaxnav.env.drive`) and `velocity` (speed, turn rate) of its last step. A fleet's
        policy sees the other robots as a moving-obstacle policy sees its discs: pass their centres."""
        key, m, params = self._environment(np.asarray(blocked, bool))
        pos, g = np.asarray(position, np.float32), np.asarray(goal, np.float32)
        single = pos.ndim == 1
        pos, g = (pos[None], g[None]) if single else (pos, g)
        if pos.ndim != 2 or pos.shape[1:] != (2,) or g.shape != pos.shape:
            raise ValueError(f"act: expected a position and a goal of shape [2], or [n, 2] each; got "
                             f"{list(np.shape(position))} and {list(np.shape(goal))}")
        seen = self.config.discs_seen  # moving obstacles, or a fleet's other robots
        if seen and centres is None:
            what = "other robots (a fleet)" if self.config.agents > 1 else "moving obstacles"
            raise ValueError(f"act: this policy was trained with {what}; pass their centres now and "
                             "one step earlier (centres=, previous=)")
        n = pos.shape[0]
        if self.config.robot_drive == "diff":
            if heading is None:
                raise ValueError("act: this policy drives a diff-drive robot; pass its heading= (and velocity=)")
            vel = np.zeros((n, 2), np.float32) if velocity is None else np.asarray(velocity, np.float32).reshape(n, 2)
            d = drive.Drive(heading=jnp.asarray(np.asarray(heading, np.float32).reshape(n)),
                            speed=jnp.asarray(vel[:, 0]), turn=jnp.asarray(vel[:, 1]))
        else:
            d = None
        now = np.zeros((n, 0, 2), np.float32) if centres is None else np.asarray(centres, np.float32).reshape(n, -1, 2)
        prev = now if previous is None else np.asarray(previous, np.float32).reshape(now.shape)
        params = params.replace(discs=params.discs.replace(count=seen and now.shape[1]))
        stack = bool(seen and not now.shape[1])  # no obstacle in sight: the second channel too
        fields, slots = None, np.zeros(n, np.int32)
        if self.config.guidance == "geodesic":  # one field per distinct goal cell, agents index into them
            fields, slots = self._field_rows(key, m, np.floor(g).astype(np.int32))
        patch, goal_vector = observations(params, fields, jnp.asarray(slots, jnp.int32), pos, g, now, prev, d, stack)
        actions = self(patch, goal_vector)
        if self.shield is not None:
            sp = shield_for(params, now.shape[1], self.shield)
            actions, changed = shielded(sp, jnp.asarray(actions), pos, g, now, prev, d)
            actions, self.last_interventions = np.asarray(actions), np.asarray(changed)
        return actions[0] if single else actions


@functools.partial(jax.jit, static_argnums=8)
def observations(params: nav.EnvParams, fields: jax.Array | None, slots, pos, goal, now, prev, d: drive.Drive | None,
                 stack: bool):
    """The environment's observations at positions `pos` [n, 2] (the sensor with obstacles `now` and `prev`
    [n, K, 2], and the goal vector: the straight line, or under geodesic guidance agent i's field
    `fields[slots[i]]`; a diff-drive robot's `d` turns both into its frame and adds its velocities), as
    one compiled program per shape."""
    def one(i, p, g, a, b, d):
        patch = nav.patch(params, p, a, b, None if d is None else d.heading)
        if stack:
            patch = jnp.stack([patch, patch], axis=-1)
        if fields is None:
            vec = nav.goal_signal(p, g, jnp.int32(0), params)[0]
        else:
            dist, grad = geodesic.sample(fields, i, p, params.descent)
            vec = geodesic.guidance_vector(dist, grad, p, g, params.goal_scale)
        return patch, nav.goal_part(vec, d, params)

    return jax.vmap(one)(slots, pos, goal, now, prev, d)


def shield_for(params: nav.EnvParams, discs: int, spec: shields.ShieldSpec) -> shields.ShieldParams:
    """The shield on a policy's environment among `discs` discs (their count is the caller's)."""
    return shields.make(params.replace(discs=params.discs.replace(count=discs)), spec)


@jax.jit
def shielded(sp: shields.ShieldParams, actions, pos, goal, now, prev, d: drive.Drive | None):
    """The shield over n agents' actions: (actions [n, 2], which it replaced bool[n])."""
    n = pos.shape[0]
    obs = obstacles.Obstacles(pos=now, vel=now - prev, prev=prev)
    state = nav.EnvState(pos=pos, goal=goal, time=jnp.zeros(n, jnp.int32), slot=jnp.zeros(n, jnp.int32), obstacles=obs,
                         drive=d)
    return shields.apply(sp, state, actions)


def load(path: str, seed: int = 0, shield: shields.ShieldSpec | None = None) -> Policy:
    """The policy of a run folder or checkpoint file (CheckpointError naming the file if it cannot be),
    under the safety shield when `shield` is given."""
    return Policy(checkpoint.load(path), seed, shield)
