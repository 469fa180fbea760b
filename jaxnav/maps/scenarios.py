"""Start/goal scenario files: the Moving AI `.scen` format and a plain CSV of cell pairs.

Both give cells; an episode starts at the start cell's centre with its goal at the goal cell's centre.
"""
from __future__ import annotations

import csv
import io

import numpy as np


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file, the line and the reason."""


def parse_scen(path: str, shape: tuple[int, int]) -> np.ndarray:
    """Moving AI `.scen`: 'version 1', then `bucket map width height sx sy gx gy optimal` (x = column,
    y = row), tab-separated. Returns int32 [n, 4] (start_row, start_col, goal_row, goal_col)."""
    rows = []
    lines = _text(path).splitlines()
    if not lines or not lines[0].lower().startswith("version"):
        raise ScenarioError(f"--scenarios {path}: line 1 must be 'version 1'")
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) < 9:
            raise ScenarioError(f"--scenarios {path}: line {n} has {len(parts)} fields, expected 9")
        try:
            w, h, sx, sy, gx, gy = (int(p) for p in parts[2:8])
        except ValueError:
            raise ScenarioError(f"--scenarios {path}: line {n}: width, height and coordinates must be integers") from None
        if (h, w) != tuple(shape):
            raise ScenarioError(f"--scenarios {path}: line {n} is for a {w}x{h} map (width x height), "
                                f"but the map is {shape[1]}x{shape[0]}")
        rows.append((sy, sx, gy, gx))
    return _checked(path, rows, shape)


def parse_csv(path: str, shape: tuple[int, int]) -> np.ndarray:
    """CSV of `start_row,start_col,goal_row,goal_col` cells, one pair a line; a header line is allowed."""
    rows = []
    with io.StringIO(_text(path)) as f:
        for n, rec in enumerate(csv.reader(f), start=1):
            if not rec or not "".join(rec).strip():
                continue
            try:
                vals = [int(v) for v in rec]
            except ValueError:
                if n == 1:
                    continue  # header
                raise ScenarioError(f"--scenarios {path}: line {n}: expected four integers") from None
            if len(vals) != 4:
                raise ScenarioError(f"--scenarios {path}: line {n}: expected four integers, got {len(vals)}")
            rows.append(tuple(vals))
    return _checked(path, rows, shape)


def load(path: str, blocked: np.ndarray) -> np.ndarray:
    """Read a `.scen` or `.csv` scenario file and check every cell against the map."""
    pairs = parse_scen(path, blocked.shape) if path.lower().endswith(".scen") else parse_csv(path, blocked.shape)
    bad = blocked[pairs[:, 0], pairs[:, 1]] | blocked[pairs[:, 2], pairs[:, 3]]
    if bad.any():
        k = int(np.argmax(bad))
        raise ScenarioError(f"--scenarios {path}: pair {k + 1} {tuple(pairs[k])} has a start or goal on a blocked cell")
    same = (pairs[:, :2] == pairs[:, 2:]).all(axis=1)
    if same.any():
        k = int(np.argmax(same))
        raise ScenarioError(f"--scenarios {path}: pair {k + 1} {tuple(pairs[k])} starts on its goal (nothing to plan)")
    return pairs


def _text(path: str) -> str:
    """The file's text (ScenarioError naming it when it is missing, a folder or not UTF-8 text)."""
    try:
        with open(path, encoding="utf-8") as f:
            return f.read()
    except FileNotFoundError:
        raise ScenarioError(f"--scenarios {path}: file not found") from None
    except IsADirectoryError:
        raise ScenarioError(f"--scenarios {path}: is a directory") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"--scenarios {path}: not a text file (a .scen or a CSV of cell pairs)") from None
    except OSError as e:
        raise ScenarioError(f"--scenarios {path}: cannot read it ({e.strerror})") from None


def _checked(path: str, rows: list, shape: tuple[int, int]) -> np.ndarray:
    if not rows:
        raise ScenarioError(f"--scenarios {path}: no start/goal pairs")
    pairs = np.asarray(rows, dtype=np.int64)
    h, w = shape
    inside = (pairs[:, [0, 2]] >= 0).all(1) & (pairs[:, [0, 2]] < h).all(1) & \
             (pairs[:, [1, 3]] >= 0).all(1) & (pairs[:, [1, 3]] < w).all(1)
    if not inside.all():
        k = int(np.argmin(inside))
        raise ScenarioError(f"--scenarios {path}: pair {k + 1} {tuple(pairs[k])} lies outside the {h}x{w} map")
    return pairs.astype(np.int32)
