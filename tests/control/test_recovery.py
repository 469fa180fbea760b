"""The recovery behaviour: its progress checker, its waypoint against the plan's next cell, and a robot
that a policy pushes against a wall, stuck under the shield, and on its way again with the recovery."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.control import controllers, recovery, rollout, shield
from jaxnav.env import nav
from jaxnav.env.robot import Robot
from jaxnav.maps import geodesic
from jaxnav.maps.grid import build_map

ROOM = np.zeros((21, 21), bool)
ROOM[:, 15:] = True  # a wall from column 15 on
ROOM[5:15, 8] = True  # and a short one in the open, for the plan to go round


def test_no_progress_for_patience_steps_starts_the_behaviour_for_as_long():
    still, moving = np.array([3.0, 3.0]), np.array([3.0, 3.0])
    m = recovery.start(nav.EnvState(pos=jnp.asarray([still, moving]), goal=None, time=None, slot=None,
                                    obstacles=None))
    lefts = []
    for _ in range(12):
        moving = moving + np.array([0.0, 1.0])  # a cell a step: progress every step
        m = recovery.check(m, jnp.asarray([still, moving]), patience=4)
        lefts.append(np.asarray(m.left).tolist())
    assert [a for a, _ in lefts] == [0, 0, 0, 4, 3, 2, 1, 0, 0, 0, 0, 4]  # counted anew once it ends
    assert all(b == 0 for _, b in lefts)


def test_a_move_shorter_than_the_radius_is_no_progress():
    m = recovery.Progress(anchor=jnp.zeros((1, 2)), still=jnp.array([2]), left=jnp.array([0]))
    near = recovery.check(m, jnp.array([[0.6, 0.7]]), patience=3)  # 0.92 cells from the anchor
    assert int(near.left[0]) == 3 and np.allclose(near.anchor, m.anchor + jnp.array([0.6, 0.7]))  # stuck: re-anchored
    far = recovery.check(m, jnp.array([[0.6, 0.8]]), patience=3)  # 1.0 cell
    assert int(far.left[0]) == 0 and int(far.still[0]) == 0


def planned(pairs, robot=Robot(radius=0.5)):
    """The room's params under geodesic guidance to the goals of `pairs` (cells, [n, 4])."""
    m = build_map(ROOM, name="room", min_goal_dist=2.0, min_clearance=1.0, max_pairs=1)
    return m, nav.make_bank_params([m], [np.asarray(pairs, np.int32)], guidance="geodesic", robot=robot, max_steps=60)


def test_the_waypoint_is_the_centre_of_the_plans_next_cell_from_anywhere_in_a_cell():
    m, params = planned([[2, 2, 10, 3]])  # the goal behind the short wall
    p = recovery.plan_of(params)
    rng = np.random.default_rng(0)
    slot = 0
    pad = geodesic.FIELD_PAD
    field = np.asarray(params.map.fields[slot])[pad:-pad, pad:-pad]
    goal = jnp.array([10.5, 3.5])
    blocked = jnp.asarray(field >= geodesic.BIG / 2)
    checked = 0
    for cell in np.argwhere(field < geodesic.BIG / 2):
        if np.all(np.abs(cell - np.floor(np.asarray(goal))) <= 1):
            continue  # beside the goal the waypoint is the goal itself
        pos = jnp.asarray(cell + rng.uniform(0.05, 0.95, 2), jnp.float32)
        s = nav.EnvState(pos=pos, goal=goal, time=0, slot=jnp.int32(slot), obstacles=None)
        target, ok = waypoint(p, s)
        step, exists = controllers.next_cell(blocked, jnp.asarray(field), jnp.asarray(cell))  # on the whole field
        assert bool(ok) == bool(exists)
        np.testing.assert_allclose(target, cell + np.asarray(step) + 0.5)
        assert field[tuple(cell + np.asarray(step))] < field[tuple(cell)]  # downhill, as the plan goes
        checked += 1
    assert checked > 100


waypoint = jax.jit(recovery.waypoint)


def pusher(action):
    """A controller that always asks for `action`: a policy stuck against a wall."""
    return controllers.Controller("push", lambda p, obs, state: jnp.broadcast_to(p, state.pos.shape), jnp.asarray(action))


@pytest.mark.slow
def test_a_robot_pushed_against_a_wall_stays_there_under_the_shield_and_recovers_with_it():
    # the pusher drives into the corner of the wall at column 15 and the map's last row; the goal lies 5 cells back
    m, params = planned([[19, 13, 15, 10]])
    starts = nav.states_at(jax.random.PRNGKey(0), jnp.asarray([[19.5, 13.5]]), jnp.asarray([[15.5, 10.5]]), params)
    outcomes = {}
    for recover in (0, 8):
        ctrl = shield.wrap(pusher([1.0, 1.0]), shield.make(params, shield.ShieldSpec(recover=recover)))
        run = jax.jit(lambda p, s: rollout.record(ctrl.act, p, params, jax.random.PRNGKey(0), 0, 60, s, ctrl.init))
        ep, paths, *_ = run(ctrl.params, starts)
        outcomes[recover] = (bool(ep.success[0]), np.asarray(paths[: int(ep.length[0]) + 1, 0]))
    stuck, path = outcomes[0]
    assert not stuck and np.ptp(path[-30:], axis=0).max() < recovery.RADIUS  # no progress to the end
    assert outcomes[8][0]  # the recovery's steps to the plan's cells reach the goal
