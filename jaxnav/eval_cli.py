"""eval.py's logic: find the checkpoint, evaluate a controller on a map, print a table, write JSON and pictures."""
from __future__ import annotations

import argparse
import glob
import io
import json
import math
import os
import sys

import numpy as np

from jaxnav import checkpoint, compiler, controllers, env, evaluate, plot, scenarios
from jaxnav.config import TrainConfig
from jaxnav import rosmap
from jaxnav.maps import ROS_SUFFIXES, MapError, read_blocked, resolve_map_path

METRICS = ["success", "collision", "timeout", "contact", "length_ratio", "min_clearance", "smoothness", "steps"]
GIF_STEPS = 200  # the animation shows at most this many steps


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eval.py", description="Evaluate a trained jaxnav agent, or a baseline "
                                "controller, on a map.")
    p.add_argument("--map", default=None, help="map: a name in maps/ or a path (default: the training map, "
                                                "when there was one)")
    p.add_argument("--checkpoint", default=None, help="checkpoint file or run folder (default: latest under runs/)")
    p.add_argument("--controller", default="policy", choices=controllers.NAMES,
                   help="policy: the checkpoint's; follow: full speed along the observed goal vector; replan: "
                        "shortest path on the current occupancy, replanned every step (default: %(default)s)")
    p.add_argument("--guidance", default=None, choices=("euclidean", "geodesic"),
                   help="goal guidance (default: the checkpoint's, euclidean without one)")
    p.add_argument("--obstacles", type=int, default=None, help="moving obstacles per episode (default: the "
                                                               "checkpoint's, 0 without one)")
    p.add_argument("--obstacle-radius", type=float, default=None, help="(default: the checkpoint's, 1 without one)")
    p.add_argument("--obstacle-speed", type=float, default=None, help="maximum obstacle speed, cells per step "
                                                                      "(default: the checkpoint's, 0.5 without one)")
    p.add_argument("--obstacle-turn", type=float, default=None, help="radians an obstacle may turn by before each "
                   "step, uniformly in [-this, this] (default: the checkpoint's, 0 without one: straight courses)")
    p.add_argument("--obstacle-tumble", type=float, default=None, help="chance per step that an obstacle takes a new "
                   "heading, uniform on the circle (default: the checkpoint's, 0 without one: never)")
    p.add_argument("--obstacle-stop", type=float, default=None, help="chance per step that a moving obstacle halts, "
                   "and that a halted one sets off on a fresh course (default: the checkpoint's, 0 without one: never)")
    p.add_argument("--replan-window", type=int, default=0, help="replan on the (2R+1)^2 cells around the agent, "
                   "leaving them at the static distance; 0 = the whole map (default: %(default)s)")
    p.add_argument("--replan-horizon", type=int, default=0, help="the replanner plans in time: it avoids the "
                   "cells an obstacle's straight-line course over the next H steps covers while the agent could be "
                   "there (default: %(default)s, the obstacles' cells now)")
    p.add_argument("--episodes", type=int, default=1000, help="greedy episodes from random valid start/goal pairs "
                                                              "(default: %(default)s)")
    p.add_argument("--max-steps", type=int, default=500, help="episode time limit (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start/goal and obstacle draws (default: %(default)s)")
    p.add_argument("--scenarios", default=None, help="a Moving AI .scen file or a CSV of cell pairs (overrides --episodes)")
    p.add_argument("--paths", type=int, default=12, help="paths drawn in the picture (default: %(default)s)")
    p.add_argument("--gif", default=None, metavar="FILE", help=f"also write an animated GIF of the first episodes "
                                                               f"(their first {GIF_STEPS} steps)")
    p.add_argument("--gif-episodes", type=int, default=3, help="episodes in the GIF (default: %(default)s)")
    p.add_argument("--unknown-free", action="store_true", help="ROS map_server maps: unknown cells are free")
    p.add_argument("--out", default=None, help="output folder (default: <run folder>/eval, or runs/eval)")
    return p


def latest_run(root: str = "runs") -> str:
    found = sorted(glob.glob(os.path.join(root, "*", checkpoint.FILENAME)), key=os.path.getmtime)
    if not found:
        raise checkpoint.CheckpointError(f"no checkpoint under {root}/: train first or pass --checkpoint")
    return found[-1]


def table(ev: evaluate.Evaluation) -> str:
    """A text table: one row per seed (mean +- std over episodes), then mean +- std over seeds."""
    head = f"{'seed' if ev.controller == 'policy' else '':>6} " + " ".join(f"{m:>16}" for m in METRICS)
    lines = [f"map {ev.map_name} ({ev.guidance} guidance), controller {ev.controller}: one decision for all "
             f"episodes takes {ev.decision_ms:.3g} ms", head]
    for s, res in enumerate(ev.per_seed):
        name = str(s) if ev.controller == "policy" else ev.controller
        lines.append(f"{name:>6} " + " ".join(f"{res[m]['mean']:>8.3f} ±{res[m]['std']:<6.3f}" for m in METRICS))
    if len(ev.per_seed) > 1:
        means = {m: np.array([r[m]["mean"] for r in ev.per_seed]) for m in METRICS}
        lines.append(f"{'all':>6} " + " ".join(f"{np.nanmean(v):>8.3f} ±{np.nanstd(v):<6.3f}" for v in means.values()))
    return "\n".join(lines)


def check(ns: argparse.Namespace) -> None:
    for flag in ("episodes", "max_steps", "paths", "gif_episodes"):
        v = getattr(ns, flag)
        if v <= 0 and not (flag == "paths" and v == 0):
            raise ValueError(f"--{flag.replace('_', '-')} must be a positive integer, got {v}")
    if ns.obstacles is not None and not 0 <= ns.obstacles <= 256:
        raise ValueError(f"--obstacles must be in [0, 256], got {ns.obstacles}")
    if ns.obstacle_radius is not None and not 0 < ns.obstacle_radius <= 8:
        raise ValueError(f"--obstacle-radius must be in (0, 8], got {ns.obstacle_radius}")
    if ns.obstacle_speed is not None and not 0 <= ns.obstacle_speed <= 4:
        raise ValueError(f"--obstacle-speed must be in [0, 4], got {ns.obstacle_speed}")
    if ns.obstacle_turn is not None and not 0 <= ns.obstacle_turn <= math.pi:
        raise ValueError(f"--obstacle-turn must be in [0, pi] radians per step, got {ns.obstacle_turn}")
    if ns.obstacle_tumble is not None and not 0 <= ns.obstacle_tumble <= 1:
        raise ValueError(f"--obstacle-tumble must be a probability per step in [0, 1], got {ns.obstacle_tumble}")
    if ns.obstacle_stop is not None and not 0 <= ns.obstacle_stop <= 1:
        raise ValueError(f"--obstacle-stop must be a probability per step in [0, 1], got {ns.obstacle_stop}")
    if ns.replan_window < 0:
        raise ValueError(f"--replan-window must be >= 0, got {ns.replan_window}")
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


def frames(ev: evaluate.Evaluation, recorded, episodes: int, radius: float, limit: int) -> list:
    """Animation frames of the first episodes of one recorded row (at most `limit` steps)."""
    ep, paths, centres = recorded
    e = min(episodes, paths.shape[1])
    outcome = ["success" if ep.success[k] else "collision" if ep.collided[k] else "timeout" for k in range(e)]
    blocked = ev.blocked
    scale = max(2, min(5, 300 // max(blocked.shape)))
    lengths = np.minimum(np.asarray(ep.length[:e]), limit)
    return plot.animation_frames(blocked, paths[:, :e], centres[:, :e], lengths, np.asarray(ev.starts.goal)[:e],
                                 outcome, radius, scale=scale, titles=[ev.controller] * e)


def main(argv: list[str] | None = None) -> int:
    ns = parser().parse_args(argv)
    try:
        compiler.use_cache()
        check(ns)
        path, loaded = find_checkpoint(ns)
        if loaded is not None and ns.map is None and len(loaded.bank) > 1:
            raise ValueError(f"--map: the checkpoint was trained on a bank of {len(loaded.bank)} maps; name the map")
        if loaded is None and ns.map is None:
            raise ValueError("--map: name the map (there is no checkpoint to take it from)")
        map_name = ns.map or loaded.map_name
        blocked = read_blocked(resolve_map_path(map_name), ns.unknown_free) if ns.map else loaded.blocked
        pairs = scenarios.load(ns.scenarios, blocked) if ns.scenarios else None
        n = len(pairs) if pairs is not None else ns.episodes
        cfg = loaded.config if loaded is not None else TrainConfig()
        scene = evaluate.Scene.of(cfg, guidance=ns.guidance, obstacles=ns.obstacles,
                                  obstacle_radius=ns.obstacle_radius, obstacle_speed=ns.obstacle_speed,
                                  **{k: getattr(ns, k) for k in env.COURSES})
        for flag in env.COURSES:
            if getattr(ns, flag) and not scene.obstacles:
                raise ValueError(f"--{flag.replace('_', '-')} changes the moving obstacles' courses: there are none "
                                 "(add --obstacles)")
        ev = evaluate.evaluate(loaded, map_name, n, ns.max_steps, ns.seed, pairs=pairs, blocked=blocked,
                               n_pictures=ns.paths, controller=ns.controller, scene=scene, window=ns.replan_window,
                               horizon=ns.replan_horizon)
        stem = os.path.splitext(os.path.basename(map_name))[0] + ("" if ns.controller == "policy" else f"-{ns.controller}")
        run_dir = None if path is None else path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
        out = ns.out or os.path.join(run_dir or "runs", "eval")
        os.makedirs(out, exist_ok=True)
        result = {"map": map_name, "checkpoint": path, "controller": ns.controller, "guidance": scene.guidance,
                  "obstacles": scene.obstacles, "obstacle_radius": scene.obstacle_radius,
                  "obstacle_speed": scene.obstacle_speed, **{k: getattr(scene, k) for k in env.COURSES},
                  "replan_window": ns.replan_window, "replan_horizon": ns.replan_horizon, "episodes": n,
                  "max_steps": ns.max_steps, "seed": ns.seed, "scenarios": ns.scenarios,
                  "decision_ms": ev.decision_ms, "per_seed": ev.per_seed}
        world = None
        if map_name.lower().endswith(ROS_SUFFIXES):  # a ROS map: the first episode's path in metres too
            frame = rosmap.read_ros(resolve_map_path(map_name), ns.unknown_free)[1]
            ep, paths, _ = ev.recorded[0]
            world = frame.to_world(paths[: int(ep.length[0]) + 1, 0])
            result["frame"] = {"resolution": frame.resolution, "origin": list(frame.origin)}
            result["path_m"] = np.round(world, 3).tolist()
        buf = io.BytesIO()
        plot.side_by_side(ev.pictures).save(buf, format="PNG")
        animation = None
        if ns.gif:
            animation = plot.gif_bytes(frames(ev, ev.recorded[0], ns.gif_episodes, scene.obstacle_radius, GIF_STEPS))
        checkpoint.atomic_write(os.path.join(out, f"{stem}.json"), json.dumps(evaluate.jsonable(result), indent=1).encode())
        checkpoint.atomic_write(os.path.join(out, f"{stem}.png"), buf.getvalue())
        if animation is not None:
            checkpoint.atomic_write(ns.gif, animation)
    except (MapError, scenarios.ScenarioError, checkpoint.CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table(ev))
    if world is not None:
        print(f"episode 0 in metres ({rosmap.frame_line(resolve_map_path(map_name))}): "
              + " -> ".join(f"({x:.2f}, {y:.2f})" for x, y in world))
    print(f"wrote {os.path.join(out, stem + '.json')} and {os.path.join(out, stem + '.png')}"
          + (f" and {ns.gif}" if ns.gif else ""))
    return 0
