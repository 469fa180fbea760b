"""A training run on the host: chunks of the compiled program, greedy evaluation, checkpoints, files.

The output folder holds `checkpoint.ckpt` (config, map, full state: loadable by eval.py and --resume),
`metrics.csv` (one row per chunk and seed; byte-identical for the same seed and config on CPU),
`timing.csv` (wall-clock per chunk, and elapsed since the start including set-up and compilation) and
`curves.png`.
"""
from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

from jaxnav.config import TrainConfig
from jaxnav.env import fleet, nav
from jaxnav.learn import buffer, ddpg
from jaxnav.maps.grid import MapData
from jaxnav.train import checkpoint, parallel, trainer
from jaxnav.train.bank import bank_for
from jaxnav.train.records import (
    columns,
    csv_text,
    draw_curves,
    log_rows,
    mean_finite,
    metric_rows,
    progress_line,
    tensorboard,
)
from jaxnav.train.setup import config_hyper, make_setup, seed_keys
from jaxnav.train.stop import Stop


class RunError(RuntimeError):
    """A run that stopped for a reason the user can act on (the message says which)."""


def nonfinite(m: trainer.IterMetrics, ts: trainer.TrainState, cfg: TrainConfig, start_steps: int) -> str | None:
    """A message naming the first non-finite loss or parameter, or None when all is finite."""
    for name in ("critic_loss", "actor_loss", "q_mean"):
        v = np.asarray(getattr(m, name))
        bad = ~np.isfinite(v)
        if bad.any():
            s, it = np.argwhere(bad)[0]
            return f"non-finite {name} at env step {start_steps + (it + 1) * cfg.steps_per_iter:,} (seed {s})"
    for name, tree in (("actor parameters", ts.learner.actor), ("critic parameters", ts.learner.critic)):
        if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(tree)):  # host arrays
            return f"non-finite {name} after env step {int(np.max(np.asarray(ts.env_steps))):,}"
    return None


def train(cfg: TrainConfig, out_dir: str, resumed: checkpoint.Loaded | None = None, log=None,
          maps: list[MapData] | None = None, board_dir: str | None = None) -> dict:
    """Run (or continue) training into `out_dir`; returns the summary. Raises RunError on a NaN stop.

    The maps are `maps` when given, else the resumed checkpoint's, else those the config names. Progress
    goes to `log`, by default the `sys.stderr` of the call (so a redirected stderr gets it), and with
    `board_dir` every metrics row to TensorBoard there too.
    """
    t_start = time.time()
    log = sys.stderr if log is None else log
    if maps is None:
        maps = bank_for(cfg, resumed.bank if resumed is not None else None)
    setup = make_setup(cfg, maps)
    layout = setup.layout
    writer = jax.process_index() == 0  # across hosts only process 0 prints and writes
    log = log if writer else open(os.devnull, "w")
    board = tensorboard(board_dir) if board_dir and writer else None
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
    env = fleet.env_of(setup.params)
    fields = env.map.fields.shape[0] if cfg.guidance == "geodesic" else 0
    print(f"map bank: {len(maps)} map(s) of {env.map.hw[0]}x{env.map.hw[1]}, {fields:,} distance "
          f"fields, {nav.nbytes(env) / 2**20:.1f} MiB (training tables; evaluation has its own)",
          file=log, flush=True)
    mb = buffer.nbytes(jax.tree_util.tree_map(lambda x: x[0], ts.buffer)) / 2**20
    per = "device" if layout.mode == "data" else "seed"
    print(f"replay buffer: {cfg.buffer_size:,} transitions, {mb:.1f} MiB per {per} x {layout.replicas} {per}(s)"
          + (f"; {layout.mode} over {len(layout.devices)} devices" if layout.mode != "single" else ""),
          file=log, flush=True)
    t0 = time.time()
    print("compiling the training program and its evaluation (the cache makes a later run of this config quick)",
          file=log, flush=True)
    run_chunk = setup.run_chunk.lower(ts, setup.params).compile()
    first_replica = (lambda t: jax.tree_util.tree_map(lambda x: x[:1], t)) if layout.mode == "data" else (lambda t: t)
    acting = lambda ts: first_replica(ddpg.policy_params(ts.learner, cfg.policy))  # the actor evaluated
    steps_of = lambda state: (np.sum(state.env_steps, keepdims=True) if layout.mode == "data"
                              else np.asarray(state.env_steps))  # per seed (a data-parallel run: all devices)
    greedy = setup.greedy.lower(acting(ts), jax.random.PRNGKey(0)).compile()
    compile_s = time.time() - t0
    cache = jax.config.jax_compilation_cache_dir
    print(f"compiled the training program in {compile_s:.1f} s" + (f" (compilation cache: {cache})" if cache else ""),
          file=log, flush=True)
    total = cfg.steps_run
    n_chunks = total // (cfg.chunk_iters * cfg.steps_per_iter)
    if total != cfg.total_steps:
        print(f"--total-steps {cfg.total_steps:,} rounds up to {total:,}: whole chunks of --chunk-iters "
              f"{cfg.chunk_iters} iterations of --num-envs {cfg.num_envs} steps"
              + (f" of --agents {cfg.agents} robots" if cfg.agents > 1 else ""), file=log, flush=True)
    status = "finished"
    state = parallel.gather(ts)  # the state on the host, after every chunk: checks, rows, checkpoint
    last_greedy = mean_finite([r["greedy_success"] for r in rows[-cfg.num_seeds:]]) if rows else float("nan")
    with Stop() as stop:
        for c in range(first, n_chunks):
            tc = time.time()
            start_steps = int(steps_of(state).max())
            ts, m = run_chunk(ts, setup.params)
            m, state = parallel.combine(parallel.gather(m), layout), parallel.gather(ts)
            bad = nonfinite(m, state, cfg, start_steps)
            if bad:
                raise RunError(f"{bad}; stopped, the last good checkpoint is kept in {ckpt_path}")
            if (c + 1) % cfg.eval_every == 0 or c + 1 == n_chunks or stop.requested:  # the last chunk run, always
                ep = parallel.gather(greedy(acting(ts), jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 10_000 + c)))
                success, collided = np.asarray(ep.success).mean(axis=1), np.asarray(ep.collided).mean(axis=1)
                last_greedy = mean_finite(list(success))
            else:
                success = collided = np.full(cfg.num_seeds, np.nan)
            new = metric_rows(m, success, c, steps_of(state), collided)
            rows += new
            if board is not None:
                log_rows(board, new, columns(cfg))
            dt = time.time() - tc
            timing.append({"chunk": c, "wall_s": dt, "elapsed_s": offset + time.time() - t_start,
                           "env_steps_per_s": cfg.chunk_iters * cfg.steps_per_iter * cfg.num_seeds / dt})
            if writer:
                save_outputs(out_dir, cfg, setup.maps, state, rows, timing, c + 1)
            steps = int(steps_of(state).max())
            mean_row = {k: mean_finite([r[k] for r in new]) for k in ("success_rate", "ep_return")}
            mean_row["greedy_success"] = last_greedy  # the latest evaluation's
            walls = [t["wall_s"] for t in timing[-(c + 1 - first):]]  # the chunks this process ran
            eta = (n_chunks - c - 1) * sum(walls) / len(walls)
            print(progress_line(steps, total, timing[-1]["env_steps_per_s"], mean_row, eta), file=log, flush=True)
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
