"""A controller's fleets on a map: the same fleets for every controller, the fleet metrics, a picture of
the first fleet's paths and its animation frames."""
from __future__ import annotations

import dataclasses

import jax
import numpy as np

from jaxnav import compiler, plot
from jaxnav.config import TrainConfig
from jaxnav.control import controllers, fleet_rollout, mppi, shield
from jaxnav.env import fleet
from jaxnav.env.robot import Robot
from jaxnav.evaluation import evaluate
from jaxnav.maps.grid import MapData, build_map
from jaxnav.train import bank, checkpoint

NAMES = ("policy", "follow", "replan", "prioritized", "mppi")
WINDOW = 12  # the replanners' window radius (the robot study's)
HORIZON = 8  # their foresight, steps (the others' courses; prioritized replanning needs one)
RECORD = 400  # steps of the first fleet recorded for its picture and animation


@dataclasses.dataclass
class FleetEvaluation:
    """Results for one map and one controller (one row per seed of a checkpoint's policy)."""

    map_name: str
    mode: str
    agents: int
    controller: str
    per_seed: list[dict]  # `fleet_rollout.summary` of each row
    decision_ms: float  # one decision for every robot of every fleet (observation included)
    pictures: list  # one PIL image per row: the first fleet's paths
    recorded: list  # per row: (positions, goals) of the first fleet [T + 1, N, 2], NaN once a robot has left
    blocked: np.ndarray


def fleet_config(cfg: TrainConfig, agents: int, mode: str, horizon: int, max_steps: int, robot: Robot) -> TrainConfig:
    """The run's config with the fleet, time limit and robot of the evaluation."""
    return dataclasses.replace(cfg.with_robot(robot), agents=agents, fleet=mode, horizon=horizon, max_steps=max_steps)


def fleets_for(cfg: TrainConfig, map_path: str, blocked: np.ndarray, seed: int,
               fleets: int) -> tuple[MapData, fleet.FleetParams, fleet.FleetState]:
    """The map, fleet params and starting fleets of an evaluation: a function of the map, the seed and the
    config only, so every controller meets the same fleets. MapError names a map that cannot hold them."""
    m = build_map(blocked, name=map_path, min_clearance=cfg.min_clearance, min_goal_dist=cfg.min_goal_dist,
                  seed=10_000 + seed, body=cfg.robot_radius)
    fp = bank.env_params_for([m], cfg, seed=10_000 + seed)
    starts = compiler.jit(fleet_rollout.starts, static_argnums=2)(jax.random.PRNGKey(seed), fp, fleets)
    return m, fp, starts


def make_controllers(name: str, loaded: checkpoint.Loaded | None, cfg: TrainConfig, fp: fleet.FleetParams,
                     m: MapData, spec: mppi.MppiSpec | None = None) -> list[controllers.Controller]:
    """The controllers evaluated: one per seed of the checkpoint's policy, or one baseline. The replanners
    plan each robot around the others it sees, foreseeing their courses; `prioritized` also in a fixed
    order, each robot after those before it have chosen."""
    goals = np.unique(np.asarray(fp.env.map.pairs)[:, 2:], axis=0) + 0.5
    if name in ("replan", "prioritized"):
        rp = controllers.replan(fp.env, m.blocked, goals, WINDOW, HORIZON)
        return [rp if name == "replan" else controllers.prioritized(rp, fp.env, fp.agents)]
    if name == "mppi":  # each robot plans around the others it sees, at their current velocity
        return [mppi.controller(fp.env, m.blocked, goals, spec or mppi.MppiSpec())]
    return evaluate.make_controllers(name, loaded, cfg, fp.env, m.blocked, None)


def on_map(loaded: checkpoint.Loaded | None, cfg: TrainConfig, map_path: str, blocked: np.ndarray, fleets: int,
           seed: int, controller: str = "policy", spec: mppi.MppiSpec | None = None,
           guard: shield.ShieldSpec | None = None) -> FleetEvaluation:
    """`fleets` fleets of `cfg.agents` robots (`fleet_config`) driven by a controller on a map, under the
    shield when `guard` is given (its metric `shield`: the share of robot steps at which it intervened)."""
    m, fp, starts = fleets_for(cfg, map_path, blocked, seed, fleets)
    ctrls = make_controllers(controller, loaded, cfg, fp, m, spec)
    if guard is not None:
        ctrls = [shield.wrap(c, shield.make(fp.env, guard, fp.agents)) for c in ctrls]
    act, init = ctrls[0].act, ctrls[0].init
    record = min(RECORD, cfg.horizon if cfg.fleet == "lifelong" else cfg.max_steps)
    run = compiler.jit(lambda p, s: fleet_rollout.run(act, p, fp, s, jax.random.PRNGKey(seed), record, init))
    per_seed, pictures, recorded = [], [], []
    for s, ctrl in enumerate(ctrls):
        ep, path, goal, _, memory = jax.device_get(run(ctrl.params, starts))
        per_seed.append(fleet_rollout.summary(ep, fp))
        if guard is not None:
            steps = ep.length if fp.mode == "episodic" else np.repeat(ep.steps, fp.agents)
            per_seed[-1]["shield"] = float(np.sum(memory.interventions) / max(int(np.sum(steps)), 1))
        label = f"seed {s}" if controller == "policy" else controller
        scale = max(2, min(8, 600 // max(blocked.shape)))
        pictures.append(plot.fleet_picture(blocked, path, goal, scale, f"{map_path} - {label}, fleet 0 of {fleets}"))
        recorded.append((path, goal))
    decision_ms = 1e3 * controllers.timing(ctrls[0], fp.env, fleet.robots_of(starts))
    name = controller + ("" if guard is None else " + shield, prioritized" if guard.prioritized else " + shield")
    return FleetEvaluation(map_name=map_path, mode=fp.mode, agents=fp.agents, controller=name, per_seed=per_seed,
                           decision_ms=decision_ms, pictures=pictures, recorded=recorded, blocked=blocked)


def frames(ev: FleetEvaluation, radius: float, limit: int) -> list:
    """Animation frames of the first fleet of the first row (at most `limit` steps, until all have left)."""
    path, goal = ev.recorded[0]
    on = np.any(np.isfinite(path[:, :, 0]), axis=1)
    last = min(limit, int(np.nonzero(on)[0].max()) + 1 if on.any() else 1)
    scale = max(2, min(5, 300 // max(ev.blocked.shape)))
    return plot.fleet_frames(ev.blocked, path[:last + 1], goal[:last + 1], radius, scale, ev.controller)
