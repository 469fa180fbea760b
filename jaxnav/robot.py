"""The robot of an episode, as one spec: its body, its drive and its sensor.

The defaults are the paper's agent: a point (radius 0) that moves holonomically up to `max_speed` cells
per step on each axis and sees the 11x11 occupancy patch around it, one cell per sample. The training
config (`TrainConfig.robot`), the environment (`nav.make_params(..., robot=)`), evaluation and both CLIs
take this one dataclass and check it here; `FLAGS` names the flag of each field.
"""
from __future__ import annotations

import dataclasses
import math

DRIVES = ("holonomic", "diff")
SENSORS = ("patch", "lidar")
START_JITTER = 0.45 * math.sqrt(2.0)  # how far a start or goal lies from its cell's centre at most (the reset's draw)


class RobotError(ValueError):
    """A robot setting that cannot work; the message names the flag."""


FLAGS = {"radius": "--robot-radius", "drive": "--drive", "max_speed": "--max-speed", "max_turn": "--max-turn",
         "reverse": "--reverse", "accel": "--max-accel", "turn_accel": "--max-turn-accel", "sensor": "--sensor",
         "beams": "--beams", "lidar_range": "--lidar-range", "patch_spacing": "--patch-spacing"}
FIELDS = {name: flag[2:].replace("-", "_") for name, flag in FLAGS.items()}  # TrainConfig's field for each


@dataclasses.dataclass(frozen=True)
class Robot:
    """A disc-shaped robot (radius 0: the paper's point) with a drive and a sensor."""

    radius: float = 0.0  # cells; it collides with a wall when its disc touches a blocked cell
    drive: str = "holonomic"  # holonomic: action = velocity on each axis; diff: (linear, angular) velocity
    max_speed: float = 1.0  # cells per step (holonomic: on each axis; diff: along the heading)
    max_turn: float = math.pi / 4  # radians per step at |angular action| = 1 (diff drive)
    reverse: bool = False  # diff drive: linear velocity in [-max_speed, max_speed], else [0, max_speed]
    accel: float = 0.0  # diff drive: largest change of linear velocity per step (0: none)
    turn_accel: float = 0.0  # diff drive: largest change of angular velocity per step (0: none)
    sensor: str = "patch"  # patch: the occupancy around it; lidar: `beams` ranges over 360 degrees
    beams: int = 64  # lidar beams, evenly spaced, the first along the heading
    lidar_range: float = 8.0  # cells a beam reaches
    patch_spacing: float = 1.0  # cells between the patch's samples

    def checked(self) -> Robot:
        """This spec, or RobotError naming the first flag out of range."""
        rules = [("radius", 0 <= self.radius <= 2, "in [0, 2] cells"),
                 ("drive", self.drive in DRIVES, f"one of {', '.join(DRIVES)}"),
                 ("max_speed", 0 < self.max_speed <= 1, "in (0, 1] cells per step"),
                 ("max_turn", 0 < self.max_turn <= math.pi / 2, "in (0, pi/2] radians per step"),
                 ("accel", 0 <= self.accel <= 2, "in [0, 2] cells per step per step (0: no limit)"),
                 ("turn_accel", 0 <= self.turn_accel <= math.pi, "in [0, pi] radians per step per step (0: no limit)"),
                 ("sensor", self.sensor in SENSORS, f"one of {', '.join(SENSORS)}"),
                 ("beams", 4 <= self.beams <= 1024, "in [4, 1024]"),
                 ("lidar_range", 1 <= self.lidar_range <= 32, "in [1, 32] cells"),
                 ("patch_spacing", 0.25 <= self.patch_spacing <= 4, "in [0.25, 4] cells")]
        for name, ok, want in rules:
            if not ok:
                raise RobotError(f"{FLAGS[name]} must be {want}, got {getattr(self, name)}")
        return self

    def strict(self, min_clearance: float) -> Robot:
        """`checked`, refusing settings that would change nothing, and a body that a start or goal drawn
        with `min_clearance` might not fit."""
        if self.drive != "diff":
            for name in ("reverse", "accel", "turn_accel"):
                if getattr(self, name) != getattr(Robot, name):
                    raise RobotError(f"{FLAGS[name]} sets the differential drive: add --drive diff")
            if self.max_turn != Robot.max_turn:
                raise RobotError(f"{FLAGS['max_turn']} sets the differential drive: add --drive diff")
        if self.sensor != "lidar":
            for name in ("beams", "lidar_range"):
                if getattr(self, name) != getattr(Robot, name):
                    raise RobotError(f"{FLAGS[name]} sets the lidar: add --sensor lidar")
        elif self.patch_spacing != Robot.patch_spacing:
            raise RobotError(f"{FLAGS['patch_spacing']} sets the patch: it means nothing with --sensor lidar")
        self.checked()
        if self.radius and self.radius + START_JITTER > min_clearance:  # a point fits anywhere in a free cell
            need = self.radius + START_JITTER
            raise RobotError(f"{FLAGS['radius']} {self.radius:g} needs --min-clearance >= {need:.2f} (a start or goal "
                             f"lies up to {START_JITTER:.2f} from its cell's centre), got {min_clearance:g}")
        return self


def fits(wall_dist, radius: float):
    """bool[H, W]: the cells whose centre the body can occupy without touching a wall (`wall_dist` >
    radius; every free cell for a point)."""
    return wall_dist > radius if radius else wall_dist > 0
