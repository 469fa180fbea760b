"""A training run on the host: chunks of the compiled program, greedy evaluation, checkpoints, files.

The output folder holds `checkpoint.ckpt` (config, map, full state: loadable by eval.py and --resume),
`metrics.csv` (one row per chunk and seed; byte-identical for the same seed and config on CPU),
`timing.csv` (wall-clock per chunk, and elapsed since the start including set-up and compilation) and
`curves.png`.
"""
from __future__ import annotations

import csv
import glob
import io
import math
import os
import signal
import sys
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from jaxnav import buffer, checkpoint, compiler, ddpg, env, mapgen, obstacles, parallel, physics, plot, rollout, trainer
from jaxnav.config import TrainConfig
from jaxnav.maps import MAX_PAIRS, MapData, MapError, build_map, goal_pairs, load_map, resolve_map_path

COLUMNS = ["seed", "chunk", "env_steps", "greedy_success", "success_rate", "ep_return", "ep_length", "episodes",
           "reward", "contact", "saturation", "critic_loss", "actor_loss", "q_mean"]
OBSTACLE_COLUMNS = ["greedy_collision", "collision_rate"]  # appended when the run has moving obstacles


def columns(cfg: TrainConfig) -> list[str]:
    """metrics.csv's columns for a config (the static environment's are unchanged)."""
    return COLUMNS + (OBSTACLE_COLUMNS if cfg.obstacles else [])


class RunError(RuntimeError):
    """A run that stopped for a reason the user can act on (the message says which)."""


class Setup(NamedTuple):
    """Everything compiled or precomputed for a config."""

    maps: list[MapData]  # the training bank (one map for most runs)
    params: env.EnvParams  # training env
    init: Callable  # keys [S] -> TrainState [R] (R: seeds, or data-parallel replicas)
    run_chunk: Callable  # (TrainState [R], params) -> (TrainState, IterMetrics [R, chunk])
    evaluate: Callable  # (actor params [S], key) -> Episodes [S, eval_episodes]
    layout: parallel.Layout


STARTS_PER_GOAL = 256  # rows per goal cell in a geodesic start/goal table


def bank_for(cfg: TrainConfig, stored: list[tuple[str, np.ndarray]] | None = None) -> list[MapData]:
    """The training maps of a config: the --map files (globs expanded) then the --procedural ones; or the
    maps `stored` in a checkpoint. Raises MapError naming the file that cannot be used."""
    kw = dict(min_clearance=cfg.min_clearance, min_goal_dist=cfg.min_goal_dist)
    if stored is not None:
        return [build_map(b, name=n, **kw) for n, b in stored]
    maps = []
    for name in cfg.map_names:
        path = resolve_map_path(name)
        found = sorted(glob.glob(path)) if glob.has_magic(path) else [path]
        if not found:
            raise MapError(f"map {name}: the pattern matches no file")
        maps += [load_map(f, cfg.unknown_free, **kw) for f in found]
    for i in range(cfg.procedural):
        kind, blocked = mapgen.procedural_map(cfg.procedural_size, cfg.procedural_seed + i)
        maps.append(build_map(blocked, name=f"procedural-{cfg.procedural_seed + i}-{kind}", **kw))
    for m in maps if cfg.obstacles else []:
        try:
            obstacles.check_room(m.wall_dist, cfg.obstacle_radius, m.name)
        except ValueError as e:
            raise MapError(str(e)) from None
    return maps


def tables_for(maps: list[MapData], cfg: TrainConfig, seed: int, n_goals: int) -> list[np.ndarray]:
    """Start/goal tables of equal length (so each map is drawn equally often): each map's own table
    under euclidean guidance, `n_goals` goal cells per map under geodesic guidance."""
    if cfg.guidance == "geodesic":
        tables = [goal_pairs(m, n_goals, STARTS_PER_GOAL, seed, cfg.min_goal_dist) for m in maps]
    else:
        kw = dict(min_clearance=cfg.min_clearance, min_goal_dist=cfg.min_goal_dist)
        tables = [m.pairs if seed == 0 else build_map(m.blocked, name=m.name, seed=seed, **kw).pairs for m in maps]
    n = min(len(t) for t in tables)
    return [t[:n] for t in tables]


def env_consts(cfg: TrainConfig) -> dict:
    """The environment constants a config sets (keywords of `env.make_bank_params`)."""
    return dict(use_margin=0.0 if cfg.no_margin else 1.0, max_steps=cfg.max_steps, n_obstacles=cfg.obstacles,
                min_obstacles=cfg.obstacles_min, obstacle_radius=cfg.obstacle_radius, obstacle_speed=cfg.obstacle_speed,
                collision_penalty=cfg.collision_penalty, **{k: getattr(cfg, k) for k in env.COURSES})


def env_params_for(maps: list[MapData], cfg: TrainConfig, seed: int = 0, n_goals: int | None = None) -> env.EnvParams:
    """Training-environment params of a config: the bank, its tables (drawn with `seed`), the constants.
    Raises MapError naming a map without room for the config's moving obstacles."""
    tables = tables_for(maps, cfg, seed, n_goals or cfg.goals_per_map)
    try:
        return env.make_bank_params(maps, tables, guidance=cfg.guidance, **env_consts(cfg))
    except ValueError as e:
        raise MapError(str(e)) from None


def eval_params_for(maps: list[MapData], cfg: TrainConfig) -> env.EnvParams:
    """The params of the greedy evaluation after each chunk: the bank with start/goal tables of its own."""
    return env_params_for(maps, cfg, seed=1, n_goals=max(4, min(cfg.goals_per_map, -(-cfg.eval_episodes // len(maps)))))


def make_setup(cfg: TrainConfig, maps: list[MapData]) -> Setup:
    """Both start/goal tables (evaluation draws fresh pairs from its own) and the jitted functions of the
    config's device layout (`jaxnav.parallel`): seeds vmapped (and sharded over the devices), or one
    agent's replicas in `shard_map` with their gradients averaged."""
    layout = parallel.layout_for(cfg)
    params = env_params_for(maps, cfg)
    eval_params = eval_params_for(maps, cfg)
    act = trainer.policy(ddpg.make_networks(cfg))
    evaluate = jax.vmap(lambda ap, k: rollout.run_greedy(act, ap, eval_params, k, cfg.eval_episodes), in_axes=(0, None))
    if layout.mode == "data":
        local = parallel.local_config(cfg, layout)
        nets = ddpg.make_networks(local, axis_name=parallel.AXIS)
        replicas = jnp.arange(layout.replicas)
        init = lambda keys: jax.vmap(lambda r: trainer.init_state(keys[0], params, local, replica=r))(replicas)
        chunk = parallel.replica_map(lambda ts, p: trainer.run_iterations(ts, p, nets, local, cfg.chunk_iters), layout)
    else:
        nets = ddpg.make_networks(cfg)
        init = jax.vmap(lambda k: trainer.init_state(k, params, cfg))
        chunk = jax.vmap(lambda ts, p: trainer.run_iterations(ts, p, nets, cfg, cfg.chunk_iters), in_axes=(0, None))
    if layout.mode == "single":
        jitted = (compiler.jit(init), compiler.jit(chunk, donate_argnums=0), compiler.jit(evaluate))
    else:
        s, r = layout.sharded(), layout.replicated()
        params = jax.device_put(params, r)
        jitted = (compiler.jit(init, out_shardings=s), compiler.jit(chunk, donate_argnums=0, out_shardings=(s, s)),
                  compiler.jit(evaluate, out_shardings=r))
    return Setup(maps, params, *jitted, layout)


def estimate_bytes(cfg: TrainConfig, map_shape: tuple[int, int], n_maps: int = 1) -> dict[str, int]:
    """Memory a run needs, from shapes alone: replay buffer, map bank and per-environment state."""
    per_transition = sum(int(np.prod(x.shape)) * x.dtype.itemsize
                         for x in jax.tree_util.tree_leaves(buffer.transition_spec(cfg.obstacles)))
    buf = cfg.buffer_size * per_transition * cfg.num_seeds
    h, w = map_shape
    pad = 2 * physics.PAD
    per_map = 4 * ((h + pad) * (w + pad) + h * w)
    if cfg.guidance == "geodesic":
        per_map += 20 * cfg.goals_per_map * STARTS_PER_GOAL + 4 * cfg.goals_per_map * (h + 4) * (w + 4)
    else:
        per_map += 20 * MAX_PAIRS
    maps = 2 * n_maps * per_map  # training and evaluation copies
    # per env and step: observation, state, action, transition and their auto-reset copies (~4 KB, twice
    # that with the obstacles' patch channel, plus their centres)
    envs = (cfg.num_envs + cfg.eval_episodes) * cfg.num_seeds * (4096 * (2 if cfg.obstacles else 1) + 256 * cfg.obstacles)
    # the device copy, the host copy made for the checkpoint and its serialised bytes
    return {"buffer": buf, "maps": maps, "envs": envs, "total": 3 * buf + maps + envs + 256 * 2**20}


def available_bytes() -> int:
    """Physical memory available now (Linux), or a large number where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 1 << 62


def summarise(m: trainer.IterMetrics, greedy: np.ndarray, chunk: int, env_steps: np.ndarray,
              greedy_collision: np.ndarray | None = None) -> list[dict]:
    """One metrics row per seed for a chunk of iterations (metrics leaves are [S, iters])."""
    m = jax.tree_util.tree_map(np.asarray, m)
    rows = []
    for s in range(m.reward.shape[0]):
        ep = float(m.episodes[s].sum())
        div = lambda x: float(x[s].sum()) / ep if ep else float("nan")
        rows.append({
            "seed": s, "chunk": chunk, "env_steps": int(env_steps[s]), "greedy_success": float(greedy[s]),
            "success_rate": div(m.successes), "ep_return": div(m.return_sum), "ep_length": div(m.length_sum),
            "episodes": int(ep), "reward": float(m.reward[s].mean()), "contact": float(m.contact[s].mean()),
            "saturation": float(m.saturation[s].mean()), "critic_loss": float(m.critic_loss[s].mean()),
            "actor_loss": float(m.actor_loss[s].mean()), "q_mean": float(m.q_mean[s].mean()),
            "collision_rate": div(m.collisions),
            "greedy_collision": float(greedy_collision[s]) if greedy_collision is not None else float("nan")})
    return rows


def csv_text(rows: list[dict], columns: list[str]) -> str:
    """Rows as CSV with a fixed float format (so equal runs give equal bytes)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in columns])
    return out.getvalue()


def nonfinite(m: trainer.IterMetrics, ts: trainer.TrainState, cfg: TrainConfig, start_steps: int) -> str | None:
    """A message naming the first non-finite loss or parameter, or None when all is finite."""
    for name in ("critic_loss", "actor_loss", "q_mean"):
        v = np.asarray(getattr(m, name))
        bad = ~np.isfinite(v)
        if bad.any():
            s, it = np.argwhere(bad)[0]
            return f"non-finite {name} at env step {start_steps + (it + 1) * cfg.num_envs:,} (seed {s})"
    for name, tree in (("actor parameters", ts.learner.actor), ("critic parameters", ts.learner.critic)):
        if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(tree)):  # host arrays
            return f"non-finite {name} after env step {int(np.max(np.asarray(ts.env_steps))):,}"
    return None


def mean_finite(values: list[float]) -> float:
    """The mean of the finite values (NaN where there are none: no episode ended)."""
    v = np.asarray(values, float)
    return float(v[np.isfinite(v)].mean()) if np.isfinite(v).any() else float("nan")


def draw_curves(rows: list[dict], path: str) -> None:
    """curves.png: episode return and success rates against environment steps, one line per seed."""
    seeds = sorted({r["seed"] for r in rows})
    by = {s: [r for r in rows if r["seed"] == s] for s in seeds}
    x = np.array([r["env_steps"] for r in by[seeds[0]]], float)
    ret = {f"seed {s}": np.array([r["ep_return"] for r in by[s]]) for s in seeds}
    succ = {f"greedy, seed {s}": np.array([r["greedy_success"] for r in by[s]]) for s in seeds}
    rates = np.array([[r["success_rate"] for r in by[s]] for s in seeds], float)
    seen = np.isfinite(rates).any(axis=0)  # chunks in which some seed finished an episode
    succ["training episodes (mean)"] = np.where(seen, np.nanmean(np.where(seen, rates, 0.0), axis=0), np.nan)
    img = plot.stack_vertical([
        plot.line_plot(x, succ, "success rate vs environment steps (greedy: fresh start/goal pairs)", ylim=(0, 1)),
        plot.line_plot(x, ret, "mean return of finished training episodes vs environment steps"),
    ])
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    checkpoint.atomic_write(path, buf.getvalue())


class Stop:
    """Ctrl-C (SIGINT) and SIGTERM set a flag; the run saves after the chunk in flight and exits."""

    def __init__(self):
        self.requested = False
        self.previous = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, h in self.previous.items():
            signal.signal(sig, h)


def config_hyper(cfg: TrainConfig, n: int) -> dict:
    """The learner's hyperparameters of a config as a state dict with n rows (seeds or replicas). A resumed
    run takes them from its config: it may go on with another --total-steps, hence another learning-rate
    schedule, and checkpoints from before the optimisers' settings were traced do not hold them."""
    rows = lambda x: np.repeat(np.asarray(x)[None], n, axis=0)
    return serialization.to_state_dict(jax.tree_util.tree_map(rows, ddpg.make_hyper(cfg)))


def seed_keys(cfg: TrainConfig) -> jax.Array:
    """One key per seed: seed i of the run uses cfg.seed + i."""
    return jnp.stack([jax.random.PRNGKey(cfg.seed + i) for i in range(cfg.num_seeds)])


def figure(value: float, spec: str) -> str:
    """`value` formatted by `spec`, or a dash as wide where it is NaN (no training episode ended in the chunk)."""
    return format(value, spec) if math.isfinite(value) else "-".rjust(len(format(0.0, spec)))


def progress_line(steps: int, total: int, rate: float, row: dict, width: int = 24) -> str:
    """The progress bar text: steps, steps per second, success rates, return."""
    done = min(1.0, steps / total)
    bar = "#" * int(done * width) + "." * (width - int(done * width))
    return (f"[{bar}] {steps:>11,}/{total:,} steps  {rate / 1e3:6.1f}k steps/s  greedy {row['greedy_success']:6.1%}"
            f"  train {figure(row['success_rate'], '6.1%')}  return {figure(row['ep_return'], '8.2f')}")


def train(cfg: TrainConfig, out_dir: str, resumed: checkpoint.Loaded | None = None, log=None,
          maps: list[MapData] | None = None) -> dict:
    """Run (or continue) training into `out_dir`; returns the summary. Raises RunError on a NaN stop.

    The maps are `maps` when given, else the resumed checkpoint's, else those the config names. Progress
    goes to `log`, by default the `sys.stderr` of the call (so a redirected stderr gets it).
    """
    t_start = time.time()
    log = sys.stderr if log is None else log
    if maps is None:
        maps = bank_for(cfg, resumed.bank if resumed is not None else None)
    setup = make_setup(cfg, maps)
    layout = setup.layout
    writer = jax.process_index() == 0  # across hosts only process 0 prints and writes
    log = log if writer else open(os.devnull, "w")
    ckpt_path = os.path.join(out_dir, checkpoint.FILENAME)
    rows, timing, first = [], [], 0
    if resumed is None:
        ts = setup.init(seed_keys(cfg))
    else:
        template = jax.eval_shape(setup.init, seed_keys(cfg))  # shapes only: no program to compile
        state = parallel.replicas_for(resumed.state, cfg, layout.replicas) if cfg.num_seeds == 1 else resumed.state
        hyper = config_hyper(cfg, template.env_steps.shape[0])
        state = {**state, "learner": {**state["learner"], "hyper": hyper}}
        ts = parallel.put(checkpoint.restore_into(template, state, ckpt_path), layout)
        rows, timing, first = resumed.extra["rows"], resumed.extra["timing"], resumed.extra["chunks"]
    offset = timing[-1]["elapsed_s"] if timing else 0.0  # wall time of the earlier processes of this run
    fields = setup.params.fields.shape[0] if cfg.guidance == "geodesic" else 0
    print(f"map bank: {len(maps)} map(s) of {setup.params.map_hw[0]}x{setup.params.map_hw[1]}, {fields:,} distance "
          f"fields, {env.nbytes(setup.params) / 2**20:.1f} MiB (training tables; evaluation has its own)",
          file=log, flush=True)
    mb = buffer.nbytes(jax.tree_util.tree_map(lambda x: x[0], ts.buffer)) / 2**20
    per = "device" if layout.mode == "data" else "seed"
    print(f"replay buffer: {cfg.buffer_size:,} transitions, {mb:.1f} MiB per {per} x {layout.replicas} {per}(s)"
          + (f"; {layout.mode} over {len(layout.devices)} devices" if layout.mode != "single" else ""),
          file=log, flush=True)
    t0 = time.time()
    run_chunk = setup.run_chunk.lower(ts, setup.params).compile()
    first_replica = (lambda t: jax.tree_util.tree_map(lambda x: x[:1], t)) if layout.mode == "data" else (lambda t: t)
    policy = lambda ts: first_replica(ddpg.policy_params(ts.learner, cfg.policy))
    steps_of = lambda state: (np.sum(state.env_steps, keepdims=True) if layout.mode == "data"
                              else np.asarray(state.env_steps))  # per seed (a data-parallel run: all devices)
    evaluate = setup.evaluate.lower(policy(ts), jax.random.PRNGKey(0)).compile()
    compile_s = time.time() - t0
    cache = jax.config.jax_compilation_cache_dir
    print(f"compiled the training program in {compile_s:.1f} s" + (f" (compilation cache: {cache})" if cache else ""),
          file=log, flush=True)
    n_chunks = math.ceil(cfg.iterations / cfg.chunk_iters)
    total = n_chunks * cfg.chunk_iters * cfg.num_envs
    if total != cfg.total_steps:
        print(f"--total-steps {cfg.total_steps:,} rounds up to {total:,}: whole chunks of --chunk-iters "
              f"{cfg.chunk_iters} iterations of --num-envs {cfg.num_envs} steps", file=log, flush=True)
    status = "finished"
    state = parallel.gather(ts)  # the state on the host, after every chunk: checks, rows, checkpoint
    with Stop() as stop:
        for c in range(first, n_chunks):
            tc = time.time()
            start_steps = int(steps_of(state).max())
            ts, m = run_chunk(ts, setup.params)
            m, state = parallel.combine(parallel.gather(m), layout), parallel.gather(ts)
            bad = nonfinite(m, state, cfg, start_steps)
            if bad:
                raise RunError(f"{bad}; stopped, the last good checkpoint is kept in {ckpt_path}")
            ep = parallel.gather(evaluate(policy(ts), jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 10_000 + c)))
            greedy = np.asarray(ep.success).mean(axis=1)
            new = summarise(m, greedy, c, steps_of(state), np.asarray(ep.collided).mean(axis=1))
            rows += new
            dt = time.time() - tc
            timing.append({"chunk": c, "wall_s": dt, "elapsed_s": offset + time.time() - t_start,
                           "env_steps_per_s": cfg.chunk_iters * cfg.num_envs * cfg.num_seeds / dt})
            if writer:
                save_outputs(out_dir, cfg, setup.maps, state, rows, timing, c + 1)
            steps = int(steps_of(state).max())
            mean_row = {k: mean_finite([r[k] for r in new]) for k in ("greedy_success", "success_rate", "ep_return")}
            print(progress_line(steps, total, timing[-1]["env_steps_per_s"], mean_row), file=log, flush=True)
            if stop.requested and c + 1 < n_chunks:
                status = "interrupted"
                break
    final = rows[-cfg.num_seeds:]
    wall = time.time() - t_start
    summary = {"status": status, "env_steps": int(steps_of(state).max()), "wall_s": wall,
               "compile_s": compile_s, "greedy_success": [r["greedy_success"] for r in final],
               "eval_episodes": cfg.eval_episodes, "out": out_dir}
    return summary


def save_outputs(out_dir: str, cfg: TrainConfig, maps: list[MapData], ts: trainer.TrainState, rows: list[dict],
                 timing: list[dict], chunks: int) -> None:
    """Checkpoint first, then the files derived from it, each written atomically."""
    extra = {"chunks": chunks, "rows": rows, "timing": timing}
    checkpoint.save(os.path.join(out_dir, checkpoint.FILENAME), cfg, [(m.name, m.blocked) for m in maps],
                    jax.device_get(ts), extra)
    checkpoint.atomic_write(os.path.join(out_dir, "metrics.csv"), csv_text(rows, columns(cfg)).encode())
    checkpoint.atomic_write(os.path.join(out_dir, "timing.csv"),
                            csv_text(timing, ["chunk", "wall_s", "elapsed_s", "env_steps_per_s"]).encode())
    draw_curves(rows, os.path.join(out_dir, "curves.png"))
