"""A fleet of three robots with bodies learns an open room among copies of itself: the fleet's learning test."""
import dataclasses

import jax
import numpy as np
import pytest
from helpers import learning_jit
from test_trainer import LEARN, keys

from jaxnav.control import fleet_rollout
from jaxnav.env import fleet, nav
from jaxnav.env.robot import Robot
from jaxnav.learn import ddpg
from jaxnav.maps.grid import build_map
from jaxnav.train import trainer

FLEET = dataclasses.replace(LEARN, agents=3, robot_radius=0.5, num_envs=32, total_steps=96 * 800)


def open_room(size=20):
    blocked = np.zeros((size, size), bool)
    blocked[0], blocked[-1], blocked[:, 0], blocked[:, -1] = True, True, True, True
    return build_map(blocked, name="open", min_clearance=1.5, min_goal_dist=6.0, body=FLEET.robot_radius)


def fleet_rates(seeds) -> tuple[np.ndarray, np.ndarray]:
    """Per seed (vmapped in one program, 48,000 robot steps each): the target actor's greedy success and
    collision rates over 100 fresh episodic fleets of three in the room."""
    m = open_room()
    env = nav.make_params(m, robot=Robot(radius=FLEET.robot_radius), max_steps=FLEET.max_steps)
    fp = fleet.make_fleet_params(env, [m], FLEET.agents)
    ts, _ = learning_jit(jax.vmap(trainer.make_train(FLEET, fp)))(keys(*seeds))
    act = ddpg.greedy_act(ddpg.make_networks(FLEET.learner))
    starts = fleet_rollout.starts(jax.random.PRNGKey(99), fp, 100)
    run_one = lambda p: fleet_rollout.run(act, p, fp, starts, jax.random.PRNGKey(98))[0]
    ep = learning_jit(jax.vmap(run_one))(ts.learner.actor_target)
    return np.asarray(ep.success).mean(axis=1), np.asarray(ep.collided).mean(axis=1)


@pytest.mark.slow
def test_a_fleet_learns_to_reach_its_goals_among_copies_of_itself():
    """Two seeds vmapped; their mean success >= 75% of robots and mean collisions <= 15%.

    Measured with `tests/learning_margins.py --only fleet --seeds 16` on a 2-core AMD EPYC, as the suite
    compiles: with the project's compiler options success 82.7-100% per seed (median 98.2%) and
    collisions 0-6.7% (median 1.3%); under JAXNAV_XLA_DEFAULTS=1 success 91.3-100% (median 98.0%) and
    collisions 0-6.0% (median 1.0%). The worst two seeds of either setting average 84.2% success and 6.4%
    collisions; no seed of the 32 came within 7 points of 75% or of 15%."""
    success, collided = fleet_rates((0, 1))
    assert np.mean(success) >= 0.75, f"success per seed {np.round(success, 3)}"
    assert np.mean(collided) <= 0.15, f"collisions per seed {np.round(collided, 3)}"
