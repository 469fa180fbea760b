"""The moving obstacles of an episode, as one spec: how many discs, how big and fast, and how they move.

`Discs` is the discs' part of the environment's parameters (`EnvParams.discs`): its count and the
fields that shape courses are static, its radius, speed and clearance traced leaves. The training config
(`TrainConfig.disc_*`), evaluation's scenes and both CLIs use the same names: field `radius` is
`disc_radius` in the config and `--disc-radius` on the command line (`flag`).
"""
from __future__ import annotations

import dataclasses
import math

import jax
from flax import struct

PREFIX = "disc_"  # a field's name in the config; its flag is `flag(name)`
MOTION = ("turn", "tumble", "stop")  # the fields that make courses random; all 0: straight, bouncing off walls
MAX_COUNT = 256


class DiscError(ValueError):
    """A disc setting that cannot work; the message names the flag."""


def flag(name: str) -> str:
    """The command-line flag of a `Discs` field: --disc-radius for radius."""
    return "--" + (PREFIX + name).replace("_", "-")


@struct.dataclass
class Discs:
    """Moving discs that bounce off the walls (count 0: the static map)."""

    count: int = struct.field(pytree_node=False, default=0)  # discs per environment
    min_count: int = struct.field(pytree_node=False, default=-1)  # fewest in an episode, drawn in [this, count] (-1: count)
    radius: float = 1.0  # cells
    speed: float = 0.5  # the largest speed, cells per step (each disc draws its own per episode)
    clearance: float = 4.0  # at reset their centres are this far from the start and the goal
    turn: float = struct.field(pytree_node=False, default=0.0)  # radians a disc may turn by per step, in [-this, this]
    tumble: float = struct.field(pytree_node=False, default=0.0)  # chance per step of a new heading from the whole circle
    stop: float = struct.field(pytree_node=False, default=0.0)  # chance per step a moving disc halts, a halted one goes

    def checked(self) -> Discs:
        """This spec, or DiscError naming the first flag out of range."""
        rules = [("count", 0 <= self.count <= MAX_COUNT, f"in [0, {MAX_COUNT}]"),
                 ("min_count", self.min_count == -1 or 0 <= self.min_count <= self.count,
                  f"-1 (always {flag('count')}) or in [0, {flag('count')} = {self.count}]"),
                 ("radius", 0 < self.radius <= 8, "in (0, 8] cells"),
                 ("speed", 0 <= self.speed <= 4, "in [0, 4] cells per step"),
                 ("clearance", 0 <= self.clearance <= 64, "in [0, 64] cells"),
                 ("turn", 0 <= self.turn <= math.pi, "in [0, pi] radians per step"),
                 ("tumble", 0 <= self.tumble <= 1, "a probability per step in [0, 1]"),
                 ("stop", 0 <= self.stop <= 1, "a probability per step in [0, 1]")]
        for name, ok, want in rules:
            if not ok:
                raise DiscError(f"{flag(name)} must be {want}, got {getattr(self, name)}")
        return self

    def strict(self) -> Discs:
        """`checked`, and refusing a setting given for no disc (a flag that would change nothing)."""
        for f in dataclasses.fields(self):
            if f.name != "count" and getattr(self, f.name) != f.default and not self.count:
                what = "courses" if f.name in MOTION else "settings"
                raise DiscError(f"{flag(f.name)} changes the moving obstacles' {what}: there are none "
                                f"(add {flag('count')})")
        return self.checked()

    @property
    def random_courses(self) -> bool:
        """Whether the discs' courses are random (wandering, tumbling or stop-and-go)."""
        return self.count > 0 and any(getattr(self, name) for name in MOTION)

    def effective(self) -> Discs:
        """The spec as episodes hold it: without discs nothing moves; every disc in every episode is -1."""
        if not self.count:
            return dataclasses.replace(self, min_count=-1, **dict.fromkeys(MOTION, 0.0))
        return dataclasses.replace(self, min_count=-1) if self.min_count == self.count else self

    def on_host(self) -> Discs:
        """This spec with Python numbers for its traced leaves (as `EnvParams.discs` holds them: arrays)."""
        return jax.tree_util.tree_map(float, self)


def as_discs(value: Discs | int) -> Discs:
    """A spec from a spec, or from a count of discs with the other settings at their defaults."""
    return value if isinstance(value, Discs) else Discs(count=int(value))
