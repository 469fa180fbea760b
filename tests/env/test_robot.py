"""The robot's physics against brute force: a body's swept contact with the grid, diff drive's arcs, lidar."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.env import body, drive, lidar, physics
from jaxnav.maps.grid import build_map, wall_distance

JIT = [pytest.param(False, id="eager"), pytest.param(True, id="jit")]


def grid(text: str) -> np.ndarray:
    rows = [r.strip() for r in text.strip().splitlines()]
    return np.array([[c == "#" for c in r] for r in rows])


def call(fn, jit, *args):
    if jit:
        return jax.jit(fn, static_argnums=tuple(i for i, a in enumerate(args) if isinstance(a, (int, float))))(*args)
    with jax.disable_jit():
        return fn(*args)


def clearance_np(blocked: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Exact distance from each point [n, 2] to the nearest blocked square or the outside (brute force)."""
    cells = np.argwhere(np.pad(blocked, 1, constant_values=True)).astype(np.float64) - 1.0
    gap = np.maximum(np.maximum(cells[None] - pts[:, None], pts[:, None] - cells[None] - 1.0), 0.0)
    return np.sqrt((gap**2).sum(-1)).min(axis=1)


def polyline(points: np.ndarray, n: int = 400) -> np.ndarray:
    """Points finely along the pieces of a motion's knots [4, 2]."""
    f = np.linspace(0.0, 1.0, n)[:, None]
    return np.concatenate([a + f * (b - a) for a, b in zip(points[:-1], points[1:])])


def random_map(rng, size=12, density=0.25) -> np.ndarray:
    b = rng.random((size, size)) < density
    b[size // 2 - 1:size // 2 + 1, size // 2 - 1:size // 2 + 1] = False
    return b


@pytest.mark.parametrize("jit", JIT)
def test_body_stops_where_it_touches_a_wall_and_slides(jit):
    # a wall along column 5; the body (radius 0.5) at col 2.5 moving +col by 1 per step, and diagonally
    b = grid("""
        .....#..
        .....#..
        .....#..
        .....#..
        .....#..""")
    occ = jnp.asarray(physics.pad_occupancy(b))
    p = jnp.array([2.5, 3.9], jnp.float32)
    new, bend, contact, _, _ = call(body.timed_move, jit, occ, p, jnp.array([0.0, 1.0]), 0.5)
    # contact where the centre is 0.5 from col 5: col 4.5, pushed PUSH back
    assert bool(contact)
    np.testing.assert_allclose(np.asarray(new), [2.5, 4.5 - body.PUSH], atol=1e-5)
    new, bend, contact, _, _ = call(body.timed_move, jit, occ, p, jnp.array([0.5, 1.0]), 0.5)
    # hits at t = 0.6 (col 4.5, row 2.8) and slides down the wall for the remaining 0.4 of the step: row 3.0
    assert bool(contact)
    np.testing.assert_allclose(np.asarray(bend), [2.8, 4.5 - body.PUSH], atol=1e-5)
    np.testing.assert_allclose(np.asarray(new), [3.0, 4.5 - body.PUSH], atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("radius, size, density", [(0.3, 12, 0.25), (0.5, 12, 0.25), (0.9, 12, 0.25), (8.0, 44, 0.004)])
def test_body_motion_against_brute_force(radius, size, density):
    """No missed collision: along the whole motion the body keeps clear of every blocked cell; no false
    one: a contact is reported only where the straight motion truly comes within the radius. Up to the
    largest radius, 8 cells (a TurtleBot of 0.22 m on a 0.05 m map is 4.4), its starts near walls."""
    rng = np.random.default_rng(int(radius * 10))
    move = jax.jit(jax.vmap(body.timed_move, (None, 0, 0, None)), static_argnums=3)
    contacts = 0
    for trial in range(6):
        b = random_map(rng, size, density)
        wd = wall_distance(b)
        # the large bodies start near a wall, to meet it
        free = np.argwhere((wd > radius + 0.3) & (wd < radius + 1.0) if radius > 2 else wd > radius + 0.75)
        if not len(free):
            continue
        cells = free[rng.integers(0, len(free), 64)]
        p = (cells + rng.uniform(0.3, 0.7, (64, 2))).astype(np.float32)
        p = p[clearance_np(b, p) > radius + 1e-3]
        v = rng.uniform(-1, 1, (len(p), 2)).astype(np.float32)
        occ = jnp.asarray(physics.pad_occupancy(b))
        new, bend, contact, times, points = map(np.asarray, move(occ, jnp.asarray(p), jnp.asarray(v), radius))
        for i in range(len(p)):
            along = clearance_np(b, polyline(points[i]))
            assert along.min() >= radius - 1e-5, (trial, i, along.min())
            straight = clearance_np(b, p[i] + np.linspace(0, 1, 2000)[:, None] * v[i]).min()
            contacts += bool(contact[i])
            if contact[i]:
                assert straight <= radius + 1e-4, (trial, i, straight)  # it truly touches on the way
                assert clearance_np(b, bend[i:i + 1])[0] <= radius + body.PUSH + 1e-4  # and stops there
            else:
                assert straight > radius - 1e-5
                np.testing.assert_allclose(new[i], p[i] + v[i], atol=1e-5)
    assert radius < 2 or contacts >= 20  # the large bodies met the walls often enough to test the contacts


def test_a_body_far_from_walls_is_far_along_its_whole_move():
    """`far_from_walls` is a sound bound: wherever it holds, the move's every point keeps more than the
    radius from every blocked square (brute force), and `free_move` is then `timed_move`'s own answer."""
    rng = np.random.default_rng(3)
    b = random_map(rng, 24, 0.05)
    wd = jnp.asarray(wall_distance(b))
    p = rng.uniform(1, 23, (400, 2)).astype(np.float32)
    p = p[~b[p[:, 0].astype(int), p[:, 1].astype(int)]]
    v = rng.uniform(-1, 1, p.shape).astype(np.float32)
    far = np.asarray(jax.vmap(body.far_from_walls, (None, 0, 0, None))(wd, p, v, 0.5))
    assert 0.2 < far.mean() < 0.9  # both kinds among the samples
    occ = jnp.asarray(physics.pad_occupancy(b))
    idx = np.nonzero(far)[0]
    for i in idx[:60]:
        assert clearance_np(b, p[i] + np.linspace(0, 1, 200)[:, None] * v[i]).min() > 0.5
    exact = jax.jit(jax.vmap(body.timed_move, (None, 0, 0, None)), static_argnums=3)(occ, p[idx], v[idx], 0.5)
    free = jax.jit(jax.vmap(body.free_move))(p[idx], v[idx])
    assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(exact, free))


@pytest.mark.slow
def test_the_batched_body_step_equals_stepping_each_environment():
    """A holonomic body's batched step runs the exact swept test only near walls: the per-environment
    step's results, with and without discs, contacts included, from the same states each step. Two
    programs of the same operations: floats equal up to a few units in the last place (a fusion may round
    a multiply-add once where the other rounds twice; measured equal bit for bit at XLA's defaults, and at
    the suite's -O0 up to 1.9e-6 in a disc's drawn edge, whose slope magnifies the positions' last
    place), flags and counts exactly."""
    from jaxnav.env import nav
    from jaxnav.env.discs import Discs
    from jaxnav.env.robot import Robot
    m = build_map(random_map(np.random.default_rng(1), 24, 0.05), min_clearance=1.2, min_goal_dist=4.0, body=0.5)
    contacts = 0
    for discs in (0, 2):
        params = nav.make_params(m, discs=Discs(count=discs), robot=Robot(radius=0.5), max_steps=30)
        n, key = 64, jax.random.PRNGKey(0)
        vec = jax.jit(lambda k, s, a, params=params: nav.vector_step(k, s, a, params))
        each = jax.jit(lambda k, s, a, params=params: jax.vmap(nav.step, (0, 0, 0, None))(jax.random.split(k, n), s,
                                                                                             a, params))
        state = nav.vector_reset(key, params, n)[1]
        for t in range(40):
            k = jax.random.fold_in(key, t)
            a = nav.random_actions(jax.random.fold_in(k, 1), n)
            out_a, out_b = vec(k, state, a), each(k, state, a)
            for x, y in zip(jax.tree_util.tree_leaves(out_a), jax.tree_util.tree_leaves(out_b)):
                x, y = np.asarray(x), np.asarray(y)
                if np.issubdtype(x.dtype, np.floating):
                    np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5, err_msg=f"discs {discs}, step {t}")
                else:
                    np.testing.assert_array_equal(x, y, err_msg=f"discs {discs}, step {t}")
            contacts += int(np.asarray(out_a[5]["contact"]).sum())
            state = out_a[1]
    assert contacts > 20


@pytest.mark.parametrize("radius, passes", [(0.6, True), (0.75, False)])
def test_diagonal_gap_narrower_than_the_body_stops_it(radius, passes):
    # blocked (4, 4) and (6, 6): between their corners (5, 5) and (6, 6) a diagonal gap sqrt(2) = 1.41 wide
    b = np.zeros((11, 11), bool)
    b[4, 4] = b[6, 6] = True
    occ = jnp.asarray(physics.pad_occupancy(b))
    p = jnp.array([6.8, 3.2], jnp.float32)  # below-left of the gap, moving up-right through its middle (5.5, 5.5)
    v = jnp.array([-0.5, 0.5], jnp.float32)
    step = jax.jit(body.timed_move, static_argnums=3)
    for _ in range(8):
        p, _, _, _, _ = step(occ, p, v, radius)
    crossed = float(p[1] - p[0]) > 0.5  # beyond the line through the two corners
    assert crossed == passes


def test_arc_polyline_within_its_sagitta_bound():
    """The step's polyline (CHORDS chords of the arc) strays from the integrated unicycle by at most
    `drive.sagitta`, and the bound is tight."""
    for v, w, h in [(1.0, math.pi / 4, 0.3), (0.7, -math.pi / 2, 2.0), (1.0, 0.0, 1.0), (0.4, 1e-4, -2.5)]:
        p0 = jnp.array([5.0, 5.0])
        n = 20000
        dt = 1.0 / n
        th = h + w * (np.arange(n) + 0.5) * dt
        exact = np.asarray(p0) + np.cumsum(v * dt * np.stack([np.sin(th), np.cos(th)], 1), 0)  # midpoint rule
        ts = np.linspace(0, 1, drive.CHORDS + 1)
        knots = np.stack([np.asarray(drive.arc_point(p0, jnp.float32(h), jnp.float32(v), jnp.float32(w), t)) for t in ts])
        np.testing.assert_allclose(knots[-1], exact[-1], atol=1e-4)  # the knots lie on the arc
        fine = polyline(np.concatenate([knots, knots[-1:]]), 3000)
        dev = max(np.min(np.linalg.norm(fine - q, axis=1)) for q in exact[::50])
        bound = float(drive.sagitta(jnp.float32(v), jnp.float32(w)))
        assert dev <= bound + 1e-4
        if abs(w) > 0.1:
            assert dev >= 0.9 * bound


@pytest.mark.parametrize("jit", JIT)
def test_diff_drive_moves_on_the_arc_and_stops_at_a_wall(jit):
    b = np.zeros((12, 12), bool)
    b[:, 8] = True
    occ = jnp.asarray(physics.pad_occupancy(b))
    d = drive.still(jnp.float32(0.0))
    p = jnp.array([5.5, 2.5], jnp.float32)
    new, hit, times, points, nd = call(drive.move, jit, occ, p, d, jnp.float32(1.0), jnp.float32(0.5), 0.5)
    assert not bool(hit)
    np.testing.assert_allclose(np.asarray(new), np.asarray(drive.arc_point(p, 0.0, 1.0, 0.5, 1.0)), atol=1e-6)
    assert float(nd.heading) == pytest.approx(0.5) and float(nd.speed) == 1.0 and float(nd.turn) == 0.5
    # straight at the wall (col 8) from col 6.9: the body (0.5) touches at col 7.5 and stops, velocities zero
    p = jnp.array([5.5, 6.9], jnp.float32)
    new, hit, times, points, nd = call(drive.move, jit, occ, p, d, jnp.float32(1.0), jnp.float32(0.0), 0.5)
    assert bool(hit)
    np.testing.assert_allclose(np.asarray(new), [5.5, 7.5 - body.PUSH], atol=1e-5)
    assert float(nd.speed) == 0.0 and float(nd.turn) == 0.0
    assert float(times[2]) == pytest.approx(0.6, abs=1e-4)  # 0.6 cells of the 1-cell step
    assert clearance_np(b, polyline(np.asarray(points))).min() >= 0.5 - 1e-5


def test_diff_drive_commands_respect_limits():
    d = drive.Drive(heading=jnp.float32(0), speed=jnp.float32(0.5), turn=jnp.float32(0.0))
    v, w = drive.command(jnp.array([1.0, -1.0]), d, 1.0, 0.8, False, 0.0, 0.0)
    assert (float(v), float(w)) == pytest.approx((1.0, -0.8))
    v, w = drive.command(jnp.array([-1.0, 0.0]), d, 1.0, 0.8, False, 0.0, 0.0)
    assert float(v) == 0.0  # no reverse: the lowest action stops it
    v, w = drive.command(jnp.array([-1.0, 1.0]), d, 1.0, 0.8, True, 0.2, 0.1)
    assert (float(v), float(w)) == pytest.approx((0.3, 0.1))  # reverse asked, each limited by its acceleration


def march(blocked, p, u, rng_max, centres=(), radius=1.0, h=1e-3):
    """Brute-force ray march: the first sample point inside a blocked cell, outside the map or a disc."""
    t = np.arange(0, rng_max + h, h)
    pts = p + t[:, None] * u
    cell = np.floor(pts).astype(int)
    hb, wb = blocked.shape
    out = (cell[:, 0] < 0) | (cell[:, 1] < 0) | (cell[:, 0] >= hb) | (cell[:, 1] >= wb)
    hit = out | blocked[np.clip(cell[:, 0], 0, hb - 1), np.clip(cell[:, 1], 0, wb - 1)]
    for c in centres:
        hit |= np.linalg.norm(pts - c, axis=1) <= radius
    return t[np.argmax(hit)] if hit.any() else rng_max


@pytest.mark.slow
@pytest.mark.parametrize("jit", JIT)
def test_lidar_against_a_brute_force_ray_march(jit):
    rng = np.random.default_rng(3)
    maps = [grid("""
        ##########
        #........#
        #..##....#
        #........#
        #.....#..#
        #........#
        ##########"""), random_map(rng, 14, 0.2), random_map(rng, 14, 0.3)]
    for b in maps:
        occ = jnp.asarray(physics.pad_occupancy(b))
        free = np.argwhere(~b)
        for _ in range(3):
            p = (free[rng.integers(len(free))] + rng.uniform(0.2, 0.8, 2)).astype(np.float32)
            centres = (p + rng.uniform(-4, 4, (3, 2))).astype(np.float32)
            centres = centres[np.linalg.norm(centres - p, axis=1) > 0.8]
            heading = float(rng.uniform(-np.pi, np.pi))
            got = np.asarray(call(lidar.scan, jit, occ, jnp.asarray(p), jnp.float32(heading), 32, 6.0,
                                  (jnp.asarray(centres),), jnp.float32(0.7)))[:, 0]
            dirs = np.asarray(lidar.directions(jnp.float32(heading), 32))
            want = np.array([march(b, p, u, 6.0, centres, 0.7) for u in dirs]) / 6.0
            np.testing.assert_allclose(got, want, atol=2e-3 / 6.0 + 1e-5)
            assert got.min() > 0 and got.max() <= 1.0


def test_body_guidance_never_crosses_a_gap_narrower_than_the_robot():
    """Two rooms joined by a door 2 cells wide: a body of radius 0.6 does not fit through it (2 < 1.2 +
    the cell-centre rule's margin), one of 0.4 does; start/goal components and guidance fields agree."""
    b = np.zeros((20, 31), bool)
    b[:, 15] = True
    b[9:11, 15] = False  # the door: rows 9 and 10
    from jaxnav.env import nav
    from jaxnav.env.robot import Robot
    for radius, joined in [(0.4, True), (0.6, False)]:
        m = build_map(b, min_clearance=2.0, min_goal_dist=4.0, body=radius)
        left, right = m.labels[5, 5], m.labels[5, 25]
        assert (left == right) == joined
        cross = (m.pairs[:, 1] < 15) != (m.pairs[:, 3] < 15)
        assert cross.any() == joined
        p = nav.make_params(m, guidance="geodesic", robot=Robot(radius=radius))
        goal_left = np.asarray(p.map.pairs)[:, 3] < 15
        finite = np.asarray(p.map.fields) < 1e5  # geodesic.BIG off the reachable cells
        k = int(np.asarray(p.map.pair_slot)[np.argmax(goal_left)])
        assert finite[k, 2 + 5, 2 + 25] == joined  # the field (2-cell border) reaches the other room or not


def test_a_map_the_robot_fits_nowhere_is_one_error():
    from jaxnav.maps.errors import MapError
    b = np.ones((12, 12), bool)
    b[2:10, 5:7] = False  # a corridor 2 wide: nothing is more than 1.0 from a wall
    with pytest.raises(MapError, match="radius 1 fits nowhere"):
        build_map(b, min_clearance=1.0, min_goal_dist=2.0, body=1.0)


def test_lidar_crossings_equal_the_dda_loop():
    rng = np.random.default_rng(5)
    b = random_map(rng, 20, 0.25)
    occ = jnp.asarray(physics.pad_occupancy(b))
    free = np.argwhere(~b)
    p = jnp.asarray((free[rng.integers(len(free), size=64)] + rng.uniform(0.01, 0.99, (64, 2))).astype(np.float32))
    dirs = lidar.directions(jnp.float32(0.3), 48)
    fast = jax.jit(jax.vmap(lidar.wall_hits, (None, 0, None, None)), static_argnums=3)(occ, p, dirs, 7.5)
    loop = jax.jit(jax.vmap(lidar.trace, (None, 0, None, None)), static_argnums=3)(occ, p, dirs, 7.5)
    np.testing.assert_allclose(np.asarray(fast), np.asarray(loop), atol=1e-4)


@pytest.mark.slow
def test_the_robot_runs_on_ros_and_moving_ai_maps(tmp_path):
    """A diff-drive robot with a body and lidar steps on a ROS map_server map and a Moving AI map, keeping
    clear of their walls."""
    from PIL import Image

    from jaxnav.env import nav
    from jaxnav.env.robot import Robot
    from jaxnav.maps.grid import load_map
    b = np.zeros((40, 40), bool)
    b[:, :2] = b[:, -2:] = b[:2] = b[-2:] = True
    b[15:22, 8:30] = True
    Image.fromarray(np.where(b, 0, 254).astype(np.uint8)).save(tmp_path / "office.pgm")
    (tmp_path / "office.yaml").write_text("image: office.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                          "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    rows = ["".join("@" if c else "." for c in r) for r in b]
    (tmp_path / "arena.map").write_text("type octile\nheight 40\nwidth 40\nmap\n" + "\n".join(rows) + "\n")
    robot = Robot(radius=0.5, drive="diff", sensor="lidar", beams=16)
    step = jax.jit(nav.vector_step)
    for path in ("office.yaml", "arena.map"):
        m = load_map(str(tmp_path / path), body=0.5, min_clearance=1.2, min_goal_dist=5.0)
        np.testing.assert_array_equal(m.blocked, b)
        params = nav.make_params(m, discs=2, robot=robot)
        obs, state = nav.vector_reset(jax.random.PRNGKey(0), params, 32)
        pts = [np.asarray(state.pos)]
        for t in range(30):
            obs, state, *_ = step(jax.random.PRNGKey(t), state, nav.random_actions(jax.random.PRNGKey(100 + t), 32), params)
            pts.append(np.asarray(state.pos))
        assert obs.patch.shape == (32, 16, 2) and obs.goal.shape == (32, 4)
        assert clearance_np(b, np.concatenate(pts)).min() >= 0.5 - 1e-4


@pytest.mark.slow
def test_the_turned_and_spaced_patch():
    """At heading 0 and spacing 1 the robot's patch is the map-frame patch; at heading pi/2 its sample
    (i, j) lies at offsets (j, -i), so it is that patch rotated (np.rot90: out[i, j] = in[j, n-1-i]);
    spacing s samples the map at s times the offsets."""
    rng = np.random.default_rng(2)
    occ = jnp.asarray(physics.pad_occupancy(random_map(rng, 30, 0.3)))
    pos = jnp.array([14.5, 15.5], jnp.float32)
    sample = jax.jit(lambda h, s: physics.sample_occupancy(occ, physics.patch_points(pos, h, 11, s)), static_argnums=1)
    flat = np.asarray(physics.patch_map_coordinates(occ, pos, 11))
    np.testing.assert_allclose(np.asarray(sample(jnp.float32(0.0), 1.0)), flat, atol=1e-6)
    turned = np.asarray(sample(jnp.float32(np.pi / 2), 1.0))
    np.testing.assert_allclose(turned, np.rot90(flat), atol=1e-5)
    wide = np.asarray(sample(jnp.float32(0.0), 2.0))
    off = np.arange(11) - 5
    want = np.asarray(jax.vmap(jax.vmap(lambda p: physics.sample_occupancy(occ, p)))(
        pos + 2.0 * jnp.stack(jnp.meshgrid(off, off, indexing="ij"), -1).astype(jnp.float32)))
    np.testing.assert_allclose(wide, want, atol=1e-6)


@pytest.mark.slow
def test_a_body_hits_a_disc_at_the_sum_of_the_radii():
    """A robot of radius 0.5 passing a still disc of radius 1: its centre's closest approach decides, against
    1.5, not 1; the body's clearance is what r_margin reads."""
    from jaxnav.env import nav, obstacles
    from jaxnav.env.discs import Discs
    from jaxnav.env.robot import Robot
    from jaxnav.maps.grid import build_map
    m = build_map(np.zeros((30, 30), bool), min_clearance=2.0, min_goal_dist=5.0, body=0.5)
    params = nav.make_params(m, discs=Discs(count=1, speed=0.0), robot=Robot(radius=0.5))
    step = jax.jit(nav.step_env)
    for gap, hit in [(1.45, True), (1.55, False)]:  # the disc's centre this far beside the robot's path
        centre = jnp.array([[10.0 + gap, 15.0]])
        disc = obstacles.Obstacles(pos=centre, vel=jnp.zeros((1, 2)), prev=centre)
        state = nav.EnvState(pos=jnp.array([10.0, 14.5]), goal=jnp.array([25.0, 25.0]), time=jnp.int32(0),
                             slot=jnp.int32(0), obstacles=disc)
        _, _, terminated, info = step(state, jnp.array([0.0, 1.0]), params)  # along +col, past the disc
        assert bool(info["collision"]) == hit and bool(terminated) == hit
        if not hit:
            # it ends at (10, 15.5), 0.5 cells past the disc's column: the body's clearance from the disc
            assert float(info["d_wall"]) == pytest.approx(np.hypot(gap, 0.5) - 1.0 - 0.5, abs=1e-4)
