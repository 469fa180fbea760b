"""The baseline controllers on hand-made cases: full-speed following, replanning around what moves."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import reset

from jaxnav.control import controllers, rollout
from jaxnav.env import nav, obstacles
from jaxnav.maps import geodesic, mapgen
from jaxnav.maps.grid import build_map

OPEN = np.zeros((21, 21), bool)


def test_full_speed_reaches_the_edge_of_the_action_box():
    got = controllers.full_speed(jnp.array([[0.3, 0.1], [-0.2, 0.4], [0.0, 0.0]]))
    np.testing.assert_allclose(got, [[1.0, 1 / 3], [-0.5, 1.0], [0.0, 0.0]], rtol=1e-6)


def episodes(blocked, start, goal, centres, guidance="euclidean", max_steps=60):
    """Params and one start state with obstacles that stand still at `centres` ([K, 2])."""
    m = build_map(blocked, name="hand", min_goal_dist=4.0, min_clearance=1.0)
    k = len(centres)
    cells = np.array([[*np.floor(start), *np.floor(goal)]], np.int32)
    params = nav.make_bank_params([m], [cells], guidance=guidance, discs=k, max_steps=max_steps)
    c = jnp.asarray(np.reshape(centres, (k, 2)), jnp.float32)
    o = obstacles.Obstacles(pos=c[None], vel=jnp.zeros((1, k, 2)), prev=c[None])
    state = nav.EnvState(pos=jnp.asarray([start], jnp.float32), goal=jnp.asarray([goal], jnp.float32),
                         time=jnp.zeros(1, jnp.int32), slot=params.map.pair_slot[:1], obstacles=o)
    return m, params, state


def run(ctrl, params, state):
    """One greedy episode, as one compiled program (eagerly its set-up would compile op by op)."""
    go = jax.jit(lambda cp, p, s: rollout.run_greedy(ctrl.act, cp, p, jax.random.PRNGKey(0), 1, starts=s))
    return go(ctrl.params, params, state)


@pytest.mark.slow
def test_follow_hits_a_standing_obstacle_that_replanning_goes_round():
    # the obstacle stands on the straight line from the start to the goal
    m, params, state = episodes(OPEN, (10.5, 2.5), (10.5, 18.5), [(10.5, 10.5)])
    ep = run(controllers.follow(), params, state)
    assert bool(ep.collided[0]) and not bool(ep.success[0])
    for window in (0, 6):
        ep = run(controllers.replan(params, m.blocked, state.goal, window=window), params, state)
        assert bool(ep.success[0]) and not bool(ep.collided[0]), f"window {window}"
        assert int(ep.length[0]) <= 20  # 16 cells at up to 1.41 a step, with a detour round the disc


def test_foreseen_cells_are_those_a_disc_covers_while_the_agent_could_be_there():
    feet = jnp.zeros((6, 1, 3), bool).at[3, 0, :].set(True)  # a disc covers all three cells at step 3 only
    arrival = jnp.array([[0.0, 3.0, 10.0]])  # reached at once; in 2-3 steps; after the horizon (5)
    np.testing.assert_array_equal(controllers.foreseen(feet, arrival), [[False, True, False]])
    np.testing.assert_array_equal(controllers.foreseen(feet.at[1].set(True), arrival), [[True, True, False]])
    assert not bool(controllers.foreseen(feet, jnp.full((1, 3), jnp.inf)).any())  # unreachable: the static plan's


@pytest.mark.slow
def test_foreseeing_replanner_lets_a_crossing_disc_pass_that_the_current_one_meets():
    """A disc crosses the agent's straight route half a cell a step: planning on where it is now, the
    replanner walks into it (step 9); foreseeing its course over 8 steps, it goes round it at once (the
    outcome holds for disc starts 0.15 cells around this one, both compiler settings)."""
    m, params, state = episodes(OPEN, (10.5, 2.5), (10.5, 18.5), [(5.42, 9.47)])
    o = state.obstacles
    state = state.replace(obstacles=obstacles.Obstacles(pos=o.pos, vel=jnp.array([[[0.5, 0.0]]]), prev=o.prev))
    ep = run(controllers.replan(params, m.blocked, state.goal, window=6), params, state)
    assert bool(ep.collided[0]) and int(ep.length[0]) == 9
    for window in (0, 6):
        ep = run(controllers.replan(params, m.blocked, state.goal, window=window, horizon=8), params, state)
        assert bool(ep.success[0]) and int(ep.length[0]) <= 18, f"window {window}"
    with pytest.raises(ValueError, match="horizon"):
        controllers.replan(params, m.blocked, state.goal, horizon=-1)


@pytest.mark.slow
def test_replan_leaves_a_u_trap_that_straight_line_following_cannot():
    blocked = mapgen.utrap_map(24)
    far = [(1.5, 1.5)]  # one obstacle, standing in a corner far from the route
    m, params, state = episodes(blocked, (14.5, 12.5), (3.5, 12.5), far, max_steps=100)
    assert not bool(run(controllers.follow(), params, state).success[0])  # pushes into the U's closed top
    ep = run(controllers.replan(params, m.blocked, state.goal), params, state)
    assert bool(ep.success[0]) and int(ep.length[0]) < 60
    # with geodesic guidance the follower gets out too: the guidance is the planner's static plan
    m, params, state = episodes(blocked, (14.5, 12.5), (3.5, 12.5), far, guidance="geodesic", max_steps=100)
    assert bool(run(controllers.follow(), params, state).success[0])


def test_replan_without_obstacles_plans_once_on_the_static_map():
    m = build_map(mapgen.utrap_map(24), name="utrap", min_goal_dist=4.0, min_clearance=1.0)
    params = nav.make_params(m, max_steps=100)
    starts = reset(jax.random.PRNGKey(0), params, 32)[1]
    ctrl = controllers.replan(params, m.blocked, starts.goal)
    cells = np.unique(np.floor(np.asarray(starts.goal)).astype(int), axis=0)
    assert ctrl.params.static_fields.shape[0] == len(cells)  # one field per distinct goal cell
    ep = run(ctrl, params, starts)
    assert np.all(ep.success)


def test_next_cell_follows_the_field_and_reports_no_path():
    blocked = np.zeros((5, 5), bool)
    blocked[1:4, 2] = True  # a wall in the middle column, open at the top and bottom rows
    field = geodesic.distance_field(jnp.asarray(blocked), jnp.array([2, 4]))
    step, ok = controllers.next_cell(jnp.asarray(blocked), field, jnp.array([2, 0]))
    assert bool(ok) and abs(int(step[0])) == 1  # round the wall: up or down first, not into it
    _, ok = controllers.next_cell(jnp.asarray(blocked), jnp.full((5, 5), jnp.inf), jnp.array([2, 0]))
    assert not bool(ok)


def test_decision_time_is_measured():
    m, params, state = episodes(OPEN, (10.5, 2.5), (10.5, 18.5), [(10.5, 10.5)])
    for ctrl in (controllers.follow(), controllers.replan(params, m.blocked, state.goal)):
        assert 0 < controllers.timing(ctrl, params, state, repeats=2) < 10


def test_the_replanner_plans_on_one_map_only(room_map):
    bank = nav.make_bank_params([room_map, room_map], [room_map.pairs, room_map.pairs])
    with pytest.raises(ValueError, match="one map"):
        controllers.replan(bank, room_map.blocked, np.zeros((1, 2)))
