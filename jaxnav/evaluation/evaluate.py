"""Quantitative evaluation of a trained agent on a map: greedy episodes, per-episode metrics, pictures.

The controller is the checkpoint's policy (every seed), or a baseline that learns nothing
(`jaxnav.control.controllers`: `follow`, `replan`); all of them run on the same episodes: the same starts, goals
and obstacle draws for a map, seed and setting.

Metrics (per episode, then mean and standard deviation over episodes):
- success: the goal was reached within max_steps; collision: the episode ended on a moving obstacle;
  timeout: neither;
- contact: fraction of steps that ended in wall contact;
- length_ratio (successes): (path length + the last gap to the goal, at most the goal radius) / the
  shortest 8-connected path between the start and goal cells' centres (an any-angle path can beat it
  by up to 8%, so values a little under 1 occur);
- min_clearance: smallest exact distance from a visited position to a blocked square (capped at 8), less
  the robot's radius (the body's clearance);
- smoothness: mean absolute heading change per step, in radians (0 = straight line);
- steps (successes): steps to reach the goal.
"""
from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import compiler, plot
from jaxnav.config import TrainConfig
from jaxnav.control import controllers, mppi, rollout, shield
from jaxnav.env import nav
from jaxnav.env.discs import Discs
from jaxnav.env.robot import Robot
from jaxnav.learn import ddpg
from jaxnav.maps import shortest
from jaxnav.maps.errors import MapError
from jaxnav.maps.files import read_blocked, resolve_map_path
from jaxnav.maps.grid import MapData, build_map
from jaxnav.train import checkpoint

CLEARANCE_CAP = 8


def clearance(blocked: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Exact distance from each point [N, 2] to the nearest blocked square (border included), capped."""
    r = CLEARANCE_CAP
    pad = np.pad(blocked, r + 1, constant_values=True)
    offs = np.arange(-r, r + 1)
    out = np.empty(len(pts))
    for a in range(0, len(pts), 4096):
        p = pts[a:a + 4096]
        cell = np.floor(p).astype(int)
        ii = cell[:, 0, None, None] + offs[None, :, None]  # [n, 2r+1, 1] rows of the window
        jj = cell[:, 1, None, None] + offs[None, None, :]
        blk = pad[ii + r + 1, jj + r + 1]
        dy = np.maximum(np.abs(p[:, 0, None, None] - (ii + 0.5)) - 0.5, 0.0)
        dx = np.maximum(np.abs(p[:, 1, None, None] - (jj + 0.5)) - 0.5, 0.0)
        d = np.where(blk, np.hypot(dy, dx), np.inf).reshape(len(p), -1).min(axis=1)
        out[a:a + 4096] = np.minimum(d, r)
    return out


def heading_change(path: np.ndarray) -> float:
    """Mean absolute change of heading between consecutive moving steps of one path [T+1, 2]."""
    step = np.diff(path, axis=0)
    step = step[np.linalg.norm(step, axis=1) > 1e-6]
    if len(step) < 2:
        return 0.0
    ang = np.arctan2(step[:, 0], step[:, 1])
    turn = np.angle(np.exp(1j * np.diff(ang)))
    return float(np.mean(np.abs(turn)))


STALL_STEPS, STALL_CELLS = 100, 1.0  # a timed-out episode "stalled" if it moved less than 1 cell in its last 100 steps


def episode_metrics(blocked: np.ndarray, paths: np.ndarray, length: np.ndarray, success: np.ndarray,
                    contacts: np.ndarray, shortest_len: np.ndarray, goals: np.ndarray | None = None,
                    collided: np.ndarray | None = None, body: float = 0.0) -> dict[str, np.ndarray]:
    """Per-episode metrics from recorded paths [T+1, n, 2] (NaN where a metric does not apply)."""
    n = paths.shape[1]
    plen, turn = np.empty(n), np.empty(n)
    walked = [paths[: int(length[k]) + 1, k].astype(np.float64) for k in range(n)]
    for k, p in enumerate(walked):
        gap = 0.0 if goals is None else float(np.linalg.norm(p[-1] - goals[k]))
        plen[k] = np.linalg.norm(np.diff(p, axis=0), axis=1).sum() + gap
        turn[k] = heading_change(p)
    first = np.cumsum([0] + [len(p) for p in walked[:-1]])  # each episode's first point in them all
    clear = np.minimum.reduceat(clearance(blocked, np.concatenate(walked)), first)  # one call for every point
    ok = success.astype(bool)
    hit = np.zeros(n, bool) if collided is None else collided.astype(bool)
    still = np.array([np.linalg.norm(np.diff(p[-STALL_STEPS - 1:], axis=0), axis=1).sum() < STALL_CELLS for p in walked])
    return {
        "success": ok.astype(float), "collision": hit.astype(float), "timeout": (~ok & ~hit).astype(float),
        "stalled": (~ok & ~hit & still).astype(float),
        "contact": contacts / np.maximum(length, 1),
        "length_ratio": np.where(ok, plen / np.maximum(shortest_len, 1e-9), np.nan),
        "min_clearance": clear - body, "smoothness": turn,
        "steps": np.where(ok, length.astype(float), np.nan),
    }


def summarise(metrics: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of each metric over the episodes where it applies."""
    out = {}
    for k, v in metrics.items():
        v = v[np.isfinite(v)]
        out[k] = {"mean": float(v.mean()) if v.size else math.nan, "std": float(v.std()) if v.size else math.nan,
                  "n": int(v.size)}
    return out


def jsonable(x):
    """A copy of nested results with NaN replaced by None, so the JSON written is strict."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclasses.dataclass(frozen=True)
class Scene:
    """What the episodes hold besides the map: guidance and moving obstacles (from a run's config, or
    changed for the evaluation)."""

    guidance: str = "euclidean"
    discs: Discs = Discs()  # every disc in every episode (min_count -1)
    robot: Robot = Robot()  # the run's robot (a policy only drives the robot it was trained as)
    descent: str = "central"  # how geodesic guidance differences its fields (`geodesic.sample`)

    @classmethod
    def of(cls, cfg: TrainConfig, guidance: str | None = None, descent: str | None = None, **changes) -> Scene:
        """A config's scene, its guidance, descent and discs' fields changed by `changes` (None keeps the
        config's; DiscError names a setting out of range); without discs nothing wanders, tumbles or stops."""
        discs = dataclasses.replace(cfg.discs, min_count=-1, **{k: v for k, v in changes.items() if v is not None})
        return cls(guidance or cfg.guidance, discs.checked().effective(), cfg.robot, descent or cfg.guidance_descent)


@dataclasses.dataclass
class Evaluation:
    """Results for one map and one controller (one row per seed of a checkpoint's policy)."""

    map_name: str
    guidance: str
    controller: str
    per_seed: list[dict[str, dict[str, float]]]
    pictures: list  # one PIL image per row
    decision_ms: float  # compute of one decision for all episodes at once (observation included)
    recorded: list  # per row: (Episodes, paths [T+1, n, 2], obstacle centres [T+1, n, K, 2]) for animations
    starts: nav.EnvState
    blocked: np.ndarray


def episode_starts(m: MapData, pairs: np.ndarray | None, n: int, key: jax.Array, params: nav.EnvParams):
    """Start states: scenario cells (centres) or n fresh draws from the map's start/goal table; their
    obstacles drawn from the same key."""
    if pairs is None:
        return nav.fresh_states(key, params, n)
    pts = np.asarray(pairs, np.float32) + 0.5
    return nav.given_states(key, pts[:, :2], pts[:, 2:], params)


def guided(m: MapData, starts: nav.EnvState, params: nav.EnvParams, guidance: str):
    """Params and starts for a guidance mode. The episodes are drawn the same way for both modes; geodesic
    guidance then gets a distance field for each distinct goal cell of them."""
    if guidance == "euclidean":
        return params, starts
    cells = np.floor(np.concatenate([np.asarray(starts.pos), np.asarray(starts.goal)], axis=1)).astype(np.int32)
    geo = nav.make_bank_params([m], [cells], params.patch_size, guidance, params.discs.on_host(),
                               params.robot.on_host(), params.descent, **nav.constants(params))
    return geo, starts.replace(slot=geo.map.pair_slot)


def episodes_for(cfg: TrainConfig, scene: Scene, map_path: str, blocked: np.ndarray, episodes: int, max_steps: int,
                 seed: int, pairs: np.ndarray | None = None) -> tuple[MapData, nav.EnvParams, nav.EnvState]:
    """The map, environment params and start states of an evaluation: a function of the map, the seed,
    the scene and the run's start/goal rules only, so every controller gets the same episodes."""
    body = scene.robot.radius
    m = build_map(blocked, name=map_path, min_clearance=cfg.min_clearance, min_goal_dist=cfg.min_goal_dist,
                  seed=10_000 + seed, body=body) if pairs is None else build_map(
        blocked, name=map_path, min_clearance=0.0, min_goal_dist=0.0, max_pairs=1, body=body)
    try:
        params = nav.make_params(m, discs=scene.discs, robot=scene.robot, use_margin=0.0 if cfg.no_margin else 1.0,
                                 max_steps=max_steps, collision_penalty=cfg.collision_penalty,
                                 descent=scene.descent)
    except ValueError as e:
        raise MapError(str(e)) from None
    starts = episode_starts(m, pairs, episodes, jax.random.PRNGKey(seed), params)
    params, starts = guided(m, starts, params, scene.guidance)
    return m, params, starts


def make_controllers(name: str, loaded: checkpoint.Loaded | None, cfg: TrainConfig, params: nav.EnvParams,
                     blocked: np.ndarray, starts: nav.EnvState, window: int = 0,
                     horizon: int = 0, spec: mppi.MppiSpec | None = None) -> list[controllers.Controller]:
    """The controllers evaluated: one per seed of the checkpoint's policy, or one baseline."""
    if name == "follow":
        return [controllers.follow(params)]
    if name == "mppi":
        return [mppi.controller(params, blocked, np.asarray(starts.goal), spec or mppi.MppiSpec())]
    if name == "replan":
        return [controllers.replan(params, blocked, np.asarray(starts.goal), window, horizon)]
    if loaded is None:
        raise checkpoint.CheckpointError("the policy controller needs a checkpoint: train first or pass --checkpoint")
    seen = loaded.config.discs_seen  # moving obstacles, or a fleet's others
    if seen and not params.discs.count or params.discs.count and not seen:
        trained = "with" if seen else "without"
        flag, what = ("agents", "other robots") if loaded.config.agents > 1 else ("disc-count", "moving obstacles")
        raise ValueError(f"--{flag}: the checkpoint's policy was trained {trained} {what}"
                         f" and sees {'two patch channels' if seen else 'one'}; "
                         f"evaluate it {'with' if seen else 'without'} them")
    nets = ddpg.make_networks(cfg.learner)
    actor = checked_actor(loaded, nets, params.patch_size)
    act = ddpg.greedy_act(nets)
    n_seeds = jax.tree_util.tree_leaves(actor)[0].shape[0]
    return [controllers.learned(act, jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)[s]), actor))
            for s in range(n_seeds)]


def on_map(loaded: checkpoint.Loaded | None, map_path: str, episodes: int, max_steps: int, seed: int,
             pairs: np.ndarray | None = None, blocked: np.ndarray | None = None, n_pictures: int = 12,
             controller: str = "policy", scene: Scene | None = None, window: int = 0,
             horizon: int = 0, start_rules: dict | None = None, spec: mppi.MppiSpec | None = None,
             guard: shield.ShieldSpec | None = None) -> Evaluation:
    """Greedy episodes of a controller on a map (the checkpoint's policy: each of its seeds), under the
    checkpoint's scene unless `scene` is given; metrics and a path picture per seed. `window` and
    `horizon` are the replanner's (`controllers.replan`), `spec` MPPI's; `guard` puts the shield over
    the controller (its metric `shield`: the share of an episode's steps at which it intervened);
    `start_rules` changes the run's min_clearance and min_goal_dist for the start/goal draws."""
    cfg = loaded.config if loaded is not None else TrainConfig()
    cfg = dataclasses.replace(cfg, **{k: v for k, v in (start_rules or {}).items() if v is not None})
    scene = scene or Scene.of(cfg)
    blocked = read_blocked(resolve_map_path(map_path)) if blocked is None else blocked
    m, params, starts = episodes_for(cfg, scene, map_path, blocked, episodes, max_steps, seed, pairs)
    ctrls = make_controllers(controller, loaded, cfg, params, blocked, starts, window, horizon, spec)
    if guard is not None:
        ctrls = [shield.wrap(c, shield.make(params, guard)) for c in ctrls]
    act, init = ctrls[0].act, ctrls[0].init
    key = jax.random.PRNGKey(seed)  # with the starts given, it draws only the turns of wandering obstacles
    run = compiler.jit(lambda p, s: rollout.record(act, p, params, key, 0, max_steps, starts=s, init=init))
    runs = [jax.device_get(run(ctrl.params, starts)) for ctrl in ctrls]
    ref = reference_lengths(blocked, starts, np.any([r[0].success for r in runs], axis=0))
    per_seed, pictures, recorded = [], [], []
    for s, (ep, paths, _, centres, memory) in enumerate(runs):
        met = episode_metrics(blocked, paths, ep.length, ep.success, ep.contacts, ref, np.asarray(starts.goal),
                              ep.collided, params.robot.radius)
        if guard is not None:
            met["shield"] = np.asarray(memory.interventions) / np.maximum(np.asarray(ep.length), 1)
        per_seed.append(summarise(met))
        label = f"seed {s}" if controller == "policy" else controller
        pictures.append(path_picture(blocked, paths, ep, starts, n_pictures, f"{map_path} - {label}"))
        recorded.append((ep, paths, centres))
    decision_ms = 1e3 * controllers.timing(ctrls[0], params, starts)
    name = controller + (" + shield" if guard is not None else "")
    return Evaluation(map_name=map_path, guidance=scene.guidance, controller=name, per_seed=per_seed,
                      pictures=pictures, decision_ms=decision_ms, recorded=recorded, starts=starts, blocked=blocked)


def reference_lengths(blocked: np.ndarray, starts: nav.EnvState, needed: np.ndarray) -> np.ndarray:
    """The shortest path's length from each episode's start cell to its goal cell where `needed` (the
    episodes some controller completed: the length ratio is of successes only), NaN elsewhere."""
    s_cells = np.floor(np.asarray(starts.pos)).astype(int)
    g_cells = np.floor(np.asarray(starts.goal)).astype(int)
    return np.array([shortest.shortest_length(blocked, tuple(a), tuple(b)) if need else np.nan
                     for a, b, need in zip(s_cells, g_cells, needed)])


def checked_actor(loaded: checkpoint.Loaded, nets: ddpg.Networks, patch_size: int):
    """The checkpoint's policy parameters [seeds, ...] (its config's --policy: the target or the online
    actor), checked against the network its config describes."""
    try:
        actor = loaded.state["learner"][ddpg.POLICY_FIELDS[loaded.config.policy]]
    except (KeyError, TypeError):
        raise checkpoint.CheckpointError("checkpoint: no actor parameters inside") from None
    z = ddpg.patch_template(loaded.config.learner, patch_size)
    goal = ddpg.goal_template(loaded.config.learner)
    template = jax.eval_shape(lambda: nets.actor.init(jax.random.PRNGKey(0), z, goal))
    ok = jax.tree_util.tree_structure(template) == jax.tree_util.tree_structure(actor) and all(
        np.shape(a)[1:] == b.shape for a, b in zip(jax.tree_util.tree_leaves(actor), jax.tree_util.tree_leaves(template)))
    if not ok:
        raise checkpoint.CheckpointError(
            f"checkpoint: its actor parameters do not fit the network of its config "
            f"(conv {loaded.config.conv}, hidden {loaded.config.hidden}, patch {patch_size}x{patch_size}); "
            f"checkpoints from before the first dense layer was split in two (kernel_x, kernel_g) do not fit either and "
            f"need retraining")
    return actor


def path_picture(blocked, paths, ep, starts, n: int, title: str):
    """A few paths (successes first, then failures, so both show when there are any)."""
    ok = np.asarray(ep.success)
    pick = list(np.nonzero(ok)[0][: max(n - min(n // 3, int((~ok).sum())), 0)]) + list(np.nonzero(~ok)[0][: n // 3])
    pick = pick[:n]
    scale = max(3, min(8, 600 // max(blocked.shape)))
    img = plot.draw_paths(blocked, [paths[: int(ep.length[k]) + 1, k] for k in pick], [bool(ok[k]) for k in pick],
                          scale=scale, title=title)
    return plot.draw_goals(img, [np.asarray(starts.goal)[k] for k in pick], scale=scale, top=16)


def episode_frames(ev: Evaluation, recorded, episodes: int, radius: float, limit: int) -> list:
    """Animation frames of the first episodes of one recorded row (at most `limit` steps)."""
    ep, paths, centres = recorded
    e = min(episodes, paths.shape[1])
    outcome = ["success" if ep.success[k] else "collision" if ep.collided[k] else "timeout" for k in range(e)]
    blocked = ev.blocked
    scale = max(2, min(5, 300 // max(blocked.shape)))
    lengths = np.minimum(np.asarray(ep.length[:e]), limit)
    return plot.animation_frames(blocked, paths[:, :e], centres[:, :e], lengths, np.asarray(ev.starts.goal)[:e],
                                 outcome, radius, scale=scale, titles=[ev.controller] * e)
