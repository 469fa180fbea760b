"""A trained policy as an ONNX file, for a robot that runs onnxruntime and not JAX (the `export` extra).

    python -m jaxnav.cli.export runs/robot policy.onnx     # or: jaxnav-export runs/robot policy.onnx

The file holds one seed's greedy actor: inputs `sensor` [B, ...] (the patch or scan, as `Policy` takes it)
and `goal` [B, 2] ([B, 4] under diff drive), output `action` [B, 2] in (-1, 1), the batch size free.
`check` runs it under onnxruntime against JAX on recorded observations.

`export_shield` writes the safety shield (`jaxnav.control.shield`) for one robot on one map, to run after
the actor: inputs `position` [2] (cells), under diff drive `drive` [3] (heading, speed, turn rate of the
last step), with discs `centres` and `previous` [K, 2] (now and one step earlier; K fixed at export, a
far-off disc pads fewer), and the actor's `proposal` [2]; outputs `action` [2] and `changed` (bool).
It is exported for one robot, not a batch: a robot runs one, and the batched graph's nested maps do not
run under onnxruntime.
"""
from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import extras
from jaxnav.adapters.policy import Policy
from jaxnav.control import shield as shields
from jaxnav.env import drive, nav, obstacles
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


def shield_inputs(sp: shields.ShieldParams, discs: int) -> dict[str, tuple[int, ...]]:
    """The shield file's inputs and their shapes."""
    parts = {"position": (2,)}
    if sp.diff:
        parts["drive"] = (3,)
    if discs:
        parts.update(centres=(discs, 2), previous=(discs, 2))
    parts["proposal"] = (2,)
    return parts


def shield_fn(sp: shields.ShieldParams, discs: int):
    """One robot's shield as a function of the file's inputs, in their order: (action, changed)."""
    names = list(shield_inputs(sp, discs))

    def fn(*args):
        x = dict(zip(names, args))
        d = None if "drive" not in x else drive.Drive(heading=x["drive"][0], speed=x["drive"][1], turn=x["drive"][2])
        now = x.get("centres", jnp.zeros((0, 2), jnp.float32))
        prev = x.get("previous", now)
        state = nav.EnvState(pos=x["position"], goal=x["position"], time=jnp.int32(0), slot=jnp.int32(0),
                             obstacles=obstacles.Obstacles(pos=now, vel=now - prev, prev=prev), drive=d)
        return shields.shield_one(sp, state, x["proposal"])

    return fn


def export_shield(sp: shields.ShieldParams, discs: int, path: str) -> None:
    """Write one robot's shield on `sp`'s map among `discs` discs to `path` as ONNX."""
    try:
        from jax2onnx import to_onnx
    except ImportError:
        raise ImportError(MISSING) from None
    logging.getLogger("onnx_ir").setLevel(logging.ERROR)
    inputs = shield_inputs(sp, discs)
    to_onnx(shield_fn(sp, discs), list(inputs.values()), input_names=list(inputs), output_names=["action", "changed"],
            return_mode="file", output_path=path)


def check_shield(sp: shields.ShieldParams, discs: int, path: str, cases: dict[str, np.ndarray]) -> tuple[float, int]:
    """Largest difference between the shield file's actions and JAX's on `cases` (each input's rows), and
    how many of them it changed (a mismatch in `changed` counts as a difference of 1)."""
    try:
        import onnxruntime
    except ImportError:
        raise ImportError(MISSING) from None
    options = onnxruntime.SessionOptions()
    options.log_severity_level = 3  # not its notes on unused constants the converter leaves
    session = onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    want_a, want_c = jax.jit(jax.vmap(shield_fn(sp, discs)))(*cases.values())
    worst = 0.0
    for i in range(len(want_c)):
        a, c = session.run(["action", "changed"], {k: v[i].astype(np.float32) for k, v in cases.items()})
        worst = max(worst, float(np.max(np.abs(a - np.asarray(want_a[i])))), float(bool(c) != bool(want_c[i])))
    return worst, int(np.sum(want_c))


def shield_cases(sp: shields.ShieldParams, blocked: np.ndarray, discs: int, n: int,
                 seed: int = 0) -> dict[str, np.ndarray]:
    """n states where the shield has to act as often as not: the robot on a free cell, near the walls,
    with the discs placed around it on courses at it, and random proposals."""
    rng = np.random.default_rng(seed)
    free = np.argwhere(~np.asarray(blocked, bool))
    pos = (free[rng.integers(len(free), size=n)] + rng.uniform(0.2, 0.8, (n, 2))).astype(np.float32)
    out = {"position": pos}
    if sp.diff:
        speed = rng.uniform(0, float(sp.max_speed), n) if not sp.reverse else rng.uniform(-1, 1, n) * float(sp.max_speed)
        out["drive"] = np.stack([rng.uniform(-np.pi, np.pi, n), speed,
                                 rng.uniform(-1, 1, n) * float(sp.max_turn)], 1).astype(np.float32)
    if discs:
        now = pos[:, None] + rng.uniform(-6, 6, (n, discs, 2))
        out.update(centres=now.astype(np.float32), previous=(now - rng.uniform(-0.5, 0.5, now.shape)).astype(np.float32))
    out["proposal"] = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    return out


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
