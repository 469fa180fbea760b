"""The safety shield on adversarial cases: a disc aimed at the robot, a wall ahead at full speed, and
random states near walls and discs, each checked step run through the environment's exact step."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.control import shield
from jaxnav.env import drive, nav
from jaxnav.env.discs import Discs
from jaxnav.env.robot import Robot
from jaxnav.maps.grid import build_map

ROOM = np.zeros((21, 21), bool)
ROOM[:, 15:] = True  # a wall from column 15 on

ROBOTS = {"point": Robot(), "body": Robot(radius=0.5), "diff": Robot(drive="diff", radius=0.5)}


@functools.lru_cache  # the map's tables and a compiled reset, once per robot and disc count
def setup(kind, discs=1):
    robot = ROBOTS[kind]
    m = build_map(ROOM, name="room", min_goal_dist=2.0, min_clearance=1.0)
    params = nav.make_params(m, discs=Discs(count=discs, radius=1.0), robot=robot, max_steps=100)
    return params, jax.jit(lambda k: nav.reset(k, params)[1])(jax.random.PRNGKey(0))  # op by op: 15 s


def placed(state, pos, heading=0.0, centres=(), vel=()):
    """The state with the agent at `pos` (heading `heading`, at rest) and the discs at `centres` moving
    by `vel`."""
    c = jnp.asarray(np.reshape(centres, (-1, 2)), jnp.float32)
    v = jnp.asarray(np.reshape(vel, (-1, 2)), jnp.float32)
    d = None if state.drive is None else drive.still(heading)
    return state.replace(pos=jnp.asarray(pos, jnp.float32), drive=d,
                         obstacles=state.obstacles.replace(pos=c, vel=v, prev=c - v))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["point", "body", "diff"])
def test_a_disc_aimed_at_a_standing_robot_is_escaped(kind):
    params, s0 = setup(kind)
    sp = shield.make(params)
    rest = shield.brake(kind == "diff", False)
    state = placed(s0, (10.5, 5.5), np.pi / 2, [(10.5, 9.0)], [(0.0, -0.5)])  # the disc comes along the row
    step = jax.jit(lambda s, a: nav.step_env(s, a, params))
    guard = jax.jit(lambda s, a: shield.shield_one(sp, s, a))
    hit_unshielded = False
    s = state
    for _ in range(6):  # standing still, the robot is run over
        s, _, _, info = step(s, jnp.asarray(rest))
        hit_unshielded |= bool(info["collision"])
    assert hit_unshielded
    s, changed = state, []
    for _ in range(6):
        a, c = guard(s, jnp.asarray(rest))
        changed.append(bool(c))
        s, _, _, info = step(s, a)
        assert not bool(info["collision"]) and not bool(info["contact"])
    assert any(changed)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["point", "body", "diff"])
def test_a_wall_ahead_at_full_speed_is_never_touched(kind):
    params, s0 = setup(kind, discs=1)
    sp = shield.make(params)
    full = jnp.array([1.0, 0.0]) if kind == "diff" else jnp.array([0.0, 1.0])  # along +col, into the wall
    s = placed(s0, (10.5, 11.5), 0.0, [(2.0, 2.0)], [(0.0, 0.0)])
    step = jax.jit(lambda s, a: nav.step_env(s, a, params))
    guard = jax.jit(lambda s, a: shield.shield_one(sp, s, a))
    for _ in range(8):
        a, _ = guard(s, full)
        s, _, _, info = step(s, a)
        assert not bool(info["contact"])
    assert float(s.pos[1]) > 12.0  # it did drive on towards the wall before it stopped


def test_a_course_is_clear_up_to_its_first_unclear_sample():
    ok = lambda *b: shield.clear_for(jnp.asarray(b, bool))
    assert int(ok(True, True, False, True)) == 2
    assert int(ok(False, True)) == 0
    assert int(ok(True, True, True)) == 3


@pytest.mark.slow
def test_a_safe_action_in_the_open_passes_unchanged():
    params, s0 = setup("diff")
    sp = shield.make(params)
    s = placed(s0, (10.5, 5.5), 0.0, [(2.0, 2.0)], [(0.0, 0.0)])
    a = jnp.array([0.3, -0.4])
    out, changed = jax.jit(shield.shield_one)(sp, s, a)  # compiled: op by op it takes seconds
    assert not bool(changed)
    np.testing.assert_array_equal(out, a)


@pytest.mark.slow
@pytest.mark.parametrize("kind, extra", [(k, e) for k in ("point", "body", "diff") for e in ((), ("escapes",))]
                         + [("diff", ("escapes", "retreats"))])
def test_no_shielded_step_collides_when_a_safe_candidate_exists(kind, extra):
    # random states near the wall and three discs; random proposals. With escapes (and retreats) every state
    # safe without them stays so
    params, s0 = setup(kind, discs=3)
    spec = shield.ShieldSpec(**{name: True for name in extra})
    sp, plain = shield.make(params, spec), shield.make(params)
    rng = np.random.default_rng(7)
    n = 400
    pos = np.stack([rng.uniform(2, 18, n), rng.uniform(9, 14.2, n)], 1)
    centres = pos[:, None] + rng.uniform(-3.5, 3.5, (n, 3, 2))
    vel = rng.uniform(-0.5, 0.5, (n, 3, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    proposal = rng.uniform(-1, 1, (n, 2)).astype(np.float32)

    def one(p, c, v, h, a):
        s = placed(s0, p, h, c, v)
        s = s.replace(obstacles=s.obstacles.replace(pos=jnp.asarray(c, jnp.float32), vel=jnp.asarray(v, jnp.float32),
                                                     prev=jnp.asarray(c - v, jnp.float32)))
        started_clear = shield.clear(sp, s.pos[None], s.obstacles.pos[None])
        centres = shield.disc_courses(sp, s.obstacles, sp.horizon)  # the courses `safe` computes when not given
        any_safe = jnp.any(jax.vmap(lambda x: shield.safe(sp, s, x, centres))(sp.candidates))
        plain_safe = jnp.any(jax.vmap(lambda x: shield.safe(plain, s, x, centres))(sp.candidates))
        out, _ = shield.shield_one(sp, s, a)
        info = nav.step_env(s, out, params)[3]
        longest = jnp.max(jax.vmap(lambda x: shield.lasts(sp, s, x, centres))(sp.candidates))
        trapped = started_clear & ~any_safe
        kept_longest = shield.lasts(sp, s, out, centres) == longest
        plain_safe &= started_clear
        return started_clear & any_safe, info["collision"] | info["contact"], trapped, kept_longest, plain_safe

    f = jax.jit(jax.vmap(lambda p, c, v, h, a: one(p, c, v, h, a)))
    out = f(jnp.asarray(pos, jnp.float32), jnp.asarray(centres, jnp.float32), jnp.asarray(vel, jnp.float32),
            jnp.asarray(heading, jnp.float32), jnp.asarray(proposal))
    checked, bad, trapped, longest, plain = (np.asarray(x) for x in out)
    assert checked.sum() > 100  # most random states are ones the shield can act in
    assert not (checked & bad).any(), f"{int((checked & bad).sum())} shielded steps collided"
    assert not (plain & ~checked).any()  # escapes and retreats only add ways out
    if kind == "diff":  # a forward-only robot is often trapped here; a holonomic one finds a way out in every state
        assert trapped.any()  # and where no candidate is safe, it keeps clear longest
    assert longest[trapped].all(), f"{int((trapped & ~longest).sum())} trapped states did not get the longest-lasting action"



def test_retreats_turn_on_the_spot_then_drive_straight_on():
    r = shield.retreats(True, False, np.pi / 4, 7)  # forward-only: speed action -1 stands
    assert r.shape == (8, 7, 2)  # a half turn is 4 steps of pi/4, either way
    for seq in r:
        k = int(np.sum(seq[:, 0] == -1.0))
        assert 1 <= k <= 4 and np.all(seq[:k, 0] == -1.0) and np.all(np.abs(seq[:k, 1]) == 1.0)
        assert np.all(seq[:k, 1] == seq[0, 1]) and np.all(seq[k:] == (1.0, 0.0))
    assert shield.retreats(True, True, np.pi / 4, 2).shape == (4, 2, 2)  # no more turning steps than steps
    assert np.all(shield.retreats(True, True, np.pi / 2, 7)[:, 0, 0] == 0.0)  # a reversing robot stands at 0
    assert shield.retreats(False, False, 1.0, 5).shape == (8, 5, 2)  # holonomic: straight away, 8 ways


@functools.lru_cache
def corridor():
    """A forward-only diff-drive robot in a corridor 5 cells wide, facing a disc that comes down its middle."""
    blocked = np.ones((13, 60), bool)
    blocked[4:9, 1:59] = False
    m = build_map(blocked, name="corridor", min_goal_dist=2.0, min_clearance=1.0)
    params = nav.make_params(m, discs=Discs(count=1, radius=1.0), robot=ROBOTS["diff"], max_steps=100)
    s0 = jax.jit(lambda k: nav.reset(k, params)[1])(jax.random.PRNGKey(0))
    return params, placed(s0, (6.5, 30.5), 0.0, [(6.5, 34.5)], [(0.0, -0.5)])  # heading 0: along +col


@pytest.mark.slow
def test_a_retreat_is_the_safe_way_out_of_a_corridor_a_disc_comes_down():
    # holding an action or braking after the first step, every candidate is run over within 8 steps; turning
    # on the spot and then driving away is not, and the shielded robot never touches the disc or a wall
    params, state = corridor()
    spec = shield.ShieldSpec(horizon=8, margin=0.1)
    plain, sp = shield.make(params, spec), shield.make(params, dataclasses.replace(spec, retreats=True))
    safe = jax.jit(lambda p, a: jax.vmap(lambda x: shield.safe(p, state, x))(a))
    assert not np.asarray(safe(plain, plain.candidates)).any()
    assert np.asarray(safe(sp, sp.candidates)).any()
    step = jax.jit(lambda s, a: nav.step_env(s, a, params))
    guard = jax.jit(lambda s, a: shield.shield_one(sp, s, a))
    s = state
    for _ in range(20):
        a, _ = guard(s, jnp.array([1.0, 0.0]))  # the proposal: full speed at the disc
        s, _, _, info = step(s, a)
        assert not bool(info["collision"]) and not bool(info["contact"])
    assert float(s.pos[1]) < 25.0  # it drove away west


def test_a_prioritized_fleet_shield_sees_the_robot_before_it_move():
    """Two standing robots 3 cells apart each step towards the other. Each alone sees the other stand and
    passes its step (braking after it keeps clear), so together they collide; prioritized, robot 1 checks
    against robot 0's chosen step and turns away, and the pair keeps clear."""
    params, s0 = setup("body")
    sp = shield.make(params).replace(disc_grid=jnp.zeros((1, 1), jnp.float32))  # a fleet's others: no bounce
    a, b = (10.5, 3.0), (10.5, 6.0)
    fleet = jax.tree_util.tree_map(lambda *x: jnp.stack(x), placed(s0, a, centres=[b], vel=[(0.0, 0.0)]),
                                   placed(s0, b, centres=[a], vel=[(0.0, 0.0)]))
    towards = jnp.asarray([[0.0, 1.0], [0.0, -1.0]])

    def gap(p):
        out, changed = jax.jit(lambda s, x: shield.apply(p, s, x))(fleet, towards)
        ends = jnp.stack([shield.course(p, fleet.pos[i], None, out[i][None])[0][-1] for i in range(2)])
        return float(jnp.linalg.norm(ends[0] - ends[1])), np.asarray(changed)

    alone, changed_alone = gap(sp)
    assert alone < float(sp.hit) and not changed_alone.any()  # each passes, and they meet
    ordered, changed = gap(sp.replace(agents=2))
    assert ordered > float(sp.hit + sp.margin)
    assert list(changed) == [False, True]  # robot 0 as alone; robot 1 gives way


def test_prioritized_is_refused_outside_a_fleet():
    params, _ = setup("body")
    with pytest.raises(ValueError, match="--shield-prioritized"):
        shield.make(params, shield.ShieldSpec(prioritized=True))
