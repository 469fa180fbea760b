"""Seeded generators for the maps in `maps/` (regenerate with `python -m jaxnav.maps.mapgen`).

Each generator returns `blocked[H, W]` (True = untraversable) and is a pure function of its seed.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from PIL import Image


def _centres(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column coordinates of every cell centre."""
    return np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")


def ellipse(h: int, w: int, cy: float, cx: float, ry: float, rx: float, angle: float) -> np.ndarray:
    """Cells whose centre lies in a rotated ellipse."""
    y, x = _centres(h, w)
    c, s = np.cos(angle), np.sin(angle)
    u, v = c * (y - cy) + s * (x - cx), -s * (y - cy) + c * (x - cx)
    return (u / ry) ** 2 + (v / rx) ** 2 <= 1.0


def triangle(h: int, w: int, pts: np.ndarray) -> np.ndarray:
    """Cells whose centre lies in the triangle with vertices `pts[3, 2]` (row, col)."""
    y, x = _centres(h, w)
    signs = []
    for k in range(3):
        (ay, ax), (by, bx) = pts[k], pts[(k + 1) % 3]
        signs.append((bx - ax) * (y - ay) - (by - ay) * (x - ax))
    signs = np.stack(signs)
    return np.all(signs >= 0, axis=0) | np.all(signs <= 0, axis=0)


def blob(h: int, w: int, rng: np.random.Generator, cy: float, cx: float, r: float) -> np.ndarray:
    """An irregular blob: a union of a few overlapping discs around a centre."""
    y, x = _centres(h, w)
    out = np.zeros((h, w), dtype=bool)
    for _ in range(rng.integers(3, 6)):
        oy, ox = rng.normal(0, r / 2, size=2)
        rr = r * rng.uniform(0.4, 0.8)
        out |= (y - cy - oy) ** 2 + (x - cx - ox) ** 2 <= rr**2
    return out


def scattered(h: int, w: int, seed: int, target: float, r_min: float, r_max: float) -> np.ndarray:
    """Ellipses, triangles and blobs dropped at random until `target` of the cells is blocked."""
    rng = np.random.default_rng(seed)
    blocked = np.zeros((h, w), dtype=bool)
    while blocked.mean() < target:
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        r = rng.uniform(r_min, r_max)
        kind = rng.integers(3)
        if kind == 0:
            shape = ellipse(h, w, cy, cx, r, r * rng.uniform(0.4, 1.0), rng.uniform(0, np.pi))
        elif kind == 1:
            ang = rng.uniform(0, 2 * np.pi) + np.array([0, 2.1, 4.2]) + rng.uniform(-0.3, 0.3, 3)
            shape = triangle(h, w, np.stack([cy + r * np.sin(ang), cx + r * np.cos(ang)], axis=1))
        else:
            shape = blob(h, w, rng, cy, cx, r)
        blocked |= shape
    return blocked


def train_map(seed: int = 1) -> np.ndarray:
    """The training map (about 75x75): many small scattered obstacles, about 10% blocked."""
    return scattered(75, 75, seed, target=0.10, r_min=1.5, r_max=3.5)


def shapes_map(seed: int = 2) -> np.ndarray:
    """An unseen map (100x100) with fewer, larger shapes."""
    return scattered(100, 100, seed, target=0.14, r_min=5.0, r_max=10.0)


def corridor_map(size: int = 75, width: int = 10) -> np.ndarray:
    """An unseen map: two large blocks leave a Z-shaped corridor `width` cells wide (about 60% blocked)."""
    y, x = _centres(size, size)
    top = (y >= 2) & (y < 2 + width) & (x >= 2) & (x < size - 2)
    bottom = (y >= size - 2 - width) & (y < size - 2) & (x >= 2) & (x < size - 2)
    # the diagonal runs from the top band's right end to the bottom band's left end
    y0, x0, y1, x1 = 2 + width / 2, size - 2 - width / 2, size - 2 - width / 2, 2 + width / 2
    t = np.clip(((y - y0) * (y1 - y0) + (x - x0) * (x1 - x0)) / ((y1 - y0) ** 2 + (x1 - x0) ** 2), 0, 1)
    diag = (y - y0 - t * (y1 - y0)) ** 2 + (x - x0 - t * (x1 - x0)) ** 2 <= (width / 2) ** 2
    return ~(top | bottom | diag)


def maze_map(seed: int = 3, cells: int = 8, corridor: int = 7, wall: int = 2) -> np.ndarray:
    """A perfect maze (depth-first carving) with corridors `corridor` cells wide and walls `wall` thick."""
    rng = np.random.default_rng(seed)
    pitch = corridor + wall
    size = cells * pitch + wall
    blocked = np.ones((size, size), dtype=bool)
    seen = np.zeros((cells, cells), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True

    def carve(i0: int, j0: int, i1: int, j1: int) -> None:
        blocked[wall + i0 * pitch: wall + i1 * pitch + corridor, wall + j0 * pitch: wall + j1 * pitch + corridor] = False

    carve(0, 0, 0, 0)
    while stack:
        i, j = stack[-1]
        nbrs = [(i + a, j + b) for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + a < cells and 0 <= j + b < cells and not seen[i + a, j + b]]
        if not nbrs:
            stack.pop()
            continue
        ni, nj = nbrs[rng.integers(len(nbrs))]
        seen[ni, nj] = True
        carve(min(i, ni), min(j, nj), max(i, ni), max(j, nj))
        stack.append((ni, nj))
    return blocked


def room_map(size: int = 16) -> np.ndarray:
    """A tiny test room: walls all round (the map border) and one square obstacle in the middle."""
    blocked = np.zeros((size, size), dtype=bool)
    c = size // 2
    blocked[c - 2:c + 1, c - 2:c + 1] = True
    return blocked


def rooms_map(h: int, w: int, seed: int) -> np.ndarray:
    """Rooms of random sizes on a grid, walls 1-2 cells thick, a door 3-6 wide in every inner wall, a few
    obstacles inside the rooms."""
    rng = np.random.default_rng(seed)
    blocked = np.zeros((h, w), dtype=bool)
    t = int(rng.integers(1, 3))

    def cuts(n: int) -> list[int]:
        out, x = [], int(rng.integers(12, 20))
        while x < n - 12:
            out.append(x)
            x += int(rng.integers(12, 22))
        return out

    rows, cols = cuts(h), cuts(w)
    r_edges, c_edges = [0] + rows + [h], [0] + cols + [w]
    for r in rows:
        blocked[r:r + t, :] = True
    for c in cols:
        blocked[:, c:c + t] = True
    for r in rows:  # a door in each wall segment between two rooms stacked vertically
        for a, b in zip(c_edges[:-1], c_edges[1:]):
            lo, hi = a + t + 1, b - 7
            if hi > lo:
                d = int(rng.integers(lo, hi))
                blocked[r:r + t, d:d + int(rng.integers(3, 7))] = False
    for c in cols:
        for a, b in zip(r_edges[:-1], r_edges[1:]):
            lo, hi = a + t + 1, b - 7
            if hi > lo:
                d = int(rng.integers(lo, hi))
                blocked[d:d + int(rng.integers(3, 7)), c:c + t] = False
    clutter = scattered(h, w, seed + 7, target=rng.uniform(0.0, 0.04), r_min=1.0, r_max=2.5)
    return blocked | clutter


def corridors_map(h: int, w: int, seed: int) -> np.ndarray:
    """Solid rock with corridors 7-10 wide carved between random waypoints (L-shaped legs)."""
    rng = np.random.default_rng(seed)
    blocked = np.ones((h, w), dtype=bool)
    width = int(rng.integers(7, 11))
    pts = [(int(rng.integers(1, h - width)), int(rng.integers(1, w - width))) for _ in range(int(rng.integers(4, 8)))]
    for (r0, c0), (r1, c1) in zip(pts[:-1], pts[1:]):
        if rng.random() < 0.5:
            r0, c0, r1, c1 = r1, c1, r0, c0
        blocked[min(r0, r1):max(r0, r1) + width, c0:c0 + width] = False
        blocked[r1:r1 + width, min(c0, c1):max(c0, c1) + width] = False
    return blocked


def traps_map(h: int, w: int, seed: int) -> np.ndarray:
    """U-shaped traps (three sides of a rectangle, random orientation) among sparse clutter."""
    rng = np.random.default_rng(seed)
    blocked = scattered(h, w, seed + 11, target=rng.uniform(0.0, 0.05), r_min=1.0, r_max=2.5)
    for _ in range(int(rng.integers(2, 5))):
        sh, sw = int(rng.integers(10, 22)), int(rng.integers(10, 22))
        r, c, t = int(rng.integers(0, h - sh)), int(rng.integers(0, w - sw)), int(rng.integers(1, 3))
        u = np.zeros((sh, sw), dtype=bool)
        u[:t, :] = u[:, :t] = u[:, -t:] = True
        blocked[r:r + sh, c:c + sw] |= np.rot90(u, int(rng.integers(4))) if sh == sw else np.flip(u, int(rng.integers(2)))
    return blocked


def procedural_map(size: int, seed: int) -> tuple[str, np.ndarray]:
    """One generated map of about `size` x `size`; its kind cycles with the seed:
    scattered shapes (5-25% blocked), rooms with doors, corridors, U-traps, mazes (corridors 7-9 wide)."""
    rng = np.random.default_rng([seed, 1])
    kind = seed % 5
    if kind == 0:
        r_min = rng.uniform(1.0, 3.0)
        return "scattered", scattered(size, size, seed, rng.uniform(0.05, 0.25), r_min, r_min + rng.uniform(1.0, 6.0))
    if kind == 1:
        return "rooms", rooms_map(size, size, seed)
    if kind == 2:
        return "corridors", corridors_map(size, size, seed)
    if kind == 3:
        return "traps", traps_map(size, size, seed)
    corridor, wall = int(rng.integers(7, 10)), int(rng.integers(1, 4))
    return "maze", sized_maze(size, seed, corridor, wall)


def sized_maze(size: int, seed: int, corridor: int, wall: int) -> np.ndarray:
    """`maze_map` with as many cells as fit in about `size` x `size` (at least 2 x 2)."""
    return maze_map(seed, max(2, (size - wall) // (corridor + wall)), corridor, wall)


NARROW_SEED = 90_000  # the narrow mazes' seeds start here, apart from the procedural maps'


def narrow_maze_map(size: int, seed: int) -> np.ndarray:
    """A maze of about `size` x `size` with corridors 6 cells wide, narrower than `procedural_map`'s, and
    walls 1 or 2 thick as the seed is even or odd."""
    return sized_maze(size, seed, 6, 1 + seed % 2)


def utrap_map(size: int = 60) -> np.ndarray:
    """A held-out map: one deep U-shaped trap open away from the far side, walls 2 thick."""
    blocked = np.zeros((size, size), dtype=bool)
    a, b = size // 4, 3 * size // 4
    blocked[a:a + 2, a:b] = True
    blocked[a:b, a:a + 2] = True
    blocked[a:b, b - 2:b] = True
    return blocked


def warehouse_map(size: int = 256, seed: int = 5, shelf: tuple[int, int] = (2, 10), aisle: int = 3, gap: int = 4,
                  cross_every: int = 6, cross: int = 6, dock: int = 16, missing: float = 0.1) -> np.ndarray:
    """A warehouse floor: rows of `shelf` (rows x columns) blocks with `aisle`-cell aisles between the
    rows and `gap`-cell gaps between the blocks, a `cross`-cell cross aisle after every `cross_every`
    rows, a free loading dock of `dock` columns on the left, a fraction `missing` of the blocks left out."""
    rng = np.random.default_rng(seed)
    blocked = np.zeros((size, size), bool)
    blocked[0], blocked[-1], blocked[:, 0], blocked[:, -1] = True, True, True, True
    sh, sw = shelf
    r, row = 1 + aisle, 0
    while r + sh < size - aisle:
        c = dock
        while c + sw < size - gap:
            if rng.random() >= missing:
                blocked[r:r + sh, c:c + sw] = True
            c += sw + gap
        row += 1
        r += sh + aisle + (cross - aisle if row % cross_every == 0 else 0)
    return blocked


HELDOUT_SEED = 1_000_000  # validation and held-out maps use seeds from here on; training banks use seeds below it

MAPS = {
    "train.png": train_map,
    "shapes.png": shapes_map,
    "corridor.png": corridor_map,
    "maze2.png": maze_map,
    "room16.png": room_map,
    "warehouse.png": warehouse_map,  # the fleets' big map
    # validation maps: used to choose settings of the geodesic agent (never trained on)
    "validation/clutter.png": lambda: scattered(80, 80, HELDOUT_SEED, target=0.18, r_min=1.5, r_max=4.0),
    "validation/rooms.png": lambda: rooms_map(80, 80, HELDOUT_SEED + 1),
    "validation/corridors.png": lambda: corridors_map(80, 80, HELDOUT_SEED + 2),
    "validation/maze3.png": lambda: maze_map(HELDOUT_SEED + 3, cells=8, corridor=8, wall=2),
    "validation/utrap.png": utrap_map,
    # held-out maps: never used for training, tuning or any decision; only for the final results
    "heldout/clutter.png": lambda: scattered(90, 90, HELDOUT_SEED + 10, target=0.15, r_min=2.0, r_max=5.0),
    "heldout/rooms.png": lambda: rooms_map(90, 90, HELDOUT_SEED + 11),
    "heldout/corridors.png": lambda: corridors_map(90, 90, HELDOUT_SEED + 12),
    "heldout/maze.png": lambda: maze_map(HELDOUT_SEED + 13, cells=7, corridor=9, wall=3),
    "heldout/traps.png": lambda: traps_map(90, 90, HELDOUT_SEED + 14),
}


def save_png(blocked: np.ndarray, path: str) -> None:
    """Write a map as an 8-bit grayscale PNG: black = untraversable, white = free."""
    Image.fromarray(np.where(blocked, 0, 255).astype(np.uint8)).save(path)


def main(out_dir: str) -> None:
    """Write every map of `MAPS` into `out_dir`."""
    os.makedirs(out_dir, exist_ok=True)
    for name, fn in MAPS.items():
        blocked = fn()
        os.makedirs(os.path.dirname(os.path.join(out_dir, name)), exist_ok=True)
        save_png(blocked, os.path.join(out_dir, name))
        print(f"{name}: {blocked.shape[0]}x{blocked.shape[1]}, {blocked.mean():.1%} blocked")


def cli(argv: list[str] | None = None) -> int:
    """`python -m jaxnav.maps.mapgen [FOLDER]`: write the project's maps (default: maps/)."""
    p = argparse.ArgumentParser(prog="python -m jaxnav.maps.mapgen", description=cli.__doc__)
    p.add_argument("folder", nargs="?", default="maps", help="where to write them (default: %(default)s)")
    ns = p.parse_args(argv)
    if os.path.exists(ns.folder) and not os.path.isdir(ns.folder):
        print(f"error: {ns.folder}: exists and is not a folder", file=sys.stderr)
        return 2
    main(ns.folder)
    return 0


if __name__ == "__main__":
    sys.exit(cli())
