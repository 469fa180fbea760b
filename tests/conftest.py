"""Shared fixtures: maps and compiled functions are built once per module."""
import os
import shutil
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # tests/helpers.py

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAPS = os.path.join(ROOT, "maps")


@pytest.fixture(scope="session")
def train_map():
    from jaxnav.maps import load_map
    return load_map(os.path.join(MAPS, "train.png"))


@pytest.fixture(scope="session")
def room_map():
    from jaxnav.maps import load_map
    return load_map(os.path.join(MAPS, "room16.png"), min_goal_dist=4.0)


@pytest.fixture(scope="session", autouse=True)
def compilation_cache():
    """The CLI tests' persistent compilation cache lives for one test session (per worker)."""
    yield
    from helpers import CACHE
    shutil.rmtree(CACHE, ignore_errors=True)
