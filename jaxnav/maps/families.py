"""Held-out map families: kinds of map that no training bank (`mapgen.procedural_map`) draws, for testing on
maps nobody tuned to. `python -m jaxnav.maps.families` writes them into maps/families/.

- scatter: single cells blocked uniformly at random (10-20%), no shapes;
- doors: rooms from a binary space partition, 1-cell walls, one door 2-4 cells wide in each;
- maze: mapgen's depth-first maze with corridors 2-4 cells wide and 1-cell walls (the bank's: 7-9 wide);
- caves: open, game-like caverns grown by a cellular automaton.

Each generator is a pure function of its seed; seeds from FAMILY_SEED on, apart from mapgen's.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from jaxnav.maps.mapgen import maze_map, save_png

FAMILY_SEED = 2_000_000


def scatter(size: int, density: float, seed: int) -> np.ndarray:
    """Each cell blocked with probability `density`."""
    return np.random.default_rng(seed).random((size, size)) < density


def doors(size: int, seed: int, smallest: int = 10) -> np.ndarray:
    """Rooms by binary space partition: split a room across its longer side (walls 1 cell) until rooms are
    under 2 x `smallest`, one door 2-4 cells wide in every wall."""
    rng = np.random.default_rng(seed)
    blocked = np.zeros((size, size), bool)

    def split(r0, r1, c0, c1):
        h, w = r1 - r0, c1 - c0
        if max(h, w) < 2 * smallest:
            return
        if h >= w:
            r = int(rng.integers(r0 + smallest // 2, r1 - smallest // 2))
            blocked[r, c0:c1] = True
            d = int(rng.integers(c0, max(c0 + 1, c1 - 4)))
            blocked[r, d:d + int(rng.integers(2, 5))] = False
            split(r0, r, c0, c1), split(r + 1, r1, c0, c1)
        else:
            c = int(rng.integers(c0 + smallest // 2, c1 - smallest // 2))
            blocked[r0:r1, c] = True
            d = int(rng.integers(r0, max(r0 + 1, r1 - 4)))
            blocked[d:d + int(rng.integers(2, 5)), c] = False
            split(r0, r1, c0, c), split(r0, r1, c + 1, c1)

    split(0, size, 0, size)
    return blocked


def maze(size: int, corridor: int, seed: int) -> np.ndarray:
    """`mapgen.maze_map`'s depth-first maze with corridors `corridor` cells wide and 1-cell walls, as many
    cells as fit in `size`, the rest rock (the training bank's mazes have corridors 7-9 wide)."""
    n = (size - 1) // (corridor + 1)
    inner = maze_map(seed, cells=n, corridor=corridor, wall=1)
    return np.pad(inner, ((0, size - inner.shape[0]), (0, size - inner.shape[1])), constant_values=True)


def caves(size: int, seed: int, fill: float = 0.42, rounds: int = 5) -> np.ndarray:
    """Caverns: random fill, then `rounds` of the 4-5 rule (a cell is rock when 5 or more of its 3x3
    block are rock), the border rock."""
    rng = np.random.default_rng(seed)
    rock = rng.random((size, size)) < fill
    for _ in range(rounds):
        p = np.pad(rock, 1, constant_values=True)
        count = sum(p[1 + di:1 + di + size, 1 + dj:1 + dj + size] for di in (-1, 0, 1) for dj in (-1, 0, 1))
        rock = count >= 5
    rock[0, :] = rock[-1, :] = rock[:, 0] = rock[:, -1] = True
    return rock


FAMILIES = {
    "scatter-10.png": lambda: scatter(64, 0.10, FAMILY_SEED),
    "scatter-20.png": lambda: scatter(64, 0.20, FAMILY_SEED + 1),
    "doors-a.png": lambda: doors(64, FAMILY_SEED + 2),
    "doors-b.png": lambda: doors(64, FAMILY_SEED + 3),
    "maze-2.png": lambda: maze(64, 2, FAMILY_SEED + 4),
    "maze-3.png": lambda: maze(64, 3, FAMILY_SEED + 5),
    "maze-4.png": lambda: maze(64, 4, FAMILY_SEED + 6),
    "caves-a.png": lambda: caves(64, FAMILY_SEED + 7),
    "caves-b.png": lambda: caves(64, FAMILY_SEED + 8),
}


def main(argv: list[str] | None = None) -> int:
    """`python -m jaxnav.maps.families [FOLDER]`: write the held-out families (default: maps/families)."""
    p = argparse.ArgumentParser(prog="python -m jaxnav.maps.families", description=main.__doc__)
    p.add_argument("folder", nargs="?", default=os.path.join("maps", "families"))
    folder = p.parse_args(argv).folder
    if os.path.exists(folder) and not os.path.isdir(folder):
        print(f"error: {folder} is a file, not a folder", file=sys.stderr)
        return 2
    os.makedirs(folder, exist_ok=True)
    for name, fn in FAMILIES.items():
        blocked = fn()
        save_png(blocked, os.path.join(folder, name))
        print(f"{name}: {blocked.shape[0]}x{blocked.shape[1]}, {blocked.mean():.1%} blocked")
    return 0


if __name__ == "__main__":
    sys.exit(main())
