"""eval.py's logic: find the checkpoint, evaluate a controller on a map, print a table, write JSON and pictures
(fleets: `eval_fleet`; the files and the real units: `eval_files`)."""
from __future__ import annotations

import argparse
import dataclasses
import glob
import os
import sys

import numpy as np

from jaxnav import compiler, config, plot
from jaxnav.cli.eval_files import GIF_STEPS, LENGTHS, TIMES, Setup, check_outputs, in_units, paths_in_metres, period_of, save
from jaxnav.cli.eval_fleet import fleet_config, fleet_main
from jaxnav.config import TrainConfig
from jaxnav.control import mppi, shield
from jaxnav.env import discs as disc_spec
from jaxnav.env import robot as robots
from jaxnav.env.discs import Discs
from jaxnav.evaluation import evaluate, fleet_eval
from jaxnav.maps import rosmap, scenarios
from jaxnav.maps.errors import MapError
from jaxnav.maps.files import ROS_SUFFIXES, read_blocked, resolve_map_path
from jaxnav.train import checkpoint

METRICS = ["success", "collision", "timeout", "stalled", "contact", "length_ratio", "min_clearance", "smoothness", "steps"]
EVAL_RANGES = {"episodes": (1, 100_000), "max_steps": (1, 100_000), "paths": (0, 1000), "gif_episodes": (1, 16),
               "seed": (0, 2**31 - 1)}
FLEET_RANGES = {"agents": (1, 65_536), "horizon": (1, 1_000_000)}  # each None: the checkpoint's
MAX_WINDOW = 128  # the replanner's window radius: (2 x 128 + 1)^2 cells per agent, past which memory runs out
# the `Discs` and `Robot` fields eval.py sets (--disc-*, --robot-*; each None: the checkpoint's); every disc
# takes part in every episode; a policy reads its sensor and drives its drive as trained, so those must stay
# the checkpoint's
DISC_FIELDS = tuple(f.name for f in dataclasses.fields(Discs) if f.name != "min_count")
ROBOT_FIELDS = tuple(f.name for f in dataclasses.fields(robots.Robot))
TRAINED_AS = ("drive", "sensor", "beams", "reverse")


def add_spec_flags(p, prefix: str, names: tuple[str, ...], spec) -> None:
    """A flag for each field of a spec, named and explained as train.py's (its old names hidden)."""
    helps = {f.name: f.metadata["help"] for f in dataclasses.fields(TrainConfig)}
    for name in names:
        field, default = prefix + name, getattr(spec, name)
        flag = "--" + field.replace("_", "-")
        text = helps[field].split(" (default:")[0]
        if isinstance(default, bool):
            p.add_argument(flag, action="store_true", default=None, help=f"{text} (default: the checkpoint's)")
            config.add_renamed(p, field, nargs=0)
            continue
        typ = type(default)
        p.add_argument(flag, type=typ, default=None, metavar=field.upper(),
                       help=f"{text} (default: the checkpoint's, {default:g} without one)" if typ is float
                       else f"{text} (default: the checkpoint's, {default} without one)")
        config.add_renamed(p, field, type=typ, metavar=field.upper())


MPPI_HELP = {"samples": "sampled control sequences per agent and step", "horizon": "steps of each sequence",
             "temperature": "softmin selectiveness of the samples by cost", "noise": "std of the sampled "
             "perturbation per action axis", "gamma": "Nav2's control-cost weight", "w_goal": "weight of progress "
             "along the geodesic distance", "w_wall": "weight of wall repulsion", "w_disc": "weight of disc repulsion",
             "w_smooth": "weight of action changes", "margin": "clearance (cells) below which a point collides",
             "inflation": "clearance (cells) within which repulsion applies"}


def add_mppi_flags(g) -> None:
    """--mppi-<setting> for each `MppiSpec` field, its default the spec's."""
    for f in dataclasses.fields(mppi.MppiSpec):
        g.add_argument("--mppi-" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                       metavar=f.name.upper(),
                       help=f"--controller mppi: {MPPI_HELP[f.name]} (default: %(default)s)")


def mppi_spec(ns: argparse.Namespace) -> mppi.MppiSpec:
    """The MPPI settings the flags give (ValueError naming one out of range)."""
    spec = mppi.MppiSpec(**{f.name: getattr(ns, "mppi_" + f.name) for f in dataclasses.fields(mppi.MppiSpec)})
    spec.check()
    return spec


def guard_of(ns: argparse.Namespace) -> shield.ShieldSpec | None:
    """The shield the flags ask for (None without --shield; ValueError naming a setting out of range or
    given without --shield)."""
    return shield.ShieldSpec.of_flags(ns.shield, ns)


def parser() -> argparse.ArgumentParser:
    p = config.Parser(prog="eval.py", description="Evaluate a trained jaxnav agent, or a baseline "
                                "controller, on a map.")
    g_map = p.add_argument_group("map")
    g_ctl = p.add_argument_group("controller")
    g_ep = p.add_argument_group("episodes")
    g_fleet = p.add_argument_group("fleet")
    g_out = p.add_argument_group("outputs")
    g_map.add_argument("--map", default=None, help="map: a name in maps/ or a path (default: the training map, "
                                                "when there was one)")
    g_ctl.add_argument("--checkpoint", default=None, help="checkpoint file or run folder (default: latest under runs/)")
    g_ctl.add_argument("--controller", default="policy", choices=fleet_eval.NAMES,
                   help="policy: the checkpoint's; follow: full speed along the observed goal vector; replan: "
                        "shortest path on the current occupancy, replanned every step; prioritized (fleets): "
                        "foreseeing replanning robot by robot in a fixed order; mppi: sampling model-predictive "
                        "control as Nav2's MPPI controller, under the robot's kinematics (default: %(default)s)")
    g_fleet.add_argument("--agents", type=int, default=None, help="robots per fleet, each the others' moving obstacle "
                   "(default: the checkpoint's, 1 without one); --episodes then counts robots")
    g_fleet.add_argument("--fleet", default=None, choices=("episodic", "lifelong"), help="with --agents > 1 (default: the "
                   "checkpoint's, episodic without one)")
    g_fleet.add_argument("--horizon", type=int, default=None, help="--fleet lifelong: steps of each fleet (default: the "
                   "checkpoint's, 2000 without one)")
    g_ep.add_argument("--guidance", default=None, choices=("euclidean", "geodesic"),
                   help="goal guidance (default: the checkpoint's, geodesic without one)")
    g_ep.add_argument("--guidance-descent", default=None, choices=("central", "upwind"),
                   help="geodesic guidance: how the distance field is differenced for its direction (default: the "
                        "checkpoint's, central without one; see train.py --help)")
    add_spec_flags(p.add_argument_group("discs"), disc_spec.PREFIX, DISC_FIELDS, Discs)
    g_robot = p.add_argument_group("robot")
    add_spec_flags(g_robot, robots.PREFIX, ROBOT_FIELDS, robots.Robot)
    g_robot.add_argument("--robot-control-period", type=float, default=None, metavar="SECONDS",
                         help="seconds one step stands for on the real robot: the JSON and the table give episode "
                              "times in seconds too (steps_s; a fleet's makespan_s, sum_of_costs_s) (default: the "
                              "checkpoint's, 0: steps only)")
    add_mppi_flags(g_ctl)
    g_ctl.add_argument("--shield", action="store_true", help="check every action over a short horizon against the "
                       "walls and the discs' courses and, if it would collide, take the nearest safe one of a fixed "
                       "set (braking last); the table's `shield` is the share of steps it intervened")
    shield.ShieldSpec.add_flags(g_ctl)
    g_ctl.add_argument("--replan-window", type=int, default=0, help="replan on the (2R+1)^2 cells around the agent, "
                   "leaving them at the static distance; 0 = the whole map (default: %(default)s)")
    g_ctl.add_argument("--replan-horizon", type=int, default=0, help="the replanner plans in time: it avoids the "
                   "cells an obstacle's straight-line course over the next H steps covers while the agent could be "
                   "there (default: %(default)s, the obstacles' cells now)")
    g_ep.add_argument("--episodes", type=int, default=1000, help="greedy episodes from random valid start/goal pairs "
                                                              "(default: %(default)s)")
    g_ep.add_argument("--max-steps", type=int, default=500, help="episode time limit (default: %(default)s)")
    g_ep.add_argument("--seed", type=int, default=0, help="seed of the start/goal and obstacle draws (default: %(default)s)")
    g_ep.add_argument("--scenarios", default=None,
                      help="a Moving AI .scen file or a CSV of cell pairs (overrides --episodes)")
    g_out.add_argument("--paths", type=int, default=12, help="paths drawn in the picture (default: %(default)s)")
    g_out.add_argument("--gif", default=None, metavar="FILE", help=f"also write an animated GIF of the first episodes "
                                                               f"(their first {GIF_STEPS} steps)")
    g_out.add_argument("--gif-episodes", type=int, default=3, help="episodes in the GIF (default: %(default)s)")
    g_map.add_argument("--unknown-free", action="store_true", help="ROS map_server maps: unknown cells are free")
    g_map.add_argument("--resolution", type=float, default=None, metavar="SIZE",
                       help="resample the --map to coarser cells of this size, a whole multiple of its own: metres on "
                            "a ROS .yaml, the file's cells (pixels) otherwise (default: the checkpoint's, the map's "
                            "own cells without one)")
    g_ep.add_argument("--min-clearance", type=float, default=None, help="wall clearance of the start and goal cells drawn, "
                   "in cells (default: the checkpoint's, 3 without one)")
    g_ep.add_argument("--min-goal-dist", type=float, default=None, help="start-goal distance of the pairs drawn, in cells "
                   "(default: the checkpoint's, 10 without one)")
    g_out.add_argument("--out", default=None, help="output folder (default: <run folder>/eval, or runs/eval)")
    return p


def latest_run(root: str = "runs") -> str:
    found = sorted(glob.glob(os.path.join(root, "*", checkpoint.FILENAME)), key=os.path.getmtime)
    if not found:
        raise checkpoint.CheckpointError(f"no checkpoint under {root}/: train first or pass --checkpoint")
    return found[-1]


def table(ev: evaluate.Evaluation) -> str:
    """A text table: one row per seed (mean +- std over episodes), then mean +- std over seeds; on a ROS
    map the lengths in metres too."""
    twins = [f"{m}_m" for m in LENGTHS] + [f"{m}_s" for m in TIMES]
    metrics = METRICS + [m for m in twins if m in ev.per_seed[0]] + (["shield"] if "shield" in ev.per_seed[0] else [])
    learned = ev.controller.startswith("policy")
    head = f"{'seed' if learned else '':>6} " + " ".join(f"{m:>16}" for m in metrics)
    lines = [f"map {ev.map_name} ({ev.guidance} guidance), controller {ev.controller}: one decision for all "
             f"episodes takes {ev.decision_ms:.3g} ms", head]
    for s, res in enumerate(ev.per_seed):
        name = str(s) if learned else ev.controller
        lines.append(f"{name:>6} " + " ".join(f"{res[m]['mean']:>8.3f} ±{res[m]['std']:<6.3f}" for m in metrics))
    if len(ev.per_seed) > 1:
        means = {m: np.array([r[m]["mean"] for r in ev.per_seed]) for m in metrics}
        lines.append(f"{'all':>6} " + " ".join(f"{np.nanmean(v):>8.3f} ±{np.nanstd(v):<6.3f}" for v in means.values()))
    return "\n".join(lines)


def check(ns: argparse.Namespace) -> None:
    for flag, (lo, hi) in EVAL_RANGES.items():  # past these an evaluation runs out of memory or means nothing
        v = getattr(ns, flag)
        if not lo <= v <= hi:
            raise ValueError(f"--{flag.replace('_', '-')} must be in [{lo}, {hi}], got {v}")
    for flag in ("min_clearance", "min_goal_dist"):  # the training run's start/goal rules, bounded alike
        v, (lo, hi) = getattr(ns, flag), config.RANGES[flag]
        if v is not None and not lo <= v <= hi:
            raise ValueError(f"--{flag.replace('_', '-')} must be in [{config.number(lo)}, {config.number(hi)}] cells, "
                             f"got {v}")
    for flag, (lo, hi) in FLEET_RANGES.items():
        v = getattr(ns, flag)
        if v is not None and not lo <= v <= hi:
            raise ValueError(f"--{flag} must be in [{lo}, {hi}], got {v}")
    if ns.resolution is not None and not 0 <= ns.resolution <= 1000:
        raise ValueError(f"--resolution must be in [0, 1000] (0: the map's own cells), got {ns.resolution}")
    if ns.robot_control_period is not None and not 0 <= ns.robot_control_period <= 3600:
        raise ValueError(f"--robot-control-period must be in [0, 3600] seconds, got {ns.robot_control_period}")
    if not 0 <= ns.replan_window <= MAX_WINDOW:
        raise ValueError(f"--replan-window must be in [0, {MAX_WINDOW}] (0: the whole map), got {ns.replan_window}")
    if not 0 <= ns.replan_horizon <= 64:
        raise ValueError(f"--replan-horizon must be in [0, 64], got {ns.replan_horizon}")
    if ns.gif is not None and not ns.gif.lower().endswith(".gif"):
        raise ValueError(f"--gif {ns.gif}: the file name must end in .gif")
    if ns.gif is not None and not os.path.isdir(os.path.dirname(os.path.abspath(ns.gif))):
        raise ValueError(f"--gif {ns.gif}: its folder does not exist")
    if ns.out is not None and os.path.exists(ns.out) and not os.path.isdir(ns.out):
        raise ValueError(f"--out {ns.out}: exists and is not a folder")


def find_checkpoint(ns: argparse.Namespace) -> tuple[str | None, checkpoint.Loaded | None]:
    """The checkpoint named or the latest run's; a baseline runs without one when there is none."""
    if ns.checkpoint is None and ns.controller != "policy" and not glob.glob(os.path.join("runs", "*", checkpoint.FILENAME)):
        return None, None
    path = ns.checkpoint or latest_run()
    return path, checkpoint.load(path)


def setup(ns: argparse.Namespace) -> Setup:
    """The evaluation's `Setup` (ValueError, MapError and the like naming a flag that cannot work)."""
    check(ns)
    path, loaded = find_checkpoint(ns)
    if loaded is not None and ns.map is None and len(loaded.bank) > 1:
        raise ValueError(f"--map: the checkpoint was trained on a bank of {len(loaded.bank)} maps; name the map")
    if loaded is None and ns.map is None:
        raise ValueError("--map: name the map (there is no checkpoint to take it from)")
    map_name = ns.map or loaded.map_name
    cfg = loaded.config if loaded is not None else TrainConfig()
    resolution = ns.resolution if ns.resolution is not None else cfg.resolution if ns.map else 0.0
    blocked = read_blocked(resolve_map_path(map_name), ns.unknown_free, resolution) if ns.map else loaded.blocked
    pairs = scenarios.load(ns.scenarios, blocked) if ns.scenarios else None
    changes = {name: getattr(ns, disc_spec.PREFIX + name) for name in DISC_FIELDS}
    asked = {name: getattr(ns, robots.PREFIX + name) for name in ROBOT_FIELDS}
    robot = dataclasses.replace(cfg.robot, **{name: v for name, v in asked.items() if v is not None})
    if loaded is not None and ns.controller == "policy":
        for name in TRAINED_AS:
            if getattr(robot, name) != getattr(cfg.robot, name):
                raise ValueError(f"{robots.flag(name)}: the checkpoint's policy was trained with "
                                 f"{robots.flag(name)[2:]} {getattr(cfg.robot, name)}; it cannot drive another")
    robot.strict(ns.min_clearance if ns.min_clearance is not None else cfg.min_clearance)
    # DiscError names a setting out of range
    scene = evaluate.Scene.of(cfg, guidance=ns.guidance, descent=ns.guidance_descent, **changes)
    scene = dataclasses.replace(scene, robot=robot)
    asked = {k: v for k, v in changes.items() if v is not None and k != "count"}
    Discs(count=scene.discs.count, **asked).strict()  # a setting asked of no disc
    guard, spec = guard_of(ns), mppi_spec(ns)
    stem = (os.path.splitext(os.path.basename(map_name))[0] + ("" if ns.controller == "policy" else f"-{ns.controller}")
            + ("-shield" if guard is not None else ""))
    run_dir = None if path is None else path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
    ros = ns.map is not None and map_name.lower().endswith(ROS_SUFFIXES)  # a ROS map named here: metres too
    frame = rosmap.read_ros(resolve_map_path(map_name), ns.unknown_free, resolution)[1] if ros else None
    return Setup(path, loaded, cfg, map_name, blocked, pairs, len(pairs) if pairs is not None else ns.episodes, robot,
                 scene, ns.out or os.path.join(run_dir or "runs", "eval"), stem, frame, resolution, spec, guard)


def single_main(ns: argparse.Namespace, s: Setup) -> int:
    """eval.py for one agent an episode: the table, the JSON, the paths' picture and the animation (on a
    ROS map's frame, the lengths and the first paths in metres too)."""
    n, scene, frame = s.episodes, s.scene, s.frame
    ev = evaluate.on_map(s.loaded, s.map_name, n, ns.max_steps, ns.seed, pairs=s.pairs, blocked=s.blocked,
                         n_pictures=ns.paths, controller=ns.controller, scene=scene, window=ns.replan_window,
                         horizon=ns.replan_horizon,
                         start_rules={"min_clearance": ns.min_clearance, "min_goal_dist": ns.min_goal_dist},
                         spec=s.spec, guard=s.guard)
    result = {"map": s.map_name, "checkpoint": s.path, "controller": ev.controller, "guidance": scene.guidance,
              "guidance_descent": scene.descent,
              **{disc_spec.PREFIX + name: getattr(scene.discs, name) for name in DISC_FIELDS},
              **{robots.PREFIX + name: getattr(scene.robot, name) for name in ROBOT_FIELDS},
              "replan_window": ns.replan_window, "replan_horizon": ns.replan_horizon, "episodes": n,
              "max_steps": ns.max_steps, "seed": ns.seed, "scenarios": ns.scenarios,
              "decision_ms": ev.decision_ms, "per_seed": ev.per_seed}
    period = period_of(ns, s.cfg)
    if frame is not None or period:
        ev = dataclasses.replace(ev, per_seed=[in_units(r, frame.resolution if frame else 0.0, period)
                                               for r in ev.per_seed])
        result["per_seed"] = ev.per_seed
    if frame is not None:
        result["frame"] = {"resolution": frame.resolution, "origin": list(frame.origin)}
        result["paths_m"] = paths_in_metres(ev.recorded[0], frame, min(n, max(ns.paths, 1)))
    animation = None
    if ns.gif:
        frames = evaluate.episode_frames(ev, ev.recorded[0], ns.gif_episodes, scene.discs.radius, GIF_STEPS)
        animation = plot.gif_bytes(frames)
    print(table(ev), flush=True)  # before any file: a failed write loses no result
    if frame is not None:
        print(f"in metres: {rosmap.frame_line(resolve_map_path(s.map_name), s.resolution)}; the JSON holds the "
              f"*_m metrics and the paths of the first {len(result['paths_m'])} episodes (paths_m)", flush=True)
    save(s.out, s.stem, result, ev.pictures, ns.gif, animation)
    return 0


def main(argv: list[str] | None = None) -> int:
    ns = parser().parse_args(argv)
    try:
        compiler.use_cache()
        s = setup(ns)
        agents = ns.agents if ns.agents is not None else s.cfg.agents
        if agents > 1 or ns.controller == "prioritized":
            fleet_cfg = fleet_config(ns, s.cfg, agents, s.robot, s.loaded)
            check_outputs(s.out, ns.gif)
            return fleet_main(ns, s, fleet_cfg)
        if ns.fleet is not None or ns.horizon is not None:
            raise ValueError(f"--{'fleet' if ns.fleet is not None else 'horizon'}: only with --agents > 1")
        check_outputs(s.out, ns.gif)
        return single_main(ns, s)
    except (MapError, scenarios.ScenarioError, checkpoint.CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
