"""Measure the learning tests' margins: each test's per-seed statistic over many seeds, compiled as the suite
compiles (conftest.py's XLA flags; JAXNAV_TEST_XLA_FLAGS= for a user's compile). The tests' docstrings
quote what this printed under both compiler settings:

    python tests/learning_margins.py --seeds 16
    JAXNAV_XLA_DEFAULTS=1 python tests/learning_margins.py --seeds 16

`--only room` (or `trap`, `straight`, `obstacles`, `robot`, `fleet`) measures one test. `XLA_FLAGS=--xla_cpu_max_isa=AVX2` in
front of either holds XLA's generated code to AVX2, as on a CPU without AVX-512."""
import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [HERE] + [os.path.join(HERE, sub) for sub in ("train", "env")]  # the learning tests' folders
from conftest import MAPS, set_suite_xla_flags  # noqa: E402

set_suite_xla_flags()  # before JAX starts
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import test_bank  # noqa: E402
import test_fleet_learning  # noqa: E402
import test_obstacles  # noqa: E402
import test_robot_learning  # noqa: E402
import test_trainer  # noqa: E402

from jaxnav.maps.grid import load_map  # noqa: E402


def room(seeds):
    rates = test_trainer.room_success(load_map(os.path.join(MAPS, "room16.png"), min_goal_dist=4.0), seeds)
    return f"greedy success per seed {np.round(rates, 3)}; median {np.median(rates):.3f}"


def trap(seeds, guidance="geodesic"):
    rates = test_bank.trap_success(guidance, seeds)
    escaped = f"{np.sum(rates >= test_bank.ESCAPED)} of {len(rates)}"
    return f"{guidance}: trap success per seed {np.round(rates, 3)}; >= {test_bank.ESCAPED}: {escaped}"


def obstacles(seeds):
    learned, followed = test_obstacles.obstacle_collisions(seeds)
    return (f"collision rate per seed {np.round(learned, 3)} (median {np.median(learned):.3f}, max "
            f"{learned.max():.3f}); follower {followed:.3f}")


def robot(seeds):
    rates = test_robot_learning.robot_success(os.path.join(MAPS, "room16.png"), seeds)
    return f"diff-drive robot: greedy success per seed {np.round(rates, 3)}; median {np.median(rates):.3f}"


def fleet(seeds):
    success, collided = test_fleet_learning.fleet_rates(seeds)
    return (f"fleet of 3: success per seed {np.round(success, 3)}; median {np.median(success):.3f}; collisions per "
            f"seed {np.round(collided, 3)}; median {np.median(collided):.3f}")


MEASURES = {"fleet": fleet, "robot": robot, "room": room, "trap": trap, "straight": lambda s: trap(s, "euclidean"),
            "obstacles": obstacles}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16, help="seeds 0 .. N-1, trained vmapped in one program")
    ap.add_argument("--only", choices=sorted(MEASURES), action="append", help="one test (repeatable)")
    args = ap.parse_args()
    from helpers import learning_options
    settings = (f"XLA_FLAGS={os.environ['XLA_FLAGS']!r} JAXNAV_XLA_DEFAULTS={os.environ.get('JAXNAV_XLA_DEFAULTS', '')!r}"
                f" learning programs' options {learning_options()}")
    print(settings, flush=True)
    for name in args.only or list(MEASURES):
        t = time.perf_counter()
        line = MEASURES[name](tuple(range(args.seeds)))
        print(f"{name} ({time.perf_counter() - t:.0f} s): {line}", flush=True)


if __name__ == "__main__":
    main()
