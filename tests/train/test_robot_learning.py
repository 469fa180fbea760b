"""A diff-drive robot with a body learns the tiny room: the robot's learning test."""
import dataclasses
import os

import jax
import numpy as np
import pytest
from conftest import MAPS
from helpers import learning_jit
from test_trainer import LEARN, keys

from jaxnav.control import rollout
from jaxnav.env import nav
from jaxnav.learn import ddpg
from jaxnav.maps.grid import load_map
from jaxnav.train import trainer

ROBOT = dataclasses.replace(LEARN, robot_drive="diff", robot_radius=0.3, total_steps=64 * 800)


def robot_success(room_path: str, seeds) -> np.ndarray:
    """Per seed (vmapped in one program, 51,200 steps each): the target actor's greedy success on 500 fresh
    pairs of the room, driving a diff-drive robot of radius 0.3 (patch turned with it)."""
    m = load_map(room_path, min_goal_dist=4.0, body=ROBOT.robot_radius)
    params = nav.make_params(m, robot=ROBOT.robot, max_steps=100)
    ts, _ = learning_jit(jax.vmap(trainer.make_train(ROBOT, params)))(keys(*seeds))
    act = ddpg.greedy_act(ddpg.make_networks(ROBOT.learner))
    run_one = lambda p: rollout.run_greedy(act, p, params, jax.random.PRNGKey(99), 500).success
    return np.asarray(learning_jit(jax.vmap(run_one))(ts.learner.actor_target)).mean(axis=1)


@pytest.mark.slow
def test_a_diff_drive_robot_learns_the_tiny_room():
    """Two seeds vmapped; their mean target actor reaches >= 90% greedy success.

    Measured with `tests/learning_margins.py --only robot --seeds 16` on a 2-core AMD EPYC, as the suite
    compiles: all 16 seeds >= 99.6% with the project's compiler options (one at 99.6%, the rest 100%), all
    16 >= 99.6% under JAXNAV_XLA_DEFAULTS=1 (five at 99.6-99.8%). None of the 32 comes within 9 points of
    90%, nor would the mean of any two; this test's own seeds 0-2 gave 100% each (`--seeds 3`)."""
    rates = robot_success(os.path.join(MAPS, "room16.png"), (0, 1))
    assert np.median(rates) >= 0.9, f"greedy success per seed {np.round(rates, 3)} after training"
