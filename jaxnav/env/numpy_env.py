"""A plain NumPy version of the environment, one agent at a time, as a Gymnasium-style env is written.

It is the speed baseline of the benchmark and an independent oracle in the tests: the same rules
(bilinear patch, swept-cell collision with sliding, reward), written with Python loops and floats.
"""
from __future__ import annotations

import math

import numpy as np

from jaxnav.maps.grid import MapData

EDGE_EPS = 1e-3


class NumpyNavEnv:
    """reset() -> obs; step(action) -> (obs, reward, terminated, truncated, info)."""

    def __init__(self, m: MapData, seed: int = 0, max_speed: float = 1.0, goal_radius: float = 1.0,
                 goal_scale: float = 10.0, c1: float = 0.05, c2: float = 0.3, c3: float = 1.75,
                 margin_cutoff: float = 6.0, use_margin: bool = True, r_goal: float = 10.0, max_steps: int = 400,
                 patch_size: int = 11):
        self.blocked, self.wall_dist, self.pairs = m.blocked, m.wall_dist, m.pairs
        self.h, self.w = m.blocked.shape
        self.rng = np.random.default_rng(seed)
        self.max_speed, self.goal_radius, self.goal_scale = max_speed, goal_radius, goal_scale
        self.c1, self.c2, self.c3, self.cutoff = c1, c2, c3, margin_cutoff
        self.use_margin, self.r_goal, self.max_steps, self.k = use_margin, r_goal, max_steps, patch_size
        self.pos = np.zeros(2)
        self.goal = np.zeros(2)
        self.t = 0

    def is_blocked(self, i: int, j: int) -> bool:
        return not (0 <= i < self.h and 0 <= j < self.w) or bool(self.blocked[i, j])

    def occupancy(self, y: float, x: float) -> float:
        """Bilinear occupancy at a point, cell values at their centres, outside = 1."""
        y, x = y - 0.5, x - 0.5
        i, j = math.floor(y), math.floor(x)
        fy, fx = y - i, x - j
        v = lambda a, b: 1.0 if self.is_blocked(a, b) else 0.0
        return ((1 - fy) * ((1 - fx) * v(i, j) + fx * v(i, j + 1)) + fy * ((1 - fx) * v(i + 1, j) + fx * v(i + 1, j + 1)))

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.k // 2
        patch = np.array([[self.occupancy(self.pos[0] + a, self.pos[1] + b) for b in range(-r, r + 1)]
                          for a in range(-r, r + 1)], dtype=np.float32)
        d = self.goal - self.pos
        return patch, (d / (np.linalg.norm(d) + self.goal_scale)).astype(np.float32)

    def reset(self, pair: np.ndarray | None = None, jitter: np.ndarray | None = None):
        row = self.pairs[self.rng.integers(len(self.pairs))] if pair is None else pair
        jitter = self.rng.uniform(0.05, 0.95, 4) if jitter is None else jitter
        pts = row.astype(np.float64) + jitter
        self.pos, self.goal, self.t = pts[:2], pts[2:], 0
        return self.observe()

    def sweep(self, p: np.ndarray, v: np.ndarray):
        """Walk the segment p -> p+v through the grid; stop before the first blocked cell."""
        cell = np.floor(p).astype(int)
        step = np.sign(v).astype(int)
        tmax = [((cell[a] + 1 - p[a]) if v[a] > 0 else (p[a] - cell[a])) / abs(v[a]) if v[a] != 0 else math.inf
                for a in range(2)]
        tdelta = [1.0 / abs(v[a]) if v[a] != 0 else math.inf for a in range(2)]
        while min(tmax) <= 1.0:
            t = min(tmax)
            cy, cx = tmax[0] <= t, tmax[1] <= t
            a_y = self.is_blocked(cell[0] + step[0], cell[1])
            a_x = self.is_blocked(cell[0], cell[1] + step[1])
            if cy and cx:
                diag = self.is_blocked(cell[0] + step[0], cell[1] + step[1])
                hit = (a_y or (diag and not a_x), a_x or (diag and not a_y))
            else:
                hit = (cy and a_y, cx and a_x)
            if hit[0] or hit[1]:
                return t, cell, hit
            for a, c in ((0, cy), (1, cx)):
                if c:
                    cell[a] += step[a]
                    tmax[a] += tdelta[a]
        return 1.0, cell, (False, False)

    def move(self, p: np.ndarray, v: np.ndarray):
        t1, c1, hit1 = self.sweep(p, v)
        p1 = np.clip(p + t1 * v, c1, c1 + 1 - EDGE_EPS)
        rest = (1 - t1) * v * np.array([not hit1[0], not hit1[1]])
        t2, c2, hit2 = self.sweep(p1, rest)
        p2 = np.clip(p1 + t2 * rest, c2, c2 + 1 - EDGE_EPS)
        return p2, p1, any(hit1) or any(hit2)

    @staticmethod
    def seg_dist(a, b, q) -> float:
        ab = b - a
        t = min(max(np.dot(q - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0), 1.0)
        return float(np.linalg.norm(a + t * ab - q))

    def wall_distance_at(self, p: np.ndarray) -> float:
        y, x = p[0] - 0.5, p[1] - 0.5
        y, x = min(max(y, 0.0), self.h - 1.0), min(max(x, 0.0), self.w - 1.0)
        i, j = min(int(y), self.h - 2), min(int(x), self.w - 2)
        fy, fx = y - i, x - j
        d = self.wall_dist
        top, bottom = (1 - fx) * d[i, j] + fx * d[i, j + 1], (1 - fx) * d[i + 1, j] + fx * d[i + 1, j + 1]
        return float((1 - fy) * top + fy * bottom)

    def step(self, action: np.ndarray):
        a = np.clip(np.nan_to_num(np.asarray(action, np.float64)), -1.0, 1.0)
        old = self.pos
        new, bend, contact = self.move(old, self.max_speed * a)
        reached = min(self.seg_dist(old, bend, self.goal), self.seg_dist(bend, new, self.goal)) <= self.goal_radius
        d_goal = float(np.linalg.norm(self.goal - new))
        d_wall = self.wall_distance_at(new)
        margin = -self.c2 * (d_wall + 0.5) ** (-self.c3) if d_wall <= self.cutoff else 0.0
        r = self.use_margin * margin - self.c1 * d_goal + (self.r_goal if reached else 0.0)
        self.pos, self.t = new, self.t + 1
        truncated = self.t >= self.max_steps and not reached
        info = {"contact": contact, "final_pos": new.copy()}
        if reached or truncated:
            obs = self.reset()
        else:
            obs = self.observe()
        return obs, r, reached, truncated, info
