"""What both environment adapters share: params from a map file and its options, and an RGB frame of a state."""
from __future__ import annotations

import sys

import numpy as np

from jaxnav import plot
from jaxnav.env import nav, physics
from jaxnav.maps.files import resolve_map_path
from jaxnav.maps.grid import load_map, unique_cells

MAP_OPTIONS = ("unknown_free", "min_clearance", "min_goal_dist")  # how the map is read; the rest are the env's


def params_for(map: str = "train.png", **options) -> nav.EnvParams:
    """EnvParams for a map file (a name in maps/ or a path): `MAP_OPTIONS` go to `load_map`, the others to
    `nav.make_params` (guidance, discs, robot, max_steps, use_margin, ...); a robot's body sets which
    start and goal cells it fits in."""
    body = options["robot"].radius if "robot" in options else 0.0
    m = load_map(resolve_map_path(map), body=body, **{k: options.pop(k) for k in MAP_OPTIONS if k in options})
    if options.get("guidance") == "geodesic":  # one distance field per goal cell: tens of seconds on 2 cores
        goals = len(unique_cells(m.pairs[:, 2:]))
        print(f"jaxnav: computing the geodesic distance fields of {map} for its {goals:,} goal cells "
              "(once; pass params= to reuse them)", file=sys.stderr, flush=True)
    return nav.make_params(m, **options)


def one_map(params: nav.EnvParams) -> np.ndarray:
    """The blocked cells of the first map of `params` (the adapters' one map), bool[H, W]."""
    h, w = params.map.hw
    return np.asarray(params.map.occupancy)[physics.PAD:physics.PAD + h, physics.PAD:physics.PAD + w] > 0.5


def frame(blocked: np.ndarray, state: nav.EnvState, path: list, radius: float, title: str = "") -> np.ndarray:
    """An RGB picture of one environment, as eval.py draws its episodes: the map, the path so far, the agent,
    its goal and the moving discs. uint8[H', W', 3]."""
    scale = max(2, min(8, 400 // max(blocked.shape)))
    centres = np.asarray(state.obstacles.pos).reshape(-1, 2)
    inside = (centres >= 0).all(axis=1) & (centres[:, 0] < blocked.shape[0]) & (centres[:, 1] < blocked.shape[1])
    centres = centres[inside]  # discs an episode leaves out wait off the map
    pts = np.asarray(path if path else [state.pos], np.float32).reshape(-1, 2)
    label = title or f"step {int(state.time)}"
    img = plot.scene_panel(plot.map_image(blocked, scale), pts, centres, np.asarray(state.goal), radius, scale, label)
    return np.asarray(img.convert("RGB"))
