"""The trainer against the number of devices (`python -m jaxnav.studies.bench --devices 1,2,4`).

Each device count runs in a child process: on CPU the forced host devices must be set before JAX starts.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import jax

from jaxnav.config import PAPER, TrainConfig

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout: train.py
QUICK_NETWORK = {"conv": "4x3x2", "hidden": "32", "goal_features": 8}  # --quick's small network (compiles fast)


def devices_here(n: int, quick: bool, configs: dict[str, TrainConfig] | None = None) -> dict:
    """The trainer on n devices of this process: one agent data-parallel (env steps/s, updates/s of the
    global batch) and a sweep of 4 seeds spread over them (wall time of one chunk of every seed); or the
    runs `configs` names ({"data": ..., "seeds": ...}, each with its own maps and devices)."""
    from jaxnav.train import bank, setup
    base = TrainConfig(**PAPER, devices=n, buffer_size=51_200, warmup_steps=0, chunk_iters=5 if quick else 50,
                       eval_episodes=10, **(QUICK_NETWORK if quick else {}))
    configs = configs or {"data": dataclasses.replace(base, num_envs=64 if quick else 512),
                          "seeds": dataclasses.replace(base, num_envs=16 if quick else 128, num_seeds=4)}
    out = {"devices": n}
    for mode, cfg in configs.items():
        built = setup.make_setup(cfg, bank.bank_for(cfg))
        ts = built.init(setup.seed_keys(cfg))
        chunk = built.run_chunk.lower(ts, built.params).compile()
        ts, _ = chunk(ts, built.params)  # warm-up
        jax.block_until_ready(ts)
        t = time.perf_counter()
        ts, m = chunk(ts, built.params)
        jax.block_until_ready(m)
        dt = time.perf_counter() - t
        steps = cfg.chunk_iters * cfg.num_envs * cfg.num_seeds
        out[mode] = {"num_envs": cfg.num_envs, "num_seeds": cfg.num_seeds, "chunk_s": dt, "env_steps_per_s": steps / dt,
                     "updates_per_s": cfg.chunk_iters * cfg.updates_per_iter * cfg.num_seeds / dt}
    return out


def device_scaling(counts: list[int], quick: bool) -> list[dict]:
    """`devices_here` for each device count, each in a child process (on CPU with that many forced host
    devices: the flag must be set before JAX starts; on a GPU node the real devices)."""
    rows = []
    for n in counts:
        env_vars = dict(os.environ)
        if jax.default_backend() == "cpu":
            env_vars["XLA_FLAGS"] = (env_vars.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n}").strip()
        with tempfile.NamedTemporaryFile(suffix=".json") as f:
            cmd = [sys.executable, "-m", "jaxnav.studies.bench", "--devices-child", str(n), "--json", f.name]
            subprocess.run(cmd + (["--quick"] if quick else []), check=True, capture_output=True, env=env_vars, cwd=ROOT)
            rows.append(json.load(open(f.name)))
    return rows


def devices_table(rows: list[dict]) -> str:
    lines = [f"{'devices':>8} {'data: env steps/s':>18} {'updates/s':>10} {'seeds: 4-seed chunk s':>22}"]
    lines += [f"{r['devices']:>8} {r['data']['env_steps_per_s']:>18,.0f} {r['data']['updates_per_s']:>10,.1f} "
              f"{r['seeds']['chunk_s']:>22.2f}" for r in rows]
    return "\n".join(lines)
