"""jaxnav as Gymnasium environments, for the libraries that take one (Stable-Baselines3, CleanRL, ...).

    import gymnasium, jaxnav.adapters.gymnasium_env                  # importing registers the ids
    env = gymnasium.make("jaxnav/Nav-v0", map="maze2.png", guidance="geodesic", render_mode="rgb_array")
    envs = gymnasium.make_vec("jaxnav/Nav-v0", num_envs=512, vectorization_mode="vector_entry_point")

`GymnasiumNavEnv` is one environment (NumPy in and out); `GymnasiumNavVectorEnv` steps N environments in one jitted call
(NumPy in and out, auto-reset in the same step: the finished episode's last observation is
`info["final_obs"]`, Gymnasium's SAME_STEP mode). Both call `jaxnav.env`'s pure functions and add
nothing else. Observations are `{"patch", "goal"}` dicts, or one vector with `flatten=True`. The map's
options (`unknown_free`, `min_clearance`, `min_goal_dist`) and the environment's (`guidance`,
`discs`, `robot`, `max_steps`, ...) pass through `gymnasium.make`. `render_mode="rgb_array"` gives eval.py's
picture of the episode so far (and through Gymnasium's wrappers `"rgb_array_list"`, or `"human"` with
pygame). Needs the optional extra: `pip install 'jaxnav[gymnasium]'`.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import extras

try:
    import gymnasium
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
except ModuleNotFoundError as e:
    raise extras.missing("gymnasium", "jaxnav.adapters.gymnasium_env", e) from None

from jaxnav import compiler
from jaxnav.adapters import common
from jaxnav.env import nav

ENV_ID = "jaxnav/Nav-v0"


def observation_space(params: nav.EnvParams, flatten: bool) -> spaces.Space:
    """One environment's observation space."""
    robot = params.robot
    shape, g = nav.patch_shape(params.patch_size, params.discs.count, robot), nav.goal_size(robot)
    if flatten:
        n = int(np.prod(shape))
        low = np.concatenate([np.zeros(n), -np.ones(g)]).astype(np.float32)
        return spaces.Box(low, np.ones(n + g, np.float32), dtype=np.float32)
    return spaces.Dict({"patch": spaces.Box(0.0, 1.0, shape, np.float32),
                        "goal": spaces.Box(-1.0, 1.0, (g,), np.float32)})


def as_numpy(obs: nav.Observation, flatten: bool):
    """An observation (or a batch of them) as NumPy: a dict, or flat vectors."""
    obs = nav.Observation(patch=np.asarray(obs.patch), goal=np.asarray(obs.goal))
    return nav.flatten(obs) if flatten else {"patch": obs.patch, "goal": obs.goal}


class GymnasiumNavEnv(gymnasium.Env):
    """One navigation environment (Gymnasium API). Pass `params`, or a map name and its options
    (`common.params_for`)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, map: str = "train.png", params: nav.EnvParams | None = None, flatten: bool = False,
                 render_mode: str | None = None, **options):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: jaxnav renders 'rgb_array' (Gymnasium's wrappers "
                             "add 'rgb_array_list' and 'human')")
        self.params = params if params is not None else common.params_for(map, **options)
        self.flatten = flatten
        self.render_mode = render_mode
        self._blocked = common.one_map(self.params)
        self._path: list = []
        self.observation_space = observation_space(self.params, flatten)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._reset = compiler.jit(lambda k: nav.reset(k, self.params))
        self._step = compiler.jit(lambda k, s, a: self._advance(k, s, a))
        self._key = jax.random.PRNGKey(0)
        self._state = None

    def _advance(self, key, state, action):
        nxt, reward, terminated, info = nav.step_env(state, action, self.params, key)
        return nav.observe(nxt, self.params), nxt, reward, terminated, nxt.time >= self.params.max_steps, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(k)
        self._path = [np.asarray(self._state.pos)]
        return as_numpy(obs, self.flatten), {}

    def step(self, action):
        self._key, k = jax.random.split(self._key)  # the turns of wandering, tumbling or stop-and-go obstacles
        action = jnp.asarray(action, jnp.float32)
        obs, self._state, reward, terminated, truncated, info = self._step(k, self._state, action)
        self._path.append(np.asarray(self._state.pos))
        info = {k: np.asarray(v) for k, v in info.items()}
        return as_numpy(obs, self.flatten), float(reward), bool(terminated), bool(truncated) and not bool(terminated), info

    def render(self):
        """The episode so far as an RGB array (render_mode "rgb_array"); None without a render mode."""
        if self.render_mode is None or self._state is None:
            return None
        return common.frame(self._blocked, self._state, self._path, float(self.params.discs.radius))


class GymnasiumNavVectorEnv(VectorEnv):
    """N navigation environments stepped in one jitted call (Gymnasium's vector API, SAME_STEP reset)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 16, map: str = "train.png", params: nav.EnvParams | None = None,
                 flatten: bool = False, **options):
        self.params = params if params is not None else common.params_for(map, **options)
        self.flatten = flatten
        self.num_envs = num_envs
        self.single_observation_space = observation_space(self.params, flatten)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, num_envs)
        self._reset = compiler.jit(lambda k: nav.vector_reset(k, self.params, num_envs))
        self._step = compiler.jit(lambda k, s, a: nav.vector_step(k, s, a, self.params))
        self._key = jax.random.PRNGKey(0)
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed if isinstance(seed, int) else int(seed[0]))
        self._key, k = jax.random.split(self._key)
        obs, self._state = self._reset(k)
        return as_numpy(obs, self.flatten), {}

    def step(self, actions):
        self._key, k = jax.random.split(self._key)
        obs, self._state, reward, terminated, truncated, info = self._step(k, self._state, jnp.asarray(actions, jnp.float32))
        done = np.asarray(terminated) | np.asarray(truncated)
        extra = {"final_obs": as_numpy(info["final_obs"], self.flatten), "_final_obs": done,
                 "collision": np.asarray(info["collision"]), "contact": np.asarray(info["contact"])}
        return (as_numpy(obs, self.flatten), np.asarray(reward), np.asarray(terminated), np.asarray(truncated), extra)


def register() -> None:
    """Register `jaxnav/Nav-v0` (and its vector form) with Gymnasium; done on import."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(ENV_ID, entry_point=GymnasiumNavEnv, vector_entry_point=GymnasiumNavVectorEnv)


register()
