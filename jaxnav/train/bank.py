"""The training bank of a config: its maps, start/goal tables and environment params."""
from __future__ import annotations

import dataclasses
import glob

import numpy as np

from jaxnav.config import ConfigError, TrainConfig
from jaxnav.env import fleet, nav, obstacles
from jaxnav.maps import mapgen, rosmap
from jaxnav.maps.errors import MapError
from jaxnav.maps.files import ROS_SUFFIXES, resolve_map_path
from jaxnav.maps.grid import MapData, build_map, goal_pairs, load_map

STARTS_PER_GOAL = 256  # rows per goal cell in a geodesic start/goal table


def bank_for(cfg: TrainConfig, stored: list[tuple[str, np.ndarray]] | None = None) -> list[MapData]:
    """The training maps of a config: the --map files (globs expanded) then the --procedural ones; or the
    maps `stored` in a checkpoint. Raises MapError naming the file that cannot be used."""
    kw = dict(min_clearance=cfg.min_clearance, min_goal_dist=cfg.min_goal_dist, body=cfg.robot_radius)
    if stored is not None:
        return [build_map(b, name=n, **kw) for n, b in stored]
    maps = []
    for name in cfg.map_names:
        path = resolve_map_path(name)
        found = sorted(glob.glob(path)) if glob.has_magic(path) else [path]
        if not found:
            raise MapError(f"map {name}: the pattern matches no file")
        maps += [load_map(f, cfg.unknown_free, cfg.resolution, **kw) for f in found]
    for i in range(cfg.narrow_mazes):
        seed = cfg.procedural_seed + mapgen.NARROW_SEED + i
        maps.append(build_map(mapgen.narrow_maze_map(cfg.procedural_size, seed), name=f"narrow-maze-{seed}", **kw))
    for i in range(cfg.procedural_maps):
        kind, blocked = mapgen.procedural_map(cfg.procedural_size, cfg.procedural_seed + i)
        maps.append(build_map(blocked, name=f"procedural-{cfg.procedural_seed + i}-{kind}", **kw))
    for m in maps if cfg.disc_count else []:
        try:
            obstacles.check_room(m.wall_dist, cfg.disc_radius, m.name)
        except ValueError as e:
            raise MapError(str(e)) from None
    return maps


def ros_resolution(cfg: TrainConfig, flag: str) -> float:
    """The one resolution of the config's maps, all ROS maps (ConfigError naming `flag` or the map that
    cannot give one)."""
    if cfg.generated_maps or not cfg.map:
        raise ConfigError(f"{flag} needs ROS maps (--map office.yaml): generated maps have no resolution")
    resolutions = {}
    for name in cfg.map_names:
        path = resolve_map_path(name)
        if not path.lower().endswith(ROS_SUFFIXES):
            raise ConfigError(f"{flag} needs ROS maps (.yaml): {name} is not one")
        resolutions[name] = rosmap.read_ros(path, cfg.unknown_free, cfg.resolution)[1].resolution
    if len(set(resolutions.values())) > 1:
        listed = ", ".join(f"{n} {r:g} m" for n, r in resolutions.items())
        raise ConfigError(f"{flag}: the maps' resolutions differ ({listed})")
    return next(iter(resolutions.values()))


def in_cells(cfg: TrainConfig) -> TrainConfig:
    """The config with --robot-radius and --robot-max-speed set from their metre twins (--robot-radius-m,
    --robot-max-speed-m), its ROS maps' resolution and the control period; unchanged without the twins.
    ConfigError naming the flag, or the map that cannot give a resolution."""
    if cfg.robot_radius_m and cfg.robot_radius:
        raise ConfigError("--robot-radius-m sets --robot-radius from the maps' resolution: give one of them")
    if cfg.robot_max_speed_m and cfg.robot_max_speed != TrainConfig.robot_max_speed:
        raise ConfigError("--robot-max-speed-m sets --robot-max-speed from the maps' resolution: give one of them")
    if cfg.robot_max_speed_m and not cfg.robot_control_period:
        raise ConfigError("--robot-max-speed-m needs --robot-control-period S, the seconds one step stands for")
    if not (cfg.robot_radius_m or cfg.robot_max_speed_m):
        return cfg
    res = ros_resolution(cfg, "--robot-radius-m" if cfg.robot_radius_m else "--robot-max-speed-m")
    if cfg.robot_radius_m:
        cfg = dataclasses.replace(cfg, robot_radius=cfg.robot_radius_m / res)
    if cfg.robot_max_speed_m:
        cells = cfg.robot_max_speed_m * cfg.robot_control_period / res
        if cells > 1:
            raise ConfigError(f"--robot-max-speed-m {cfg.robot_max_speed_m:g} is {cells:.3g} cells a step at {res:g} m "
                              f"cells and --robot-control-period {cfg.robot_control_period:g}; at most 1: use a shorter "
                              f"period or coarser cells (--resolution)")
        cfg = dataclasses.replace(cfg, robot_max_speed=cells)
    return cfg


def tables_for(maps: list[MapData], cfg: TrainConfig, seed: int, n_goals: int) -> list[np.ndarray]:
    """Start/goal tables of equal length (so each map is drawn equally often): each map's own table
    under euclidean guidance, `n_goals` goal cells per map under geodesic guidance."""
    if cfg.guidance == "geodesic":
        tables = [goal_pairs(m, n_goals, STARTS_PER_GOAL, seed, cfg.min_goal_dist) for m in maps]
    else:
        kw = dict(min_clearance=cfg.min_clearance, min_goal_dist=cfg.min_goal_dist, body=cfg.robot_radius)
        tables = [m.pairs if seed == 0 else build_map(m.blocked, name=m.name, seed=seed, **kw).pairs for m in maps]
    n = min(len(t) for t in tables)
    return [t[:n] for t in tables]


def env_consts(cfg: TrainConfig) -> dict:
    """The environment constants a config sets (keywords of `nav.make_bank_params`)."""
    return dict(use_margin=0.0 if cfg.no_margin else 1.0, max_steps=cfg.max_steps, discs=cfg.discs,
                collision_penalty=cfg.collision_penalty, robot=cfg.robot, descent=cfg.guidance_descent)


def env_params_for(maps: list[MapData], cfg: TrainConfig, seed: int = 0,
                   n_goals: int | None = None) -> nav.EnvParams | fleet.FleetParams:
    """Training-environment params of a config: the bank, its tables (drawn with `seed`), the constants;
    for --agents > 1 the fleet's. Raises MapError naming a map without room for the config's moving
    obstacles or its fleet."""
    tables = tables_for(maps, cfg, seed, n_goals or cfg.goals_per_map)
    try:
        params = nav.make_bank_params(maps, tables, guidance=cfg.guidance, **env_consts(cfg))
        if cfg.agents == 1:
            return params
        return fleet.make_fleet_params(params, maps, cfg.agents, cfg.fleet, cfg.horizon)
    except ValueError as e:
        raise MapError(str(e)) from None


def eval_params_for(maps: list[MapData], cfg: TrainConfig) -> nav.EnvParams:
    """The params of the greedy evaluation after each chunk: the bank with start/goal tables of its own."""
    return env_params_for(maps, cfg, seed=1, n_goals=max(4, min(cfg.goals_per_map, -(-cfg.eval_episodes // len(maps)))))
