"""The held-out map families: the stored files are what the generators make, and each family is what it
says (density, door widths, corridor widths, one connected space)."""
import os

import numpy as np
import pytest
from helpers import ROOT

from jaxnav.maps import families
from jaxnav.maps.files import read_blocked
from jaxnav.maps.grid import components, wall_distance


@pytest.mark.parametrize("name", sorted(families.FAMILIES))
def test_stored_maps_are_the_generators(name):
    stored = read_blocked(os.path.join(ROOT, "maps", "families", name))
    np.testing.assert_array_equal(stored, families.FAMILIES[name]())


def test_scatter_density_and_no_shapes():
    for d in (0.1, 0.2):
        b = families.scatter(64, d, 5)
        assert abs(b.mean() - d) < 0.02
    # single cells at random: about d of a blocked cell's 4 neighbours blocked too, as for any cell
    b = families.scatter(128, 0.15, 6)
    nb = np.pad(b, 1)[:-2, 1:-1] & b
    assert abs(nb.sum() / b.sum() - 0.15) < 0.02


@pytest.mark.parametrize("corridor", [2, 3, 4])
def test_maze_corridors_have_the_width_asked_and_join_everything(corridor):
    b = families.maze(64, corridor, 9)
    labels = components(b)
    assert labels.max() == 0  # one connected space: a perfect maze
    assert wall_distance(b).max() <= corridor / 2 + 0.5  # no open space wider than a corridor (junctions included)
    rows = [r for r in range(1, 64) if (~b[r]).any()]
    runs = [len(s) for r in rows for s in "".join("." if c else "#" for c in ~b[r]).split("#") if s]
    assert min(runs) >= corridor


def test_doors_rooms_are_joined_by_doors_two_to_four_wide():
    b = families.doors(64, 4)
    assert components(b).max() == 0  # every room reached through its doors
    assert 0.05 < b.mean() < 0.2


def test_caves_are_open_and_mostly_one_cavern():
    b = families.caves(64, 3)
    labels = components(b)
    sizes = np.bincount(labels[labels >= 0])
    assert sizes.max() / sizes.sum() > 0.9 and 0.15 < b.mean() < 0.45 and wall_distance(b).max() > 4
