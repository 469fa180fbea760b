"""The robot of an episode, as one spec: its body, its drive and its sensor.

The defaults are the paper's agent: a point (radius 0) that moves holonomically up to `max_speed` cells
per step on each axis and sees the 11x11 occupancy patch around it, one cell per sample. `Robot` is the
robot's part of the environment's parameters (`EnvParams.robot`): `max_speed` and `max_turn` are traced
leaves, the rest static. The training config (`TrainConfig.robot_*`), evaluation and both CLIs use the
same names: field `max_speed` is `robot_max_speed` in the config and `--robot-max-speed` on the command
line (`flag`).
"""
from __future__ import annotations

import math

import jax
from flax import struct

PREFIX = "robot_"  # a field's name in the config; its flag is `flag(name)`
DRIVES = ("holonomic", "diff")
SENSORS = ("patch", "lidar")
MAX_RADIUS = 8  # cells: the body's test window (radius + sqrt 2 around it) stays inside the maps' padding
START_JITTER = 0.45 * math.sqrt(2.0)  # how far a start or goal lies from its cell's centre at most (the reset's draw)
DIFF_ONLY = ("max_turn", "reverse", "max_accel", "max_turn_accel")  # the fields that set the differential drive
LIDAR_ONLY = ("beams", "lidar_range")


class RobotError(ValueError):
    """A robot setting that cannot work; the message names the flag."""


def flag(name: str) -> str:
    """The command-line flag of a `Robot` field: --robot-max-speed for max_speed."""
    return "--" + (PREFIX + name).replace("_", "-")


@struct.dataclass
class Robot:
    """A disc-shaped robot (radius 0: the paper's point) with a drive and a sensor."""

    radius: float = struct.field(pytree_node=False, default=0.0)  # cells; it collides when its disc touches a blocked cell
    drive: str = struct.field(pytree_node=False, default="holonomic")  # holonomic: per-axis velocity; diff: (v, w)
    max_speed: float = 1.0  # cells per step (holonomic: on each axis; diff: along the heading)
    max_turn: float = math.pi / 4  # radians per step at |angular action| = 1 (diff drive)
    reverse: bool = struct.field(pytree_node=False, default=False)  # diff: linear velocity may be negative
    max_accel: float = struct.field(pytree_node=False, default=0.0)  # diff: largest speed change per step (0: none)
    max_turn_accel: float = struct.field(pytree_node=False, default=0.0)  # diff: largest turn-rate change per step
    sensor: str = struct.field(pytree_node=False, default="patch")  # patch: the occupancy around it; lidar: `beams` ranges
    beams: int = struct.field(pytree_node=False, default=64)  # lidar beams, evenly spaced, the first along the heading
    lidar_range: float = struct.field(pytree_node=False, default=8.0)  # cells a beam reaches
    patch_spacing: float = struct.field(pytree_node=False, default=1.0)  # cells between the patch's samples

    def checked(self) -> Robot:
        """This spec, or RobotError naming the first flag out of range."""
        rules = [("radius", 0 <= self.radius <= MAX_RADIUS, f"in [0, {MAX_RADIUS}] cells"),
                 ("drive", self.drive in DRIVES, f"one of {', '.join(DRIVES)}"),
                 ("max_speed", 0 < self.max_speed <= 1, "in (0, 1] cells per step"),
                 ("max_turn", 0 < self.max_turn <= math.pi / 2, "in (0, pi/2] radians per step"),
                 ("max_accel", 0 <= self.max_accel <= 2, "in [0, 2] cells per step per step (0: no limit)"),
                 ("max_turn_accel", 0 <= self.max_turn_accel <= math.pi,
                  "in [0, pi] radians per step per step (0: no limit)"),
                 ("sensor", self.sensor in SENSORS, f"one of {', '.join(SENSORS)}"),
                 ("beams", 4 <= self.beams <= 1024, "in [4, 1024]"),
                 ("lidar_range", 1 <= self.lidar_range <= 32, "in [1, 32] cells"),
                 ("patch_spacing", 0.25 <= self.patch_spacing <= 4, "in [0.25, 4] cells")]
        for name, ok, want in rules:
            if not ok:
                raise RobotError(f"{flag(name)} must be {want}, got {getattr(self, name)}")
        return self

    def strict(self, min_clearance: float) -> Robot:
        """`checked`, refusing settings that would change nothing, and a body that a start or goal drawn
        with `min_clearance` might not fit."""
        if self.drive != "diff":
            for name in DIFF_ONLY:
                if getattr(self, name) != getattr(Robot, name):
                    raise RobotError(f"{flag(name)} sets the differential drive: add {flag('drive')} diff")
        if self.sensor != "lidar":
            for name in LIDAR_ONLY:
                if getattr(self, name) != getattr(Robot, name):
                    raise RobotError(f"{flag(name)} sets the lidar: add {flag('sensor')} lidar")
        elif self.patch_spacing != Robot.patch_spacing:
            raise RobotError(f"{flag('patch_spacing')} sets the patch: it means nothing with {flag('sensor')} lidar")
        self.checked()
        if self.radius and self.radius + START_JITTER > min_clearance:  # a point fits anywhere in a free cell
            need = self.radius + START_JITTER
            raise RobotError(f"{flag('radius')} {self.radius:g} needs --min-clearance >= {need:.2f} (a start or goal "
                             f"lies up to {START_JITTER:.2f} from its cell's centre), got {min_clearance:g}")
        return self

    def on_host(self) -> Robot:
        """This spec with Python numbers for its traced leaves (as `EnvParams.robot` holds them: arrays)."""
        return jax.tree_util.tree_map(float, self)


def fits(wall_dist, radius: float):
    """bool[H, W]: the cells whose centre the body can occupy without touching a wall (`wall_dist` >
    radius; every free cell for a point)."""
    return wall_dist > radius if radius else wall_dist > 0
