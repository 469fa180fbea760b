"""A trained agent for use outside the project (a simulator, a robot, a notebook): NumPy in, NumPy out.

    from jaxnav import policy
    pi = policy.load("runs/bank-20261215-101500")       # a run folder or a checkpoint file
    action = pi(patch, goal)          # patch [11, 11] ([11, 11, 2] with obstacles), goal [2] -> action [2]
    actions = pi(patches, goals)      # or batched: [n, 11, 11], [n, 2] -> [n, 2]
    action = pi.act(blocked, position, goal)             # straight from a map (bool[H, W], True = blocked)

`act` builds the observation the way the environment does: the bilinear patch around `position`
((row, col) in cells), and the goal vector under the run's guidance (the straight line, or the
geodesic field to the goal's cell, built the first time a goal cell is seen). A run trained with moving
obstacles also needs their centres now and one step earlier. The observation and the actor are each
compiled once per input shape.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import checkpoint, compiler, ddpg, env, evaluate, geodesic, trainer
from jaxnav.maps import MapData, build_map


class Policy:
    """The greedy policy of one seed of a checkpoint (its --policy: the target actor by default)."""

    def __init__(self, loaded: checkpoint.Loaded, seed: int = 0):
        self.config = loaded.config
        nets = ddpg.make_networks(self.config)
        actor = evaluate.checked_actor(loaded, nets, env.PATCH_SIZE)
        n = jax.tree_util.tree_leaves(actor)[0].shape[0]
        if not 0 <= seed < n:
            raise ValueError(f"seed {seed}: the checkpoint holds seeds 0 to {n - 1}")
        self.params = jax.tree_util.tree_map(lambda x: jnp.asarray(x[seed]), actor)
        self._apply = compiler.jit(nets.actor_fn)
        self._maps: dict[bytes, tuple[MapData, env.EnvParams]] = {}  # by the map's contents
        self._fields: dict[tuple, jax.Array] = {}

    def __call__(self, patch, goal) -> np.ndarray:
        """Actions for observations: one ([P, P(, 2)], [2]) or a batch ([n, P, P(, 2)], [n, 2])."""
        patch, goal = jnp.asarray(patch, jnp.float32), jnp.asarray(goal, jnp.float32)
        single = goal.ndim == 1
        action = self._apply(self.params, patch[None] if single else patch, goal[None] if single else goal)
        return np.asarray(action[0] if single else action)

    def _environment(self, blocked: np.ndarray) -> tuple[bytes, MapData, env.EnvParams]:
        key = np.packbits(blocked).tobytes() + bytes(str(blocked.shape), "ascii")
        if key not in self._maps:
            m = build_map(blocked, name="map", min_clearance=0.0, min_goal_dist=0.0, max_pairs=1)
            self._maps[key] = (m, env.make_params(m, obstacle_radius=self.config.obstacle_radius))
        return (key,) + self._maps[key]

    def _field(self, key: bytes, m: MapData, goal: np.ndarray) -> jax.Array | None:
        """The geodesic field to the goal's cell (None under straight-line guidance), built once per cell."""
        if self.config.guidance != "geodesic":
            return None
        cell = tuple(int(v) for v in np.floor(goal))
        if (key, cell) not in self._fields:
            self._fields[key, cell] = geodesic.field_table(m.blocked, np.array([cell]))
        return self._fields[key, cell]

    def act(self, blocked, position, goal, centres=None, previous=None) -> np.ndarray:
        """The action at `position` with `goal` on the map `blocked` (bool[H, W]); for a run trained with
        moving obstacles, their centres `centres` [K, 2] now and `previous` [K, 2] one step earlier."""
        key, m, params = self._environment(np.asarray(blocked, bool))
        pos, g = np.asarray(position, np.float32), np.asarray(goal, np.float32)
        if self.config.obstacles and centres is None:
            raise ValueError("act: this policy was trained with moving obstacles; pass their centres now and "
                             "one step earlier (centres=, previous=)")
        now = np.zeros((0, 2), np.float32) if centres is None else np.asarray(centres, np.float32).reshape(-1, 2)
        prev = now if previous is None else np.asarray(previous, np.float32).reshape(-1, 2)
        params = params.replace(n_obstacles=self.config.obstacles and now.shape[0])
        stack = bool(self.config.obstacles and not now.shape[0])  # no obstacle in sight: the second channel too
        patch, goal_vector = observation(params, self._field(key, m, g), pos, g, now, prev, stack)
        return self(patch, goal_vector)


@functools.partial(jax.jit, static_argnums=6)
def observation(params: env.EnvParams, field: jax.Array | None, pos, goal, now, prev, stack: bool):
    """The environment's observation at `pos` (the patch with obstacles `now` and `prev`, and the goal vector:
    the straight line, or `field`'s under geodesic guidance), as one compiled program per shape."""
    patch = env.patch(params, pos, now, prev)
    if stack:
        patch = jnp.stack([patch, patch], axis=-1)
    if field is None:
        return patch, env.goal_signal(pos, goal, jnp.int32(0), params)[0]
    dist, grad = geodesic.sample(field, jnp.int32(0), pos)
    return patch, geodesic.guidance_vector(dist, grad, pos, goal, params.goal_scale)


def load(path: str, seed: int = 0) -> Policy:
    """The policy of a run folder or checkpoint file (CheckpointError naming the file if it cannot be)."""
    return Policy(checkpoint.load(path), seed)
