"""Reference shortest paths on the grid: exact 8-connected A* that never cuts corners (Moving AI rules).

Orthogonal moves cost 1, diagonal moves sqrt(2) and are allowed only when both orthogonal neighbours
are free, so a path never passes between two blocked cells that touch at a corner: the same rule as
the environment's collision.
"""
from __future__ import annotations

import heapq
import math

import numpy as np

SQRT2 = math.sqrt(2.0)
MOVES = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
         (-1, -1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (1, 1, SQRT2)]


def octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    """The 8-connected distance on an empty grid: an admissible, consistent A* heuristic."""
    dy, dx = abs(a[0] - b[0]), abs(a[1] - b[1])
    return (SQRT2 - 1.0) * min(dy, dx) + max(dy, dx)


def shortest_length(blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    """Length of the shortest path between two free cells' centres, or inf when there is none."""
    h, w = blocked.shape
    start, goal = (int(start[0]), int(start[1])), (int(goal[0]), int(goal[1]))
    if blocked[start] or blocked[goal]:
        return math.inf
    best = {start: 0.0}
    heap = [(octile(start, goal), 0.0, start)]
    while heap:
        _, g, cell = heapq.heappop(heap)
        if cell == goal:
            return g
        if g > best.get(cell, math.inf):
            continue
        i, j = cell
        for di, dj, cost in MOVES:
            a, b = i + di, j + dj
            if not (0 <= a < h and 0 <= b < w) or blocked[a, b]:
                continue
            if di and dj and (blocked[i + di, j] or blocked[i, j + dj]):
                continue
            ng = g + cost
            if ng < best.get((a, b), math.inf) - 1e-12:
                best[(a, b)] = ng
                heapq.heappush(heap, (ng + octile((a, b), goal), ng, (a, b)))
    return math.inf


def distance_field(blocked: np.ndarray, goal: tuple[int, int], moves=MOVES) -> np.ndarray:
    """Shortest 8-connected (no corner cutting) distance from every cell to `goal`, by relaxation
    (`moves=MOVES[:4]`: the 4-connected step count).

    A plain Bellman-Ford sweep in NumPy: slow but simple, and written independently of the A* above,
    so each checks the other in the tests. inf where unreachable or blocked.
    """
    h, w = blocked.shape
    free = ~blocked
    d = np.full((h + 2, w + 2), np.inf)
    d[goal[0] + 1, goal[1] + 1] = 0.0
    fp = np.pad(free, 1, constant_values=False)
    inner = (slice(1, h + 1), slice(1, w + 1))
    while True:
        old = d.copy()
        for di, dj, cost in moves:
            src = d[1 + di: h + 1 + di, 1 + dj: w + 1 + dj]
            ok = fp[1 + di: h + 1 + di, 1 + dj: w + 1 + dj] & free
            if di and dj:
                ok &= fp[1 + di: h + 1 + di, 1: w + 1] & fp[1: h + 1, 1 + dj: w + 1 + dj]
            d[inner] = np.where(ok, np.minimum(d[inner], src + cost), d[inner])
        if np.array_equal(old, d):
            return np.where(free, d[inner], np.inf)
