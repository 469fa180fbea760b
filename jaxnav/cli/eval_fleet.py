"""eval.py for fleets (--agents > 1, or the prioritized planner): the fleet's config from the flags, its
table, and its outputs."""
from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from jaxnav import plot
from jaxnav.cli.eval_files import FLEET_TIMES, GIF_STEPS, Setup, fleet_paths_in_metres, in_units, period_of, save
from jaxnav.config import TrainConfig
from jaxnav.env import robot as robots
from jaxnav.evaluation import fleet_eval
from jaxnav.maps import rosmap
from jaxnav.train import checkpoint


def fleet_config(ns: argparse.Namespace, cfg: TrainConfig, agents: int, robot: robots.Robot,
                 loaded: checkpoint.Loaded | None) -> TrainConfig:
    """The evaluation's fleet config (ValueError naming a flag that cannot work)."""
    if agents < 2:
        raise ValueError(f"--controller {ns.controller}: a fleet's controller; pass --agents > 1")
    if ns.scenarios:
        raise ValueError("--scenarios: fleets draw their own starts and goals")
    if ns.disc_count:
        raise ValueError("--disc-count: a fleet's robots are its moving obstacles")
    if loaded is not None and ns.controller == "policy" and loaded.config.agents < 2:
        raise ValueError(f"--agents {agents}: the checkpoint's policy was trained alone and cannot see other robots; "
                         f"train it with --agents")
    mode = ns.fleet or cfg.fleet
    horizon = ns.horizon if ns.horizon is not None else cfg.horizon
    rules = {k: getattr(ns, k) for k in ("min_clearance", "min_goal_dist", "guidance", "guidance_descent")
             if getattr(ns, k) is not None}
    return fleet_eval.fleet_config(dataclasses.replace(cfg, **rules), agents, mode, horizon, ns.max_steps, robot)


def fleet_table(ev: fleet_eval.FleetEvaluation) -> str:
    """A text table of the fleet metrics, one row per seed of a policy."""
    keys = [k for k in ev.per_seed[0] if k != "robots"]
    lines = [f"map {ev.map_name}, {ev.mode} fleets of {ev.agents} robots, controller {ev.controller}: one decision "
             f"for all robots takes {ev.decision_ms:.3g} ms", f"{'':>6} " + " ".join(f"{k:>20}" for k in keys)]
    for s, res in enumerate(ev.per_seed):
        name = str(s) if ev.controller.startswith("policy") else ev.controller
        lines.append(f"{name:>6} " + " ".join(f"{res[k]:>20.4g}" for k in keys))
    return "\n".join(lines)


def fleet_main(ns: argparse.Namespace, s: Setup, cfg: TrainConfig) -> int:
    """eval.py for fleets: the table, the JSON, the first fleet's picture and animation (on a ROS map's
    frame, its robots' paths in metres too)."""
    fleets = -(-ns.episodes // cfg.agents)
    ev = fleet_eval.on_map(s.loaded, cfg, s.map_name, s.blocked, fleets, ns.seed, ns.controller, s.spec, s.guard)
    result = {"map": s.map_name, "checkpoint": s.path, "controller": ev.controller, "agents": cfg.agents,
              "fleet": cfg.fleet, "horizon": cfg.horizon, "fleets": fleets, "max_steps": cfg.max_steps,
              "seed": ns.seed, **{robots.PREFIX + f.name: getattr(cfg.robot, f.name) for f in dataclasses.fields(cfg.robot)},
              "decision_ms": ev.decision_ms, "per_seed": ev.per_seed}
    period = period_of(ns, cfg)
    if period:
        ev = dataclasses.replace(ev, per_seed=[in_units(r, period=period, times=FLEET_TIMES) for r in ev.per_seed])
        result["per_seed"] = ev.per_seed
    if s.frame is not None:
        result["frame"] = {"resolution": s.frame.resolution, "origin": list(s.frame.origin)}
        result["paths_m"] = fleet_paths_in_metres(np.asarray(ev.recorded[0][0]), s.frame)
    animation = plot.gif_bytes(fleet_eval.frames(ev, cfg.robot_radius, GIF_STEPS)) if ns.gif else None
    print(fleet_table(ev), flush=True)
    if s.frame is not None:
        print(f"in metres: {rosmap.describe(s.frame)}; the JSON holds the paths of the first fleet's robots (paths_m)",
              flush=True)
    save(s.out, s.stem, result, ev.pictures, ns.gif, animation)
    return 0
