"""jaxnav as a gymnax environment (gymnax 1.x: `step` returns obs, state, reward, terminated, truncated,
info), for the JAX RL libraries that take one: PureJaxRL, rejax, Stoix and others.

    from jaxnav.adapters.gymnax_env import GymnaxNavEnv
    env = GymnaxNavEnv.from_map("train.png", flatten=True)      # or GymnaxNavEnv(jaxnav.env.nav.make_params(...))
    params = env.default_params
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)
    picture = env.render(state, params)                   # RGB uint8 [H, W, 3], as eval.py draws

A thin adapter: gymnax's base class owns auto-reset and the time limit, `jaxnav.env` does the rest. The
observation is `{"patch": [P, P] (or [P, P, 2] with moving obstacles), "goal": [2]}`, or with
`flatten=True` one float32 vector (the patch's values, then the goal), for MLP-based learners. Needs
the optional extra: `pip install 'jaxnav[gymnax]'`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import extras

try:
    from gymnax.environments import environment, spaces
except ModuleNotFoundError as e:
    raise extras.missing("gymnax", "jaxnav.adapters.gymnax_env", e) from None

from jaxnav.adapters import common
from jaxnav.env import nav


class GymnaxNavEnv(environment.Environment):
    """The navigation environment behind gymnax's API; its params are `jaxnav.env.EnvParams`."""

    def __init__(self, params: nav.EnvParams, flatten: bool = False):
        super().__init__()
        self._params = params
        self.flatten = flatten

    @classmethod
    def from_map(cls, name: str, flatten: bool = False, **options) -> GymnaxNavEnv:
        """The environment on a map file (a name in maps/ or a path) and its options (`common.params_for`:
        unknown_free, min_clearance, min_goal_dist; guidance, discs, robot, max_steps, use_margin, ...)."""
        return cls(common.params_for(name, **options), flatten)

    @property
    def default_params(self) -> nav.EnvParams:
        return self._params

    @property
    def name(self) -> str:
        return "jaxnav-Nav"

    @property
    def num_actions(self) -> int:
        return 2

    def patch_shape(self, params: nav.EnvParams) -> tuple[int, ...]:
        return nav.patch_shape(params.patch_size, params.discs.count, params.robot)

    def _obs(self, obs: nav.Observation):
        return nav.flatten(obs) if self.flatten else {"patch": obs.patch, "goal": obs.goal}

    def render(self, state: nav.EnvState, params: nav.EnvParams | None = None) -> np.ndarray:
        """A picture of one (unbatched) state on the host: the map, the agent, its goal and the discs,
        as eval.py draws them. RGB uint8 [H, W, 3]."""
        p = params or self._params
        return common.frame(common.one_map(p), jax.device_get(state), [], float(p.discs.radius))

    def reset_env(self, key: jax.Array, params: nav.EnvParams):
        obs, state = nav.reset(key, params)
        return self._obs(obs), state

    def step_env(self, key: jax.Array, state: nav.EnvState, action: jax.Array, params: nav.EnvParams):
        nxt, reward, terminated, info = nav.step_env(state, jnp.asarray(action, jnp.float32), params, key)
        return self._obs(nav.observe(nxt, params)), nxt, reward, terminated, info

    def is_truncated(self, state: nav.EnvState, params: nav.EnvParams) -> jax.Array:
        return state.time >= params.max_steps

    def action_space(self, params: nav.EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (2,), jnp.float32)

    def observation_space(self, params: nav.EnvParams | None = None) -> spaces.Space:
        p = params or self._params
        shape, g = self.patch_shape(p), nav.goal_size(p.robot)
        if self.flatten:
            n = int(jnp.prod(jnp.array(shape)))
            low = jnp.concatenate([jnp.zeros(n), -jnp.ones(g)])
            return spaces.Box(low, jnp.ones(n + g), (n + g,), jnp.float32)
        return spaces.Dict({"patch": spaces.Box(0.0, 1.0, shape, jnp.float32),
                            "goal": spaces.Box(-1.0, 1.0, (g,), jnp.float32)})
