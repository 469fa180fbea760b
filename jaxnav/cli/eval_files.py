"""What eval.py runs on (`Setup`) and what it writes: the metrics in real units beside cells and steps,
the paths in metres, and the output files, checked writable before any episode runs and each written
atomically."""
from __future__ import annotations

import argparse
import dataclasses
import io
import json
import os
import tempfile

import numpy as np

from jaxnav import plot
from jaxnav.config import TrainConfig
from jaxnav.control import mppi, shield
from jaxnav.env import robot as robots
from jaxnav.evaluation import evaluate
from jaxnav.maps import rosmap
from jaxnav.train import checkpoint

GIF_STEPS = 200  # the animation shows at most this many steps
LENGTHS = ("min_clearance",)  # the metrics in cells, also reported in metres on a ROS map (`*_m`)
TIMES = ("steps",)  # the metrics in steps, also reported in seconds with a control period (`*_s`)
FLEET_TIMES = ("makespan", "sum_of_costs")


@dataclasses.dataclass(frozen=True)
class Setup:
    """What an evaluation runs on, read from its flags and its checkpoint: the map (on a ROS map named by
    --map, its `frame` too, and the cells' `resolution`), the start/goal pairs of --scenarios, the episodes,
    the robot and the scene, the controller's settings and shield, and where the outputs go."""
    path: str | None
    loaded: checkpoint.Loaded | None
    cfg: TrainConfig
    map_name: str
    blocked: np.ndarray
    pairs: np.ndarray | None
    episodes: int
    robot: robots.Robot
    scene: evaluate.Scene
    out: str
    stem: str
    frame: rosmap.Frame | None
    resolution: float
    spec: mppi.MppiSpec
    guard: shield.ShieldSpec | None


def scaled(v, by: float):
    """A metric (a number, or a dict of statistics, whose count `n` stays) times `by`."""
    if isinstance(v, dict):
        return {k: x if x is None or k == "n" else x * by for k, x in v.items()}
    return None if v is None else v * by


def in_units(res: dict, resolution: float = 0.0, period: float = 0.0, times=TIMES) -> dict:
    """A seed's metrics with their twins in real units: each length's `*_m` in metres (given the cells'
    `resolution`), each time's `*_s` in seconds (given the control `period`)."""
    out = dict(res)
    if resolution:
        out.update({f"{m}_m": scaled(res[m], resolution) for m in LENGTHS if m in res})
    if period:
        out.update({f"{m}_s": scaled(res[m], period) for m in times if m in res})
    return out


def paths_in_metres(recorded: tuple, frame, n: int) -> list[list[list[float]]]:
    """The first `n` episodes' paths (x, y) in the map's frame, in metres, each to where it ended."""
    ep, paths, _ = recorded
    return [np.round(frame.to_world(paths[: int(ep.length[k]) + 1, k]), 3).tolist() for k in range(n)]


def fleet_paths_in_metres(positions: np.ndarray, frame) -> list[list[list[float]]]:
    """The first fleet's paths (x, y) in the map's frame, in metres, one per robot until it left."""
    return [np.round(frame.to_world(positions[~np.isnan(positions[:, r, 0]), r]), 3).tolist()
            for r in range(positions.shape[1])]


def period_of(ns: argparse.Namespace, cfg: TrainConfig) -> float:
    """The control period: --robot-control-period, or the checkpoint's (0: none)."""
    return ns.robot_control_period if ns.robot_control_period is not None else cfg.robot_control_period


def writable_folder(folder: str, flag: str) -> None:
    """Check that `folder` can be made (or is there) and written, leaving nothing behind: a file is made
    and removed in it or in its nearest existing parent (ValueError naming the flag)."""
    there = os.path.abspath(folder)
    while not os.path.exists(there):
        there = os.path.dirname(there)
    if not os.path.isdir(there):
        raise ValueError(f"{flag} {folder}: {there} is not a folder")
    try:
        with tempfile.NamedTemporaryFile(dir=there, prefix=".write-test-"):
            pass
    except OSError as e:
        raise ValueError(f"{flag} {folder}: cannot write there ({e.strerror})") from None


def check_outputs(out: str, gif: str | None) -> None:
    """Every file the evaluation will write can be written, before any episode is run."""
    writable_folder(out, "--out")
    if gif is not None:
        if os.path.isdir(gif):
            raise ValueError(f"--gif {gif}: is a folder; name the .gif file")
        writable_folder(os.path.dirname(os.path.abspath(gif)), "--gif")


def write_outputs(files: dict[str, bytes], flags: dict[str, str]) -> None:
    """Write each file atomically; a failure names its flag (the results are printed already)."""
    for path, data in files.items():
        try:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            checkpoint.atomic_write(path, data)
        except OSError as e:
            raise ValueError(f"{flags[path]} {path}: cannot write it ({e.strerror}); the results above stand") from None


def save(out: str, stem: str, result: dict, pictures, gif: str | None, animation: bytes | None) -> None:
    """Write `stem`.json and `stem`.png (the pictures side by side) under `out` and the animation to `gif`,
    each atomically (a failure names its flag), and say where."""
    buf = io.BytesIO()
    plot.side_by_side(pictures).save(buf, format="PNG")
    json_path, png_path = os.path.join(out, f"{stem}.json"), os.path.join(out, f"{stem}.png")
    files = {json_path: json.dumps(evaluate.jsonable(result), indent=1).encode(), png_path: buf.getvalue(),
             **({gif: animation} if animation is not None else {})}
    write_outputs(files, {json_path: "--out", png_path: "--out", gif: "--gif"})
    print(f"wrote {json_path} and {png_path}" + (f" and {gif}" if gif else ""))
