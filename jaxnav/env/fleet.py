"""Fleets: N robots on one map, each one of the others' moving obstacles, all driven by one shared policy.

    fp = make_fleet_params(env_params, maps, agents=8, mode="episodic")
    obs, fs = reset(key, fp)                    # obs: one Observation per robot, leaves [N, ...]
    obs, fs, r, terminated, truncated, info = step(key, fs, actions, fp)   # actions [N, 2]

Each robot is the single-agent environment of `nav` with its M nearest others (M = min(N - 1,
NEIGHBOURS)) in the place of its moving discs: `fp.env` is an EnvParams with `discs.count` M and
`discs.radius` the robot's radius, so the others appear in its patch's obstacle channels (now, and one
step earlier) and in its lidar, its wall margin counts their edges, and its step collides with them
exactly over the step (`obstacles.collides` on both robots' piecewise-linear motions, at the sum of their
radii): the observation, reward and replay buffer of one robot are those of `nav` unchanged. A robot
that touches another ends its run with a collision (both do).

Modes. `episodic`: a robot that reaches its goal, collides or runs out of time (`max_steps`) is finished
and *removed* (parked far off the map: it neither blocks nor sees); the fleet's episode ends when every
robot has finished. `lifelong`: a robot that reaches its goal gets a new goal at once (a goal of the
table in its component, apart from the others' goals); one that collides is taken off and put back at a
fresh start with a fresh goal; one that runs out of time on a goal gets a new one; the fleet's episode
is `horizon` steps. From the learner's side every robot is a stream of single-agent episodes: each
ends (terminated or truncated, `info["final_obs"]` for bootstrapping) where its run ends, and
`info["valid"]` marks the transitions of robots that were on the map (episodic: not yet finished).

Starts are drawn from the map's start/goal table, robot by robot, each start at least `separation` from
every other robot and each goal as far from every other goal, from up to CANDIDATES rows per robot (the
farthest candidate when none is clear: `make_fleet_params` refuses a map that cannot hold the fleet).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.env import drive, nav, obstacles, physics, sparse
from jaxnav.maps.grid import MapData

MODES = ("episodic", "lifelong")
NEIGHBOURS = 8  # the others a robot sees, and is collision-tested against: its nearest, at most this many
CANDIDATES = 32  # start/goal rows drawn for a robot being placed; the first clear of the others is used
GAP = 1.0  # cells between two robots' bodies at their starts (and between two goals' discs)


class FleetError(ValueError):
    """A fleet setting or map that cannot work; the message names the flag or the map."""


@struct.dataclass
class FleetParams:
    """A fleet's constants: each robot's environment and how robots are placed."""

    env: nav.EnvParams  # one robot's environment: its M nearest others are its discs
    rows: jax.Array  # int32[maps, 2], each map's first row in env.map.pairs and its row count
    labels: jax.Array  # int32[maps, H, W], the component of each cell the body fits in (-1: none)
    separation: jax.Array  # float32[], least distance between two starts, and between two goals
    agents: int = struct.field(pytree_node=False, default=2)
    mode: str = struct.field(pytree_node=False, default="episodic")
    horizon: int = struct.field(pytree_node=False, default=2000)  # lifelong: steps of a fleet episode


@struct.dataclass
class FleetState:
    """One environment's fleet."""

    robots: nav.EnvState  # leaves [N, ...]; `obstacles` is each robot's view of its nearest others [N, M, 2]
    prev: jax.Array  # float32[N, 2], every robot's position one step earlier (the patch's second channel)
    neighbours: jax.Array  # int32[N, M], whom each robot sees (nearest first)
    active: jax.Array  # bool[N], on the map (episodic: not yet finished; lifelong: always)
    clock: jax.Array  # int32[], steps of this fleet episode


def neighbour_count(agents: int) -> int:
    """M: how many others each robot sees."""
    return min(agents - 1, NEIGHBOURS)


def _map_rows(env: nav.EnvParams) -> np.ndarray:
    pitch = env.map.hw[0] + 2 * physics.PAD
    owner = np.asarray(env.map.pairs)[:, 0] // pitch
    maps = nav.num_maps(env)
    first = np.searchsorted(owner, np.arange(maps), side="left")
    return np.stack([first, np.bincount(owner, minlength=maps)], axis=1).astype(np.int32)


def capacity(m: MapData, separation: float) -> int:
    """How many robots a map's start cells hold greedily, in raster order, their centres more than
    `separation` + 1 apart (a lower bound on what it holds; the reset draws at random, so it is given
    some slack)."""
    cells = np.unique(m.pairs[:, :2], axis=0)
    reach = int(np.ceil(separation + 1.0))
    off = np.argwhere(np.ones((2 * reach + 1, 2 * reach + 1), bool)) - reach
    off = off[np.sum(off * off, axis=1) <= (separation + 1.0) ** 2]  # the cells too near an accepted one
    h, w = m.blocked.shape
    taken = np.zeros((h + 2 * reach, w + 2 * reach), bool)
    count = 0
    for r, c in cells:
        if not taken[r + reach, c + reach]:
            count += 1
            taken[r + reach + off[:, 0], c + reach + off[:, 1]] = True
    return count


def make_fleet_params(env: nav.EnvParams, maps: list[MapData], agents: int, mode: str = "episodic",
                      horizon: int = 2000) -> FleetParams:
    """FleetParams for `agents` robots per environment on the bank of `env` (built without discs).

    FleetError when the robots are points (they could never meet), when discs are asked for too, or when
    a map's start table cannot hold the fleet apart."""
    if agents < 2:
        raise FleetError(f"--agents must be >= 2 for a fleet, got {agents}")
    if mode not in MODES:
        raise FleetError(f"--fleet must be one of {', '.join(MODES)}, got {mode!r}")
    if not env.robot.radius:
        raise FleetError("--agents needs a body (--robot-radius > 0): point robots never meet")
    if env.discs.count:
        raise FleetError("--agents with --disc-count is not supported: the fleet's robots are its moving obstacles")
    if horizon < 1:
        raise FleetError(f"--horizon must be >= 1, got {horizon}")
    sep = 2 * env.robot.radius + GAP
    for m in maps:
        room = capacity(m, sep)
        if room < 2 * agents:
            raise FleetError(f"map {m.name}: its start cells hold about {room} robots {sep:g} apart, too few for "
                             f"--agents {agents} (it needs twice that; lower --agents or --min-clearance)")
    h, w = env.map.hw
    labels = np.stack([np.pad(m.labels, ((0, h - m.labels.shape[0]), (0, w - m.labels.shape[1])), constant_values=-1)
                       for m in maps]).astype(np.int32)
    base = env.replace(discs=env.discs.replace(count=neighbour_count(agents), radius=jnp.float32(env.robot.radius)))
    return FleetParams(env=base, rows=jnp.asarray(_map_rows(env)), labels=jnp.asarray(labels),
                       separation=jnp.float32(sep), agents=agents, mode=mode, horizon=horizon)


def _far(points: jax.Array, others: jax.Array, skip: jax.Array, sep: jax.Array) -> tuple[jax.Array, jax.Array]:
    """For candidate points [C, 2]: (all `others` [N, 2] but row `skip` at least `sep` away, nearest distance)."""
    d2 = jnp.sum((points[:, None] - others[None]) ** 2, axis=-1)
    d2 = jnp.where(jnp.arange(others.shape[0])[None] == skip, jnp.inf, d2)
    near = jnp.min(d2, axis=1)
    return near >= sep * sep, near


def _label(fp: FleetParams, m: jax.Array, point: jax.Array) -> jax.Array:
    pitch = fp.env.map.hw[0] + 2 * physics.PAD
    cell = jnp.floor(point).astype(jnp.int32) - jnp.array([m * pitch, 0])
    h, w = fp.env.map.hw
    return fp.labels[m, jnp.clip(cell[0], 0, h - 1), jnp.clip(cell[1], 0, w - 1)]


def _place_one(key: jax.Array, fp: FleetParams, m: jax.Array, robots: nav.EnvState, i: jax.Array,
               new_start: jax.Array) -> nav.EnvState:
    """Robot i with a new goal (and with `new_start`, a new start) drawn from map m's rows, clear of the
    others' positions and goals; the first clear candidate, else the farthest."""
    k_row, k_jit, k_head = jax.random.split(key, 3)
    first, count = fp.rows[m, 0], fp.rows[m, 1]
    idx = first + jax.random.randint(k_row, (CANDIDATES,), 0, jnp.maximum(count, 1))
    pts = fp.env.map.pairs[idx].astype(jnp.float32) + jax.random.uniform(k_jit, (CANDIDATES, 4), jnp.float32, 0.05, 0.95)
    sep = fp.separation
    goal_ok, goal_near = _far(pts[:, 2:], robots.goal, i, sep)
    start_ok, start_near = _far(pts[:, :2], robots.pos, i, sep)
    here = robots.pos[i]
    # a new goal alone: in the component of the robot's last goal, and not where it stands
    same = jax.vmap(lambda g: _label(fp, m, g))(pts[:, 2:]) == _label(fp, m, robots.goal[i])
    away = jnp.sum((pts[:, 2:] - here) ** 2, axis=1) >= (sep + fp.env.goal_radius) ** 2
    ok = jnp.where(new_start, start_ok & goal_ok, goal_ok & same & away)
    score = jnp.where(new_start, jnp.minimum(start_near, goal_near), jnp.where(same, goal_near, -1.0))
    pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(score))
    pos = jnp.where(new_start, pts[pick, :2], here)
    d = robots.drive
    if d is not None:
        fresh = drive.still(jax.random.uniform(k_head, (), jnp.float32, -jnp.pi, jnp.pi))
        d = jax.tree_util.tree_map(lambda a, b: a.at[i].set(jnp.where(new_start, b, a[i])), d, fresh)
    return robots.replace(pos=robots.pos.at[i].set(pos), goal=robots.goal.at[i].set(pts[pick, 2:]),
                          slot=robots.slot.at[i].set(fp.env.map.pair_slot[idx[pick]]), time=robots.time.at[i].set(0),
                          drive=d)


def place(key: jax.Array, fp: FleetParams, m: jax.Array, robots: nav.EnvState, goal_only: jax.Array,
          start_too: jax.Array) -> nav.EnvState:
    """`robots` with those in `goal_only` given a new goal and those in `start_too` a new start and goal,
    one after another in index order (each clear of those placed before it); a loop over those robots
    only, so a lifelong step of a big fleet places the few that need it."""
    need = goal_only | start_too
    order, count = sparse.first_rows(need, fp.agents), jnp.sum(need)

    def body(carry):
        k, r = carry
        i = order[k]
        return k + 1, _place_one(jax.random.fold_in(key, i), fp, m, r, i, start_too[i])

    return jax.lax.while_loop(lambda c: c[0] < count, body, (jnp.int32(0), robots))[1]


def nearest(pos: jax.Array, m: int) -> jax.Array:
    """int32[N, m]: each robot's m nearest others, nearest first (a robot is never its own)."""
    d2 = jnp.sum((pos[:, None] - pos[None]) ** 2, axis=-1)
    d2 = jnp.where(jnp.eye(pos.shape[0], dtype=bool), jnp.inf, d2)
    return jax.lax.top_k(-d2, m)[1].astype(jnp.int32)


def view(pos: jax.Array, prev: jax.Array, nb: jax.Array) -> obstacles.Obstacles:
    """Each robot's others as its discs: centres now and one step earlier, and their last step's velocity."""
    return obstacles.Obstacles(pos=pos[nb], vel=pos[nb] - prev[nb], prev=prev[nb])


def _parked(pos: jax.Array, active: jax.Array) -> jax.Array:
    return jnp.where(active[:, None], pos, obstacles.PARKED)


def with_view(robots: nav.EnvState, prev: jax.Array, active: jax.Array, clock: jax.Array,
              fp: FleetParams) -> FleetState:
    """The fleet state with each robot's view of its nearest others rebuilt (finished robots parked)."""
    pos, before = _parked(robots.pos, active), _parked(prev, active)
    nb = nearest(pos, fp.env.discs.count)
    return FleetState(robots=robots.replace(pos=pos, obstacles=view(pos, before, nb)), prev=before, neighbours=nb,
                      active=active, clock=clock)


def reset_state(key: jax.Array, fp: FleetParams) -> FleetState:
    """A fresh fleet: a map of the bank (as a single reset draws it), then every robot placed on it."""
    n = fp.agents
    k_map, k_place, k_drive = jax.random.split(key, 3)
    pairs = fp.env.map.pairs
    m = nav.map_index(fp.env, pairs[jax.random.randint(k_map, (), 0, pairs.shape[0])].astype(jnp.float32))
    far = jnp.full((n, 2), obstacles.PARKED, jnp.float32) + jnp.arange(n, dtype=jnp.float32)[:, None] * 100.0
    d = jax.vmap(nav.start_drive, (0, None))(jax.random.split(k_drive, n), fp.env)
    blank = nav.EnvState(pos=far, goal=far, time=jnp.zeros(n, jnp.int32), slot=jnp.zeros(n, jnp.int32),
                         obstacles=obstacles.none(), drive=d)
    robots = place(k_place, fp, m, blank, jnp.zeros(n, bool), jnp.ones(n, bool))
    return with_view(robots, robots.pos, jnp.ones(n, bool), jnp.int32(0), fp)


def fleet_at(key: jax.Array, fp: FleetParams, pos: jax.Array, goal: jax.Array, slot: jax.Array | None = None) -> FleetState:
    """A fleet starting at given positions and goals ([N, 2]; `slot`, their goals' distance fields under
    geodesic guidance), headings drawn with `key`."""
    n = fp.agents
    d = jax.vmap(nav.start_drive, (0, None))(jax.random.split(key, n), fp.env)
    robots = nav.EnvState(pos=jnp.asarray(pos, jnp.float32), goal=jnp.asarray(goal, jnp.float32),
                          time=jnp.zeros(n, jnp.int32), slot=jnp.zeros(n, jnp.int32) if slot is None else slot,
                          obstacles=obstacles.none(), drive=d)
    return with_view(robots, robots.pos, jnp.ones(n, bool), jnp.int32(0), fp)


def observe(fs: FleetState, fp: FleetParams) -> nav.Observation:
    """Every robot's observation (leaves [N, ...])."""
    return jax.vmap(nav.observe, (0, None))(fs.robots, fp.env)


def reset(key: jax.Array, fp: FleetParams) -> tuple[nav.Observation, FleetState]:
    """gymnax-style reset of one fleet."""
    fs = reset_state(key, fp)
    return observe(fs, fp), fs


def moves(fs: FleetState, action: jax.Array, fp: FleetParams) -> tuple:
    """Every robot's motion over the step (`nav.agent_motion`): (new position, bend, contact, times [N, 4],
    points [N, 4, 2], drive); a finished robot stays where it is parked."""
    return parked(fs, jax.vmap(nav.agent_motion, (0, 0, None))(fs.robots, action, fp.env))


def vector_moves(fs: FleetState, action: jax.Array, fp: FleetParams) -> tuple:
    """`moves` for n fleets (leaves [n, N, ...]), every robot of every fleet in one batch
    (`nav.batch_agent_motion`: a body's swept test only near walls): the same results."""
    n, agents = fs.active.shape
    motion = nav.batch_agent_motion(flat(fs.robots, n, agents), action.reshape(n * agents, -1), fp.env)
    unflat = lambda x: None if x is None else jax.tree_util.tree_map(lambda y: y.reshape((n, agents) + y.shape[1:]), x)
    return jax.vmap(parked)(fs, tuple(unflat(x) for x in motion))


def parked(fs: FleetState, motion: tuple) -> tuple:
    """A fleet's motion with its finished robots parked where they are: no motion, no contact."""
    new_pos, bend, contact, times, points, d = motion
    r, live = fs.robots, fs.active
    keep = lambda a, b: jnp.where(live.reshape(live.shape + (1,) * (a.ndim - 1)), a, b)
    points = keep(points, jnp.broadcast_to(r.pos[:, None], points.shape))
    d = None if d is None else jax.tree_util.tree_map(keep, d, r.drive)
    return keep(new_pos, r.pos), bend, contact & live, times, points, d


def collisions(times: jax.Array, points: jax.Array, nb: jax.Array, radius: jax.Array) -> jax.Array:
    """bool[N]: which robots' motions come closer than `radius` to one of those they see (`nb` [N, M])
    over the step, exactly."""
    return jax.vmap(obstacles.collides, (0, 0, 0, 0, None))(times, points, times[nb], points[nb], radius)


def may_meet(points: jax.Array, nb: jax.Array, radius: jax.Array) -> jax.Array:
    """bool[N, M]: False only where two robots surely stay `radius` apart over the step: each stays within
    its path's L1 length of its start (`obstacles.reach`), so they are never closer than their starts'
    distance less both reaches."""
    reach = jax.vmap(obstacles.reach)(points)
    d = points[:, None, 0] - points[nb][:, :, 0]
    far = radius + reach[:, None] + reach[nb] + 1e-3
    return jnp.sum(d * d, axis=-1) < far * far


def outcome(fs: FleetState, mv: tuple, collision: jax.Array, fp: FleetParams):
    """The robots' (stepped states, reward [N], terminated [N], info) from their motions and collisions;
    a finished robot's outputs are masked off (`info["valid"]`)."""
    p, r, live = fp.env, fs.robots, fs.active
    new_pos, bend, contact, times, points, d = mv
    nb = fs.neighbours
    mo = nav.Motion(pos=new_pos, bend=bend, contact=contact, times=times, points=points,
                    obstacles=view(new_pos, r.pos, nb), o_times=times[nb], o_points=points[nb], drive=d)
    stepped, reward, term, info = jax.vmap(nav.outcome, (0, 0, 0, None))(r, mo, collision & live, p)
    return stepped, jnp.where(live, reward, 0.0), term & live, {**info, "valid": live}


def step_env(fs: FleetState, action: jax.Array, fp: FleetParams):
    """Every robot's step, without renewing or resetting anything: (stepped robots, reward [N], terminated
    [N], info). A finished robot stays where it is parked and its outputs are masked off (`info["valid"]`)."""
    mv = moves(fs, action, fp)
    return outcome(fs, mv, collisions(mv[3], mv[4], fs.neighbours, nav.hit_radius(fp.env)), fp)


def _renew(key: jax.Array, fp: FleetParams, fs: FleetState, stepped: nav.EnvState, term: jax.Array,
           collision: jax.Array, out_of_time: jax.Array) -> tuple[nav.EnvState, jax.Array, jax.Array]:
    """After a step: (robots, positions one step earlier, active). Episodic: finished robots leave.
    Lifelong: those at their goal or out of time get a new goal, those in a collision a new start too."""
    m = nav.map_index(fp.env, fs.robots.goal[0])
    if fp.mode == "episodic":
        return stepped, fs.robots.pos, fs.active & ~(term | out_of_time)
    goal_only = (term & ~collision) | (out_of_time & ~term)
    robots = place(key, fp, m, stepped, goal_only, collision)
    prev = jnp.where(collision[:, None], robots.pos, fs.robots.pos)  # a robot put back did not come from afar
    return robots, prev, fs.active


def _advance(key: jax.Array, fs: FleetState, action: jax.Array, fp: FleetParams):
    """A fleet's step with renewal but no reset: (next state, reward, terminated, truncated, info, whether
    the fleet's episode is over)."""
    return _renewed(key, fs, step_env(fs, action, fp), fp)


def _renewed(key: jax.Array, fs: FleetState, stepped_out: tuple, fp: FleetParams):
    """`_advance` from the step's (stepped robots, reward, terminated, info)."""
    stepped, r, term, info = stepped_out
    live = info["valid"]
    out_of_time = (stepped.time >= fp.env.max_steps) & live & ~term
    robots, prev, active = _renew(key, fp, fs, stepped, term, info["collision"], out_of_time)
    clock = fs.clock + 1
    over = clock >= (fp.horizon if fp.mode == "lifelong" else fp.env.max_steps)
    truncated = live & ~term & (out_of_time | over)
    info = {**info, "final_obs": jax.vmap(nav.observe, (0, None))(stepped, fp.env), "final_pos": stepped.pos,
            "final_obstacles": stepped.obstacles, "final_drive": stepped.drive, "length": stepped.time}
    return with_view(robots, prev, active, clock, fp), r, term, truncated, info, over | ~jnp.any(active)


RESET_STREAM = 1  # a step's key folded with this draws the fleet that follows an ended one


def step(key: jax.Array, fs: FleetState, action: jax.Array, fp: FleetParams):
    """gymnax-style step of one fleet with renewal and auto-reset: (obs, state, reward, terminated,
    truncated, info), each leaf [N, ...]. `info` as `nav.step`'s (final_obs, final_pos, final_obstacles,
    final_drive, length), and `valid`: the robot was on the map (its transition counts)."""
    nxt, r, term, trunc, info, over = _advance(key, fs, action, fp)
    nxt = jax.lax.cond(over, lambda: reset_state(jax.random.fold_in(key, RESET_STREAM), fp), lambda: nxt)
    return observe(nxt, fp), nxt, r, term, trunc, info


def flat(tree, n_envs: int, agents: int):
    """Leaves [E, N, ...] as [E N, ...] (the trainer's batch of robots)."""
    return jax.tree_util.tree_map(lambda x: x.reshape((n_envs * agents,) + x.shape[2:]), tree)


def vector_reset(key: jax.Array, fp: FleetParams, n: int) -> tuple[nav.Observation, FleetState]:
    """`n` fleets at once; the observations flat, one row per robot [n N, ...]."""
    obs, fs = jax.vmap(reset, (0, None))(jax.random.split(key, n), fp)
    return flat(obs, n, fp.agents), fs


def vector_collisions(fs: FleetState, times: jax.Array, points: jax.Array, radius: jax.Array) -> jax.Array:
    """`collisions` for n fleets ([n, N, ...]), the exact test run only for the pairs that `may_meet`,
    a 32nd of all pairs at a time (`sparse.update_where`): the same results."""
    n, agents, m = fs.neighbours.shape
    near = jax.vmap(may_meet, (0, 0, None))(points, fs.neighbours, radius).reshape(-1)
    flat_t, flat_p = times.reshape(n * agents, 4), points.reshape(n * agents, 4, 2)
    other = (fs.neighbours + agents * jnp.arange(n)[:, None, None]).reshape(-1)  # each pair's other robot, flat

    def exact(rows):
        me = rows // m
        d2 = jax.vmap(obstacles.closest_approach_sq)(flat_t[me], flat_p[me], flat_t[other[rows]], flat_p[other[rows]])
        return d2 < radius * radius

    hit = sparse.update_where(near, exact, jnp.zeros(n * agents * m, bool), max(1, n * agents * m // 32))
    return jnp.any(hit.reshape(n, agents, m), axis=-1)


def vector_step(key: jax.Array, fs: FleetState, action: jax.Array, fp: FleetParams):
    """`step` for `n` fleets (actions and every output flat, one row per robot [n N, ...]): the exact
    collision test only for the pairs close enough to meet (`vector_collisions`), and only the fleets whose
    episode ended reset (`sparse.update_where`): the same results."""
    n = fs.clock.shape[0]
    keys = jax.random.split(key, n)
    mv = vector_moves(fs, action, fp)
    hit = vector_collisions(fs, mv[3], mv[4], nav.hit_radius(fp.env))
    stepped = jax.vmap(outcome, (0, 0, 0, None))(fs, mv, hit, fp)
    nxt, r, term, trunc, info, over = jax.vmap(_renewed, (0, 0, 0, None))(keys, fs, stepped, fp)
    reset_keys = jax.vmap(jax.random.fold_in, (0, None))(keys, RESET_STREAM)
    fresh = lambda rows: jax.vmap(reset_state, (0, None))(reset_keys[rows], fp)
    nxt = sparse.update_where(over, fresh, nxt, max(1, n // 8))
    obs = jax.vmap(observe, (0, None))(nxt, fp)
    return (flat(obs, n, fp.agents), nxt, *flat((r, term, trunc, info), n, fp.agents))


def env_of(params: nav.EnvParams | FleetParams) -> nav.EnvParams:
    """One robot's EnvParams: `params` itself, or a fleet's `env`."""
    return params.env if isinstance(params, FleetParams) else params


def robots_of(fs: FleetState | nav.EnvState) -> nav.EnvState:
    """Every robot's state, flat [n N, ...] (of `n` fleets) or [N, ...] (of one); single-agent states as
    they are."""
    if isinstance(fs, nav.EnvState):
        return fs
    r = fs.robots
    if fs.clock.ndim == 0:
        return r
    n, agents = fs.active.shape
    return flat(r, n, agents)
