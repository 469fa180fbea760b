"""The training configuration: one frozen dataclass; train.py's flags are generated from it one-to-one.

It sits above the environment and the learner and builds their specs: the `disc_*` fields are the
`Discs` spec's fields (`cfg.discs`), the `robot_*` fields the `Robot` spec's (`cfg.robot`), the learner's
fields `ddpg.LearnerSpec`'s (`cfg.learner`).
"""
from __future__ import annotations

import argparse
import dataclasses
import difflib
import math
import re
import sys
from typing import Any

from jaxnav.env import discs as disc_spec
from jaxnav.env import robot as robots
from jaxnav.env.discs import DiscError, Discs
from jaxnav.env.fleet import neighbour_count
from jaxnav.errors import ConfigError
from jaxnav.learn.ddpg import LearnerSpec

# The paper's configuration (`train.py --paper`): its one map and straight-line guidance, no action penalty.
# The defaults differ from it only here; a checkpoint from before they did, missing one of these, had it.
PAPER = {"procedural": 0, "guidance": "euclidean", "action_reg": 0.0}
DEFAULT_PROCEDURAL = 32  # generated maps in the default bank (the guidance study's)
STUDY_STEPS = 2_048_000  # env steps per seed of the studies' runs: the default before it was halved (docs/speed.md)
# flags (and stored configs' keys) renamed to the specs' names; the old ones still work, with a note, until the
# next release
RENAMED = {"obstacles": "disc_count", "obstacles_min": "disc_min_count", "obstacle_radius": "disc_radius",
           "obstacle_speed": "disc_speed", "obstacle_clearance": "disc_clearance", "obstacle_turn": "disc_turn",
           "obstacle_tumble": "disc_tumble", "obstacle_stop": "disc_stop", "drive": "robot_drive",
           "max_speed": "robot_max_speed", "max_turn": "robot_max_turn", "reverse": "robot_reverse",
           "max_accel": "robot_max_accel", "max_turn_accel": "robot_max_turn_accel", "sensor": "robot_sensor",
           "beams": "robot_beams", "lidar_range": "robot_lidar_range", "patch_spacing": "robot_patch_spacing"}


def _f(default: Any, help: str) -> Any:
    return dataclasses.field(default=default, metadata={"help": help})


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on. Shape-setting fields are static in the compiled program;
    the learner's scalars (gamma, tau, noise, reward scale, learning rates) become traced leaves."""

    map: str = _f("", "training map: a name in maps/ or a path (an image, a Moving AI .map or a ROS .yaml); repeat the "
                      "flag or use a glob for a bank of maps (default: train.png, or none with --procedural)")
    resolution: float = _f(0.0, "resample every --map to coarser cells of this size, a whole multiple of its own: "
                                "metres on a ROS .yaml, the file's cells (pixels) on an image or .map; a coarse cell is "
                                "blocked if any of its cells is, unknown ones as --unknown-free says (0: the maps' own "
                                "cells)")
    unknown_free: bool = _f(False, "ROS map_server maps (.yaml): treat unknown cells as free, not as untraversable")
    procedural: int = _f(-1, "generated maps added to the bank (scattered shapes, rooms, corridors, U-traps, mazes) "
                             "(default: -1, 32 without --map and none with it)")
    procedural_size: int = _f(64, "side of the generated maps, in cells")
    procedural_seed: int = _f(0, "generated map i uses seed procedural_seed + i")
    narrow_mazes: int = _f(0, "generated mazes with corridors 6 cells wide (walls 1-2 thick) put before the other "
                              "generated maps: narrower passages than any other generated kind (seeds procedural_seed "
                              "+ 90000 + i)")
    guidance: str = _f("geodesic", "goal guidance: geodesic (along the shortest path; d_goal is the shortest-path "
                                   "distance) or euclidean (the straight line, the paper's)")
    guidance_descent: str = _f("central", "geodesic guidance: how the distance field is differenced for its "
                                          "direction: central, or upwind (towards the lower reachable neighbour: "
                                          "beside a wall central differences can point into it, where an agent "
                                          "stalls)")
    goals_per_map: int = _f(64, "distinct goal cells per map under geodesic guidance (one distance field each)")
    num_envs: int = _f(512, "environments stepped in parallel")
    total_steps: int = _f(1_024_000, "environment steps in total (all envs together, per seed; rounded up to whole chunks)")
    seed: int = _f(0, "random seed (seed i of --num-seeds uses seed + i)")
    num_seeds: int = _f(1, "independent agents trained at once, vmapped in one program")
    devices: int = _f(0, "devices to use, 0 = all (1: the one-device program exactly); --num-seeds > 1 spreads the "
                         "seeds over them, one seed trains data-parallel on them")
    no_margin: bool = _f(False, "drop the wall-margin reward r_margin (the paper's ablation)")
    max_steps: int = _f(400, "episode time limit (truncation)")
    min_clearance: float = _f(3.0, "minimum wall clearance of start and goal cells")
    min_goal_dist: float = _f(10.0, "minimum start-goal distance, in cells")
    disc_count: int = _f(0, "moving obstacles per environment: discs bouncing off the walls (0: the static map)")
    disc_min_count: int = _f(-1, "fewest moving obstacles of an episode: each episode draws how many of the --disc-count "
                                "discs take part, uniformly from this to --disc-count, so one run trains on a mix of "
                                "densities (default: -1, always --disc-count)")
    disc_radius: float = _f(1.0, "radius of the moving obstacles, in cells")
    disc_speed: float = _f(0.5, "maximum obstacle speed in cells per step (each draws its own per episode)")
    disc_clearance: float = _f(4.0, "at reset the moving obstacles' centres are this far from the start and the goal")
    disc_turn: float = _f(0.0, "radians a moving obstacle may turn its heading by before each step, drawn uniformly "
                                  "in [-this, this] (0: straight courses, bouncing off walls)")
    disc_tumble: float = _f(0.0, "chance per step that a moving obstacle sets off on a new heading, drawn uniformly "
                                     "from the whole circle, at its speed (0: never)")
    disc_stop: float = _f(0.0, "chance per step that a moving obstacle halts, and that a halted one sets off again on "
                                   "a fresh course drawn as at reset (0: never)")
    collision_penalty: float = _f(25.0, "a collision ends the episode as a failure and pays -this; the learner "
                                        "bootstraps through it, so a collision never ends the goal distance's cost")
    # the robot (the defaults: the paper's point agent)
    robot_radius: float = _f(0.0, "the robot's body, a disc of this radius in cells (0: a point); it collides with a "
                                  "wall when the disc touches a blocked cell, with a moving obstacle at the sum of radii")
    robot_radius_m: float = _f(0.0, "the body's radius in metres, for ROS maps: sets --robot-radius from the maps' "
                                    "resolution (every --map a ROS .yaml, all of one resolution; 0: use --robot-radius)")
    robot_control_period: float = _f(0.0, "seconds one environment step stands for on the real robot: with it "
                                          "--robot-max-speed-m is in m/s, and eval.py gives episode times in seconds "
                                          "(steps_s) (0: steps only)")
    robot_max_speed_m: float = _f(0.0, "top speed in m/s, for ROS maps: sets --robot-max-speed from the maps' "
                                       "resolution and --robot-control-period (0: use --robot-max-speed)")
    robot_drive: str = _f("holonomic", "holonomic (the action is the velocity on each axis) or diff (differential drive: "
                                       "the action is the linear and angular velocity, the robot has a heading)")
    robot_max_speed: float = _f(1.0, "top speed, cells per step (holonomic: on each axis)")
    robot_max_turn: float = _f(robots.Robot.max_turn, "diff drive: top turn rate, radians per step")
    robot_reverse: bool = _f(False, "diff drive: the robot may drive backwards")
    robot_max_accel: float = _f(0.0, "diff drive: largest change of linear velocity per step (0: no limit)")
    robot_max_turn_accel: float = _f(0.0, "diff drive: largest change of angular velocity per step (0: no limit)")
    robot_sensor: str = _f("patch", "what the robot sees: patch (the occupancy around it, turned with it under diff drive) "
                              "or lidar (--robot-beams ranges over 360 degrees)")
    robot_beams: int = _f(64, "lidar beams")
    robot_lidar_range: float = _f(8.0, "lidar range, in cells")
    robot_patch_spacing: float = _f(1.0, "cells between the patch's samples (a fine ROS map is seen over a useful distance)")
    # the fleet (the default: one robot)
    agents: int = _f(1, "robots per environment, on one map, each the others' moving obstacle, all driven by the one "
                        "policy, every robot's transitions in the one buffer (> 1 needs --robot-radius > 0)")
    fleet: str = _f("episodic", "with --agents > 1: episodic (a robot at its goal, in a collision or out of time leaves "
                                "the map; the episode ends when all have) or lifelong (a robot at its goal gets a new "
                                "one at once, one in a collision is put back elsewhere; the episode is --horizon steps)")
    horizon: int = _f(2000, "--fleet lifelong: steps of a fleet's episode")
    # learner
    batch_size: int = _f(256, "transitions per gradient step")
    updates_per_iter: int = _f(4, "gradient steps per environment step (of all envs)")
    buffer_size: int = _f(500_000, "replay buffer capacity, in transitions")
    warmup_steps: int = _f(25_600, "initial environment steps taken with uniform random actions")
    actor_lr: float = _f(3e-4, "actor Adam learning rate")
    critic_lr: float = _f(1e-3, "critic Adam learning rate")
    gamma: float = _f(0.99, "discount factor")
    tau: float = _f(0.005, "Polyak rate of the target networks")
    expl_noise: float = _f(0.2, "std of the Gaussian exploration noise (actions clipped to [-1, 1])")
    reward_scale: float = _f(0.1, "rewards are multiplied by this before the TD target")
    lr_decay: float = _f(0.1, "learning rates decay linearly to this fraction of their start by the last update")
    action_reg: float = _f(0.01, "weight of the actor's pre-tanh penalty (keeps the tanh out of saturation)")
    max_grad_norm: float = _f(10.0, "global gradient-norm clip for both networks")
    conv: str = _f("8x4x1,16x2x2", "convolutions as features x kernel x stride, comma-separated")
    hidden: str = _f("128,128", "dense layer widths after the convolutions")
    goal_features: int = _f(32, "width of the goal (and action) branch")
    policy: str = _f("target", "the policy evaluated, saved for eval.py and reported: target (the Polyak-averaged "
                               "actor of the TD targets, which changes more smoothly) or online (the actor that explores)")
    td3: bool = _f(False, "TD3: twin critics, target-policy smoothing and delayed actor updates")
    target_noise: float = _f(0.2, "TD3 target-policy smoothing noise std (used with --td3)")
    noise_clip: float = _f(0.5, "TD3 target-policy smoothing noise clip (used with --td3)")
    policy_delay: int = _f(2, "TD3 critic steps per actor step (used with --td3)")
    # run
    chunk_iters: int = _f(100, "iterations per compiled call (progress, evaluation, checkpoint between)")
    eval_episodes: int = _f(1000, "greedy episodes on fresh start/goal pairs after each chunk")
    eval_every: int = _f(1, "the greedy evaluation after every this many chunks and after the last (the others' "
                            "greedy columns are empty); training is the same, and the last figure too")
    out: str = _f("", "output folder (default: runs/<map>-<time>)")

    @property
    def conv_layers(self) -> tuple[tuple[int, int, int], ...]:
        return tuple(tuple(int(v) for v in c.split("x")) for c in self.conv.split(",") if c)

    @property
    def hidden_layers(self) -> tuple[int, ...]:
        return tuple(int(h) for h in self.hidden.split(",") if h)

    @property
    def map_names(self) -> list[str]:
        """The map files named by --map (globs not yet expanded); train.png when none and no generated maps."""
        names = [n for n in self.map.split(",") if n]
        return names or ([] if self.generated_maps else ["train.png"])

    @property
    def procedural_maps(self) -> int:
        """How many generated maps join the bank: --procedural, or for -1 32 without --map and none with it."""
        return self.procedural if self.procedural >= 0 else (0 if self.map else DEFAULT_PROCEDURAL)

    @property
    def generated_maps(self) -> int:
        """How many maps of the bank are generated, not read from files: the narrow mazes and the procedural."""
        return self.narrow_mazes + self.procedural_maps

    def _spec(self, cls, prefix: str):
        """The spec `cls` from this config's fields named `prefix` + each of its fields."""
        return cls(**{f.name: getattr(self, prefix + f.name) for f in dataclasses.fields(cls)})

    def _with_spec(self, spec, prefix: str) -> TrainConfig:
        """This config with the fields `prefix` + each of the spec's set from it."""
        return dataclasses.replace(self, **{prefix + f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)})

    @property
    def discs(self) -> Discs:
        """The moving obstacles of the training episodes (the disc_* fields, --disc-* flags)."""
        return self._spec(Discs, disc_spec.PREFIX)

    @property
    def robot(self) -> robots.Robot:
        """The robot (the robot_* fields, --robot-* flags)."""
        return self._spec(robots.Robot, robots.PREFIX)

    def with_discs(self, discs: Discs) -> TrainConfig:
        """This config with another disc spec."""
        return self._with_spec(discs, disc_spec.PREFIX)

    def with_robot(self, robot: robots.Robot) -> TrainConfig:
        """This config with another robot."""
        return self._with_spec(robot, robots.PREFIX)

    @property
    def discs_seen(self) -> int:
        """Discs in a robot's view (the patch's obstacle channels): the moving obstacles, or in a fleet its
        nearest others."""
        return neighbour_count(self.agents) if self.agents > 1 else self.disc_count

    @property
    def learner(self) -> LearnerSpec:
        """The learner's spec: its networks, observations and scalars (the schedules span the run's updates)."""
        return LearnerSpec(conv=self.conv_layers, hidden=self.hidden_layers, goal_features=self.goal_features,
                           robot=self.robot, discs_seen=self.discs_seen, td3=self.td3, policy_delay=self.policy_delay,
                           updates=self.iterations * self.updates_per_iter,
                           **{f: getattr(self, f) for f in LearnerSpec.SCALARS})

    @property
    def steps_per_iter(self) -> int:
        """Robot steps per iteration (all envs: --num-envs x --agents), each a transition."""
        return self.num_envs * self.agents

    @property
    def iterations(self) -> int:
        """Environment steps of all envs together (robot steps, for a fleet), rounded up to whole iterations."""
        return -(-self.total_steps // self.steps_per_iter)

    @property
    def steps_run(self) -> int:
        """The environment steps a run takes: --total-steps rounded up to whole chunks."""
        return -(-self.iterations // self.chunk_iters) * self.chunk_iters * self.steps_per_iter


# the ranges a setting can work in (inclusive), past which a run fails late, runs out of memory or means
# nothing
RANGES = {"num_envs": (1, 1 << 30), "total_steps": (1, 1 << 40), "num_seeds": (1, 4096), "max_steps": (1, 1_000_000),
          "batch_size": (1, 1 << 20), "updates_per_iter": (1, 1024), "buffer_size": (1, 1 << 50),
          "chunk_iters": (1, 1_000_000), "eval_episodes": (1, 1_000_000),
          "eval_every": (1, 1_000_000), "goal_features": (1, 65_536),
          "policy_delay": (1, 1000), "goals_per_map": (1, 65_536), "seed": (0, 2**31 - 1),
          "procedural_seed": (0, 2**31 - 1), "min_clearance": (0.0, 100.0), "min_goal_dist": (0.0, 1000.0),
          "tau": (1e-12, 1.0), "reward_scale": (1e-12, 1000.0),
          "expl_noise": (0.0, 10.0), "target_noise": (0.0, 10.0), "noise_clip": (0.0, 10.0), "lr_decay": (0.0, 1.0),
          "action_reg": (0.0, 100.0), "warmup_steps": (0, 1 << 40), "collision_penalty": (0.0, 10_000.0),
          "procedural_size": (16, 1024), "narrow_mazes": (0, 100_000),
          "robot_radius_m": (0.0, 1000.0), "robot_control_period": (0.0, 3600.0), "robot_max_speed_m": (0.0, 1000.0),
          "resolution": (0.0, 1000.0), "agents": (1, 65_536),
          "horizon": (1, 1_000_000)}  # (learning rates and the gradient clip: any positive value; the NaN guard names
# a run they make diverge)


def number(x: float) -> str:
    """A bound as a reader writes it: 16,777,216, 0.5, 1e-12, 10,000."""
    return f"{x:,}" if isinstance(x, int) else f"{x:,g}"


def validate(cfg: TrainConfig) -> TrainConfig:
    """Check every field; raise ConfigError naming the flag."""
    if cfg.devices < 0:
        raise ConfigError(f"--devices must be >= 0 (0: all), got {cfg.devices}")
    try:
        cfg.discs.strict()
        cfg.robot.strict(cfg.min_clearance)
    except (DiscError, robots.RobotError) as e:
        raise ConfigError(str(e)) from None
    for f in dataclasses.fields(cfg):  # inf or nan in any number trains into the NaN guard, or worse
        value = getattr(cfg, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"--{f.name.replace('_', '-')} must be a finite number, got {value}")
    for name, (lo, hi) in RANGES.items():
        value = getattr(cfg, name)
        if not lo <= value <= hi:
            raise ConfigError(f"--{name.replace('_', '-')} must be in [{number(lo)}, {number(hi)}], got {value}")
    if not -1 <= cfg.procedural <= 100_000:
        raise ConfigError(f"--procedural must be -1 (the default bank) or in [0, 100000], got {cfg.procedural}")
    if cfg.guidance not in ("euclidean", "geodesic"):
        raise ConfigError(f"--guidance must be euclidean or geodesic, got {cfg.guidance!r}")
    if cfg.guidance_descent not in ("central", "upwind"):
        raise ConfigError(f"--guidance-descent must be central or upwind, got {cfg.guidance_descent!r}")
    if cfg.guidance_descent != TrainConfig.guidance_descent and cfg.guidance != "geodesic":
        raise ConfigError("--guidance-descent differences the geodesic field: add --guidance geodesic")
    if cfg.fleet not in ("episodic", "lifelong"):
        raise ConfigError(f"--fleet must be episodic or lifelong, got {cfg.fleet!r}")
    if cfg.resolution and (cfg.generated_maps or not cfg.map):
        raise ConfigError("--resolution resamples map files (--map): generated maps are drawn at their --procedural-size")
    if cfg.agents == 1 and cfg.fleet != TrainConfig.fleet:
        raise ConfigError(f"--fleet {cfg.fleet} sets how a fleet's episodes run: add --agents N (N > 1)")
    if cfg.agents > 1 and not (cfg.robot_radius or cfg.robot_radius_m):
        raise ConfigError(f"--agents {cfg.agents} needs a body (--robot-radius > 0): point robots never meet")
    if cfg.agents > 1 and cfg.disc_count:
        raise ConfigError("--agents > 1 with --disc-count is not supported: the fleet's robots are its moving obstacles")
    if cfg.policy not in ("target", "online"):
        raise ConfigError(f"--policy must be target or online, got {cfg.policy!r}")
    for name in ["actor_lr", "critic_lr", "max_grad_norm"]:
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"--{name.replace('_', '-')} must be > 0, got {getattr(cfg, name)}")
    if not 0 <= cfg.gamma < 1:
        raise ConfigError(f"--gamma must be in [0, 1), got {cfg.gamma}")
    try:
        conv, hidden = cfg.conv_layers, cfg.hidden_layers
    except ValueError:
        raise ConfigError("--conv must look like 8x3x1,16x3x2 and --hidden like 128,128") from None
    bad_conv = any(len(c) != 3 or min(c) <= 0 or c[0] > 4096 for c in conv)
    if bad_conv or not hidden or not 0 < min(hidden) <= max(hidden) <= 65_536:
        raise ConfigError("--conv must look like 8x3x1,16x3x2 and --hidden like 128,128")
    size = 11
    for _, k, s in conv:
        size = (size - k) // s + 1
        if size < 1:
            raise ConfigError(f"--conv {cfg.conv}: the convolutions shrink the 11x11 patch to nothing")
    return dataclasses.replace(cfg, procedural=cfg.procedural_maps)  # stored as the count it stands for


# --help's topics, in its order: each field of TrainConfig in one (the disc_* and robot_* fields by prefix)
TOPICS = {"map": ("map", "resolution", "unknown_free", "procedural", "procedural_size", "procedural_seed", "narrow_mazes",
                  "guidance",
                  "guidance_descent", "goals_per_map"),
          "episodes": ("max_steps", "min_clearance", "min_goal_dist", "no_margin", "collision_penalty"),
          "discs": ("disc_",), "robot": ("robot_",), "fleet": ("agents", "fleet", "horizon"),
          "learner": ("batch_size", "updates_per_iter", "buffer_size", "warmup_steps", "actor_lr", "critic_lr", "gamma",
                      "tau", "expl_noise", "reward_scale", "lr_decay", "action_reg", "max_grad_norm", "conv", "hidden",
                      "goal_features", "policy", "td3", "target_noise", "noise_clip", "policy_delay"),
          "run": ("num_envs", "total_steps", "seed", "num_seeds", "devices", "chunk_iters", "eval_episodes", "eval_every",
                  "out")}
TYPES = {"int": int, "float": float, "str": str, "bool": bool}


def topic(field: str) -> str:
    """The --help topic of a config field."""
    return next(t for t, names in TOPICS.items() if field in names or any(field.startswith(n) for n in names
                                                                            if n.endswith("_")))


def kind(f: dataclasses.Field) -> type:
    """A config field's Python type."""
    return TYPES[f.type if isinstance(f.type, str) else f.type.__name__]


def typed(values: dict, where: str) -> dict:
    """`values` (field -> value, from a file) checked against the fields' types, ints taken as floats where
    a float is due (ConfigError naming `where` and the key)."""
    kinds = {f.name: kind(f) for f in dataclasses.fields(TrainConfig)}
    out = {}
    for key, value in values.items():
        want = kinds[key]
        exact = isinstance(value, want) and not (want is int and isinstance(value, bool))
        if not exact and not (want is float and isinstance(value, int) and not isinstance(value, bool)):
            raise ConfigError(f"{where}: {key} = {value!r}; expected {want.__name__}")
        out[key] = float(value) if want is float else value
    return out


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


class Parser(argparse.ArgumentParser):
    """The CLIs' parser: an error is one `error:` line and exit code 2 (argparse prints its whole usage), and
    an unknown flag is named with the closest flag there is."""

    def error(self, message: str):
        unknown = re.match(r"unrecognized arguments: (\S+)", message)
        if unknown:
            flag = unknown.group(1).split("=")[0]
            flags = [o for a in self._actions for o in a.option_strings if a.help != argparse.SUPPRESS]
            near = difflib.get_close_matches(flag, flags, n=1, cutoff=0.5)
            message = f"{flag}: no such flag" + (f"; did you mean {near[0]}?" if near else " (--help lists them)")
        self.exit(2, f"error: {message}\n")


class Renamed(argparse.Action):
    """A flag's old name: it sets the new one's field, with a one-line note naming the new flag."""

    def __init__(self, option_strings, dest, new: str = "", **kwargs):
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"note: {option_string} is now {self.new}; the old name goes in the next release", file=sys.stderr)
        setattr(namespace, self.dest, True if self.nargs == 0 else values)


def flag_of(field: str) -> str:
    return "--" + field.replace("_", "-")


def old_flags(field: str) -> list[str]:
    """The old names of a field's flag (`RENAMED`), still accepted."""
    return [flag_of(old) for old, new in RENAMED.items() if new == field]


def add_renamed(parser: argparse.ArgumentParser, field: str, **kwargs) -> None:
    """Accept a field's old flag names, hidden from --help (`kwargs`: its type, or nargs=0 for a switch)."""
    for old in old_flags(field):
        parser.add_argument(old, dest=field, action=Renamed, new=flag_of(field), default=argparse.SUPPRESS,
                            help=argparse.SUPPRESS, **kwargs)


def add_arguments(parser: argparse.ArgumentParser, cls=TrainConfig) -> None:
    """One flag per field of `cls`, with its help and default (and a renamed field's old names, hidden), in
    --help's topics."""
    groups = {t: parser.add_argument_group(t) for t in TOPICS}
    for f in dataclasses.fields(cls):
        flag, group = flag_of(f.name), groups[topic(f.name)]
        if f.name == "map":
            group.add_argument(flag, action="append", default=argparse.SUPPRESS, metavar="MAP", help=f.metadata["help"])
        elif kind(f) is bool:
            group.add_argument(flag, action="store_true", help=f.metadata["help"])
            add_renamed(group, f.name, nargs=0)
        else:
            typ = {int: _int}.get(kind(f), kind(f))
            text = f.metadata["help"]  # its own words for the default, or the value
            group.add_argument(flag, type=typ, default=f.default, metavar=f.name.upper(),
                               help=text if "(default:" in text else text + " (default: %(default)s)")
            add_renamed(group, f.name, type=typ, metavar=f.name.upper())


def from_args(ns: argparse.Namespace, cls=TrainConfig) -> Any:
    """The config named by parsed flags."""
    names = [f.name for f in dataclasses.fields(cls)]
    values = {n: getattr(ns, n) for n in names if n != "map"}
    if "map" in names:
        values["map"] = ",".join(getattr(ns, "map", []))  # --map is repeatable and absent when not given
    return cls(**values)
