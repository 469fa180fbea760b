"""Shared fixtures: maps and compiled functions are built once per module."""
import os
import shutil
import sys
import tempfile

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


def pytest_configure(config):
    """One persistent compilation cache for the whole test session, shared by both workers, their
    subprocesses and the tests in them: a program compiled twice (the same HLO from two tests, or a run
    and its resume) is compiled once. Made by the first process (the controller) and removed by it."""
    if "JAXNAV_TEST_CACHE" not in os.environ:
        os.environ["JAXNAV_TEST_CACHE"] = tempfile.mkdtemp(prefix="jaxnav-test-xla-cache-")
        config.jaxnav_cache_owner = True
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.environ["JAXNAV_TEST_CACHE"])


def pytest_unconfigure(config):
    if getattr(config, "jaxnav_cache_owner", False):
        shutil.rmtree(os.environ.pop("JAXNAV_TEST_CACHE"), ignore_errors=True)


# The test files by the time they take (worker-seconds on a 2-core Intel Xeon, the heaviest first): the two
# workers take whole files in this order, so the longest start first and neither waits alone at the end
# (longest-processing-time-first). Files not named here follow in their usual order.
HEAVIEST_FIRST = ["test_obstacles.py", "test_parallel.py", "test_bank.py", "test_cli_bank.py", "test_cli.py",
                  "test_bench.py", "test_trainer.py", "test_hosts.py", "test_controllers.py", "test_policy.py",
                  "test_env.py", "test_adapters.py", "test_learner.py"]  # 117, 86, 84, 80, 80, 75, 68, 43, 41, 22, 23, 21, 19 s


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVIEST_FIRST)}
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))  # stable: order kept within files
