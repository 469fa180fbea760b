"""Per-map precomputation on the host in NumPy: wall distances, components, start/goal tables.

Conventions used everywhere in jaxnav:
- a map is a boolean array `blocked[H, W]`; cell (row i, col j) is the unit square [i, i+1) x [j, j+1);
- positions are continuous `(row, col)` pairs in those units; everything outside the map is blocked;
- movement never enters a blocked cell's interior and never squeezes between two blocked cells that only
  touch at a corner, so free space is connected exactly when it is 4-connected.
"""
from __future__ import annotations

import collections
import dataclasses

import numpy as np

from jaxnav.maps.errors import MapError
from jaxnav.maps.files import read_blocked, resolve_map_path

PATCH_SIZE = 11
MAX_PAIRS = 1 << 17  # size of the start/goal table
MAX_CELLS = 1 << 24  # 4096 x 4096: past it the host's wall distances (O(H^2 W)) and components take too long
CHUNK_BYTES = 1 << 28  # wall_distance's row chunks stay within this
HOST_BYTES_PER_CELL = 56  # wall_distance's and components' arrays besides the chunks (float64 and int64 rows)
FIELD_GOALS = 64  # a training map's guidance fields by default (--goals-per-map), float32 each


@dataclasses.dataclass(frozen=True)
class MapData:
    """Everything precomputed for one map."""

    name: str  # file name or a caller-chosen label
    blocked: np.ndarray  # bool[H, W], True = untraversable
    wall_dist: np.ndarray  # float32[H, W], distance from each cell centre to the nearest blocked square
    labels: np.ndarray  # int32[H, W], 4-connected component of each cell the body fits in, else -1 (see build_map)
    pairs: np.ndarray  # int32[P, 4], valid (start_row, start_col, goal_row, goal_col) cells


def wall_distance(blocked: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance from every cell centre to the nearest blocked square (border included).

    The distance from a point to a unit square is sqrt(dx^2 + dy^2) with d = max(|offset| - 0.5, 0) per
    axis between centres, which separates: first the nearest blocked column in each row, then a minimum
    over rows. The map is padded by one ring of blocked cells, which is exactly the outside half-planes.
    """
    pad = np.pad(blocked, 1, constant_values=True)
    hp, wp = pad.shape
    cols = np.arange(wp)
    big = 10 * (hp + wp)
    # nearest blocked column to the left and right in each row (every padded row has both ends blocked)
    left = np.maximum.accumulate(np.where(pad, cols, -big), axis=1)
    right = np.minimum.accumulate(np.where(pad, cols, big)[:, ::-1], axis=1)[:, ::-1]
    near = np.minimum(cols - left, right - cols).astype(np.float64)
    h_row = np.maximum(near - 0.5, 0.0) ** 2  # [k, j]: squared x-distance to blocked squares in row k
    rows = np.arange(hp)
    out = np.empty((hp, wp))
    step = int(np.clip(CHUNK_BYTES // (8 * hp * wp), 1, 64))  # rows of [step, hp, wp] float64 at a time
    for start in range(0, hp, step):
        i = rows[start:start + step]
        f = np.maximum(np.abs(i[:, None] - rows[None, :]) - 0.5, 0.0) ** 2  # [i, k]
        out[start:start + step] = np.min(f[:, :, None] + h_row[None, :, :], axis=1)
    return np.sqrt(out[1:-1, 1:-1]).astype(np.float32)


def check_size(shape: tuple[int, ...], name: str) -> None:
    """MapError for a map too large to precompute, with the memory it would take (before any is taken)."""
    cells = int(np.prod(shape))
    if cells <= MAX_CELLS:
        return
    host = cells * HOST_BYTES_PER_CELL + CHUNK_BYTES
    fields = cells * 4 * FIELD_GOALS
    raise MapError(f"map {name}: {shape[0]}x{shape[1]} = {cells:,} cells, over the limit of {MAX_CELLS:,} (4096x4096): "
                   f"its wall distances and components would take about {host / 2**30:.1f} GiB on the host and "
                   f"{FIELD_GOALS} geodesic fields {fields / 2**30:.1f} GiB; use a coarser map")


def components(blocked: np.ndarray) -> np.ndarray:
    """4-connected components of free space: label per free cell, -1 on blocked cells."""
    h, w = blocked.shape
    labels = np.full((h, w), -1, dtype=np.int32)
    free = ~blocked
    n = 0
    for i0, j0 in zip(*np.nonzero(free)):
        if labels[i0, j0] >= 0:
            continue
        labels[i0, j0] = n
        queue = collections.deque([(i0, j0)])
        while queue:
            i, j = queue.popleft()
            for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if 0 <= a < h and 0 <= b < w and free[a, b] and labels[a, b] < 0:
                    labels[a, b] = n
                    queue.append((a, b))
        n += 1
    return labels


def _has_far_pair(cells: np.ndarray, min_goal_dist: float) -> bool:
    """Whether two of these cell centres lie at least `min_goal_dist` apart (exact), and in two cells."""
    if len(cells) < 2:
        return False
    # a set of unit cells of diameter < D fits in a disc of radius D/2 + 1
    if len(cells) > np.pi * (min_goal_dist / 2 + 1) ** 2 + 1:
        return True
    d2 = ((cells[:, None, :] - cells[None, :, :]) ** 2).sum(-1)
    return bool(d2.max(initial=0) >= min_goal_dist**2)


def start_goal_pairs(
    wall_dist: np.ndarray, labels: np.ndarray, min_clearance: float, min_goal_dist: float,
    max_pairs: int, seed: int, name: str = "map",
) -> np.ndarray:
    """A seeded table of valid (start, goal) cell pairs, so that `reset` is a single index draw.

    Valid cells are free with clearance >= `min_clearance`; a goal lies in its start's component, at
    least `min_goal_dist` away (between cell centres), never in the start's own cell. A candidate draws
    its start uniformly among valid cells and its goal uniformly among the valid cells of that
    component; candidates too close are
    rejected here, on the host.
    """
    valid = (labels >= 0) & (wall_dist >= min_clearance)
    if not valid.any():
        raise MapError(f"map {name}: no free cell with clearance >= {min_clearance}")
    cells = np.argwhere(valid).astype(np.int32)
    comp = labels[valid]
    order = np.argsort(comp, kind="stable")
    cells, comp = cells[order], comp[order]
    uniq, first, count = np.unique(comp, return_index=True, return_counts=True)
    usable = np.array([_has_far_pair(cells[a:a + c], min_goal_dist) for a, c in zip(first, count)])
    if not usable.any():
        raise MapError(
            f"map {name}: no valid start/goal pair (clearance >= {min_clearance}, "
            f"same component, >= {min_goal_dist} apart, in two cells)")
    keep = np.isin(comp, uniq[usable])
    cells, comp = cells[keep], comp[keep]
    _, first, count = np.unique(comp, return_index=True, return_counts=True)
    comp_of = np.searchsorted(np.unique(comp), comp)
    rng = np.random.default_rng(seed)
    out, have = [], 0
    for _ in range(200):
        s = rng.integers(0, len(cells), size=4 * max_pairs)
        c = comp_of[s]
        g = first[c] + (rng.random(len(s)) * count[c]).astype(np.int64)
        ok = ((cells[s] - cells[g]).astype(np.float64) ** 2).sum(-1) >= max(min_goal_dist**2, 1.0)
        out.append(np.concatenate([cells[s[ok]], cells[g[ok]]], axis=1))
        have += int(ok.sum())
        if have >= max_pairs:
            break
    return np.concatenate(out)[:max_pairs].astype(np.int32)


def build_map(
    blocked: np.ndarray, name: str = "map", min_clearance: float = 3.0, min_goal_dist: float = 10.0,
    max_pairs: int = MAX_PAIRS, seed: int = 0, patch_size: int = PATCH_SIZE, body: float = 0.0,
) -> MapData:
    """Check a `blocked` grid and precompute its fields and start/goal table.

    With a `body` radius the components join only the cells whose centre is more than `body` from every
    wall: two cells 4-adjacent in them are joined by a segment that keeps that clearance (the distance to
    an axis-aligned square along it is least at an end), so a start and goal of one component are joined
    for the body, and no gap narrower than the body joins two."""
    blocked = np.asarray(blocked, dtype=bool)
    if blocked.ndim != 2:
        raise MapError(f"map {name}: expected a 2-D grid, got shape {blocked.shape}")
    if min(blocked.shape) < patch_size:
        raise MapError(
            f"map {name}: {blocked.shape[0]}x{blocked.shape[1]} is smaller than the {patch_size}x{patch_size} patch")
    if blocked.all():
        raise MapError(f"map {name}: no free cell (everything is untraversable)")
    check_size(blocked.shape, name)
    wd = wall_distance(blocked)
    if body and not (wd > body).any():
        raise MapError(f"map {name}: a robot of radius {body:g} fits nowhere (no cell centre is more than {body:g} "
                       f"from every wall)")
    labels = components(blocked if not body else ~(wd > body))
    pairs = start_goal_pairs(wd, labels, min_clearance, min_goal_dist, max_pairs, seed, name)
    return MapData(name=name, blocked=blocked, wall_dist=wd, labels=labels, pairs=pairs)


def load_map(path: str, unknown_free: bool = False, resolution: float = 0.0, **kwargs) -> MapData:
    """Read a map file, a path or a name among the bundled maps (`maze2.png`, `heldout/maze.png`), a ROS
    map resampled to `resolution` metres when given, and precompute everything for it (see `build_map`
    for the options)."""
    return build_map(read_blocked(resolve_map_path(path), unknown_free, resolution), name=path, **kwargs)


def unique_cells(cells: np.ndarray) -> np.ndarray:
    """The distinct rows of an array of (row, col) cells, sorted: `np.unique(cells, axis=0)`, computed on
    one integer per cell (faster than on rows: docs/speed.md#design-choices-measured)."""
    cells = np.asarray(cells)
    if len(cells) == 0:
        return cells.reshape(0, 2)
    width = int(cells[:, 1].max()) + 1
    key = np.unique(cells[:, 0].astype(np.int64) * width + cells[:, 1])
    return np.stack([key // width, key % width], 1).astype(cells.dtype)


def goal_pairs(m: MapData, n_goals: int, per_goal: int, seed: int, min_goal_dist: float = 10.0) -> np.ndarray:
    """A start/goal table with at most `n_goals` distinct goal cells, `per_goal` starts each (int32[G * per_goal, 4]).

    Goals are drawn from the goals of `m.pairs` and starts from its starts (so the clearance rule holds),
    a start in its goal's component and at least `min_goal_dist` away. Geodesic guidance needs one
    distance field per goal, which is why a training table keeps the goals few.
    """
    rng = np.random.default_rng(seed)
    goals = unique_cells(m.pairs[:, 2:])
    goals = goals[rng.permutation(len(goals))]
    starts = unique_cells(m.pairs[:, :2])
    s_label = m.labels[starts[:, 0], starts[:, 1]]
    out = []
    for g in goals:
        ok = (s_label == m.labels[g[0], g[1]]) & (((starts - g) ** 2).sum(1) >= min_goal_dist**2)
        if not ok.any():
            continue
        pick = starts[ok][rng.integers(0, int(ok.sum()), per_goal)]
        out.append(np.concatenate([pick, np.broadcast_to(g, pick.shape)], axis=1))
        if len(out) == n_goals:
            break
    return np.concatenate(out).astype(np.int32)
