"""Which of the robot study's episodes a robot can finish without ever passing close to a disc's spot.

A disc's centre stays on the cells `obstacles.centre_grid` allows: those 1.71 from every wall for radius 1.
In a map whose corridors are narrower than 2 x 1.71, each disc is held for the whole episode in the few
cells of one bend or junction (its spot: the 4-connected component of allowed cells it starts in). Holding
every spot fixed, an episode is reachable when its start and goal cells are joined by cells the body fits
in (`robot.fits`) whose square keeps the hit radius from every spot's squares. A controller reaches those
goals without squeezing past a disc; any other goal needs a disc to be elsewhere in its spot when the robot
passes. The share of reachable episodes is the yardstick for success where discs are penned.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

from jaxnav.env import nav, obstacles
from jaxnav.env.robot import fits
from jaxnav.evaluation import evaluate
from jaxnav.maps.errors import MapError
from jaxnav.maps.families import FAMILIES
from jaxnav.maps.files import read_blocked
from jaxnav.maps.grid import components, wall_distance
from jaxnav.studies.robot import start_clearance
from jaxnav.train import checkpoint


def spots(labels: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """bool[H, W]: the cells of the components that hold a disc centre (`centres` [K, 2]), where `labels`
    (`grid.components` of the cells a disc centre may not take) numbers the allowed components."""
    cells = np.floor(np.asarray(centres)).astype(int)
    held = {labels[i, j] for i, j in cells if labels[i, j] >= 0}
    return np.isin(labels, list(held)) & (labels >= 0)


def clear_of(spot: np.ndarray, reach: float) -> np.ndarray:
    """bool[H, W]: the cells every point of which is farther than `reach` from every point of the spot's
    cells (the distance between two unit squares: per axis max(|offset| - 1, 0))."""
    h, w = spot.shape
    if not spot.any():
        return np.ones((h, w), bool)
    ii, jj = np.mgrid[0:h, 0:w]
    si, sj = np.nonzero(spot)
    di = np.maximum(np.abs(ii[..., None] - si) - 1, 0)
    dj = np.maximum(np.abs(jj[..., None] - sj) - 1, 0)
    return np.min(di * di + dj * dj, axis=-1) > reach * reach


def reachable(free: np.ndarray, start: np.ndarray, goal: np.ndarray) -> bool:
    """Whether the cells of `start` and `goal` (points) are 4-connected through `free` (bool[H, W])."""
    labels = components(~free)
    (a, b), (c, d) = np.floor(start).astype(int), np.floor(goal).astype(int)
    return bool(labels[a, b] >= 0 and labels[a, b] == labels[c, d])


def on_map(loaded: checkpoint.Loaded, path: str, episodes: int, discs: int, seed: int,
           clearance: float) -> tuple[float, float]:
    """The share of the robot study's episodes on `path` with `discs` discs that are reachable (the same
    episodes every controller of the study meets: `evaluate.episodes_for`), and the mean cells a disc's
    spot holds (a few where discs are penned; where they roam, spots join and the share means nothing)."""
    cfg = dataclasses.replace(loaded.config, min_clearance=clearance)
    scene = evaluate.Scene.of(loaded.config, count=discs)
    blocked = read_blocked(path)
    _, params, starts = evaluate.episodes_for(cfg, scene, path, blocked, episodes, cfg.max_steps, seed)
    dist = wall_distance(blocked)
    labels = components(~obstacles.centre_grid(dist, scene.discs.radius))  # once a map: the same every episode
    body = fits(dist, scene.robot.radius)
    reach = float(nav.hit_radius(params))
    pos, goal, centres = (np.asarray(x) for x in (starts.pos, starts.goal, starts.obstacles.pos))
    held = [spots(labels, c) for c in centres]
    ok = [reachable(body & clear_of(h, reach), a, b) for h, a, b in zip(held, pos, goal)]
    return float(np.mean(ok)), float(np.mean([h.sum() for h in held])) / max(discs, 1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.reachable", description=__doc__.split("\n")[0])
    p.add_argument("run", help="the robot's run folder (its robot, discs and start rules)")
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--discs", default="8,24", help="disc counts, comma-separated (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="the study's episode draw (default: %(default)s)")
    p.add_argument("--maps", default=",".join(FAMILIES), help="family maps, comma-separated (default: all)")
    ns = p.parse_args(argv)
    maps = ns.maps.split(",")
    if ns.episodes < 1:
        print(f"error: --episodes must be >= 1, got {ns.episodes}", file=sys.stderr)
        return 2
    try:
        counts = [int(k) for k in ns.discs.split(",")]
    except ValueError:
        print(f"error: --discs must be comma-separated integers, got {ns.discs!r}", file=sys.stderr)
        return 2
    unknown = [name for name in maps if name not in FAMILIES]
    if unknown:
        print(f"error: --maps: {unknown[0]!r} is not one of {', '.join(FAMILIES)}", file=sys.stderr)
        return 2
    try:
        loaded = checkpoint.load(ns.run)
    except checkpoint.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    clearance = start_clearance(loaded.config)
    for name in maps:
        for k in counts:
            try:
                share, size = on_map(loaded, os.path.join("maps", "families", name), ns.episodes, k, ns.seed,
                                     clearance)
            except (MapError, ValueError) as e:
                print(f"{name}: skipped ({e})")
                break
            print(f"{name} {k:2d} discs  reachable around the discs' spots {share:6.1%}  (cells a spot holds: "
                  f"{size:.0f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
