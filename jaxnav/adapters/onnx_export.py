"""A trained policy as an ONNX file, for a robot that runs onnxruntime and not JAX (the `export` extra).

    python -m jaxnav.cli.export runs/robot policy.onnx     # or: jaxnav-export runs/robot policy.onnx

The file holds one seed's greedy actor: inputs `sensor` [B, ...] (the patch or scan, as `Policy` takes it)
and `goal` [B, 2] ([B, 4] under diff drive), output `action` [B, 2] in (-1, 1), the batch size free.
`check` runs it under onnxruntime against JAX on recorded observations.
"""
from __future__ import annotations

import logging

import jax
import numpy as np

from jaxnav import extras
from jaxnav.adapters.policy import Policy
from jaxnav.env import nav
from jaxnav.maps.grid import PATCH_SIZE

MISSING = extras.hint("export", "ONNX export") + " (jax2onnx and onnxruntime)"


def export(pi: Policy, path: str) -> None:
    """Write `pi`'s actor to `path` as ONNX (ImportError with the install line when the extra is missing)."""
    try:
        from jax2onnx import to_onnx
    except ImportError:
        raise ImportError(MISSING) from None
    logging.getLogger("onnx_ir").setLevel(logging.ERROR)  # its notes on shape constants, not for a user
    sensor = ("B",) + nav.patch_shape(PATCH_SIZE, pi.config.discs_seen, pi.config.robot)
    goal = ("B", nav.goal_size(pi.config.robot))
    fn = lambda s, g: pi.apply(s, g)
    to_onnx(fn, [sensor, goal], input_names=["sensor", "goal"], output_names=["action"], return_mode="file",
            output_path=path)


def run(path: str, sensor: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The ONNX file's actions for a batch of observations, under onnxruntime."""
    try:
        import onnxruntime
    except ImportError:
        raise ImportError(MISSING) from None
    session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
    return session.run(["action"], {"sensor": sensor.astype(np.float32), "goal": goal.astype(np.float32)})[0]


def check(pi: Policy, path: str, sensor: np.ndarray, goal: np.ndarray) -> float:
    """Largest difference between the ONNX file's actions and JAX's on the observations given."""
    want = np.asarray(jax.device_get(pi.apply(sensor, goal)))
    return float(np.max(np.abs(run(path, sensor, goal) - want)))


def recorded(pi: Policy, blocked: np.ndarray, name: str, n: int, steps: int = 10, seed: int = 0):
    """About n observations (sensor, goal) the policy meets on a map: n // steps greedy episodes (the run's
    scene) observed at each of their first `steps` steps."""
    from jaxnav.evaluation import evaluate  # the evaluation's episodes: its starts, discs and guidance

    cfg = pi.config
    episodes = max(1, n // steps)
    _, params, state = evaluate.episodes_for(cfg, evaluate.Scene.of(cfg), name, blocked, episodes, cfg.max_steps, seed)
    keys = jax.random.split(jax.random.PRNGKey(seed), steps)

    def body(s, k):
        obs = jax.vmap(nav.observe, (0, None))(s, params)
        action = pi.apply(obs.patch, obs.goal)
        nxt = nav.vector_step_env(s, action, params, jax.random.split(k, episodes))[0]
        return nxt, (obs.patch, obs.goal)

    _, (sensor, goal) = jax.jit(lambda s: jax.lax.scan(body, s, keys))(state)
    flat = lambda x: np.asarray(x).reshape((-1,) + x.shape[2:])
    return flat(sensor), flat(goal)
