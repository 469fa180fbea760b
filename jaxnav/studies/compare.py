"""jaxnav's trainer against another library's on the same map: rejax's TD3, greedy success against
wall-clock on the same machine and the same evaluation episodes.

    python -m venv cmp && cmp/bin/pip install rejax==0.1.3 gymnax==0.0.9 distrax && cmp/bin/pip install -e .
    cmp/bin/python -m jaxnav.studies.compare --seeds 2 --seconds 240 --json docs/compare.json

rejax 0.1.3 takes gymnax 0.0.9's environments, whose `step` returns five values (obs, state, reward,
done, info) and selects the reset observation with one `lax.select`; `Gymnax009` below is that shim
around `jaxnav.env` (flat observations, the time limit folded into `done`, so rejax learns truncation
as termination: its TD3 stores one `done`). Both trainers are evaluated after every chunk on the same
1000 fresh start/goal pairs that `train.py`'s own evaluation uses (the greedy policy; rejax's actor
on the flattened observation). Each side's clock includes its compilation.
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
from flax import struct

from jaxnav import compiler
from jaxnav.config import PAPER, STUDY_STEPS, TrainConfig
from jaxnav.control import rollout
from jaxnav.env import nav
from jaxnav.train import bank, loop


def gymnax009_env(params: nav.EnvParams):
    """(environment, params) in gymnax 0.0.9's API, built on the installed gymnax's base class."""
    from gymnax.environments import environment, spaces

    @struct.dataclass
    class Params:
        inner: nav.EnvParams
        max_steps_in_episode: int = struct.field(pytree_node=False, default=400)

    class Gymnax009(environment.Environment):
        def reset_env(self, key, p):
            obs, state = nav.reset(key, p.inner)
            return nav.flatten(obs), state

        def step_env(self, key, state, action, p):
            nxt, reward, terminated, info = nav.step_env(state, action, p.inner, key)
            done = terminated | (nxt.time >= p.inner.max_steps)
            return nav.flatten(nav.observe(nxt, p.inner)), nxt, reward, done, info

        def action_space(self, p=None):
            return spaces.Box(-1.0, 1.0, (2,), jnp.float32)

        def observation_space(self, p=None):
            n = params.patch_size**2 + 2
            return spaces.Box(-1.0, 1.0, (n,), jnp.float32)

        @property
        def default_params(self):
            return Params(inner=params, max_steps_in_episode=int(params.max_steps))

    e = Gymnax009()
    return e, e.default_params


def evaluation(cfg: TrainConfig):
    """The greedy evaluation of `train.py` for chunk c: (act on flat observations -> success [1000]) -> fn."""
    maps = bank.bank_for(cfg)
    params = bank.eval_params_for(maps, cfg)

    def fn(act, actor_params, chunk: int):
        key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 10_000 + chunk)
        policy = lambda p, obs, state: act(p, nav.flatten(obs))
        return rollout.run_greedy(policy, actor_params, params, key, cfg.eval_episodes).success.mean()

    return compiler.jit(fn, static_argnums=0), maps


def rejax_run(seed: int, seconds: float, chunk_steps: int) -> list[dict]:
    """rejax's TD3 on train.png (512 envs, 4 updates of batch 256 per 512 steps, lr 1e-3) until `seconds`
    have passed: greedy success after every `chunk_steps` env steps."""
    from rejax import TD3

    cfg = TrainConfig(seed=seed, total_steps=STUDY_STEPS, **PAPER)
    maps = bank.bank_for(cfg)
    shim, shim_params = gymnax009_env(bank.env_params_for(maps, cfg))
    algo = TD3.create(env=shim, env_params=shim_params, num_envs=512, total_timesteps=chunk_steps,
                      eval_freq=chunk_steps, skip_initial_evaluation=True, buffer_size=500_000, fill_buffer=25_600,
                      batch_size=256, learning_rate=1e-3, num_epochs=4, gamma=0.99)
    algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))
    train = jax.jit(lambda ts: algo.train(train_state=ts)[0])
    evaluate, _ = evaluation(cfg)
    act = lambda p, obs: algo.actor.apply(p, obs)
    t0 = time.time()
    ts = algo.init_state(jax.random.PRNGKey(seed))
    rows, chunk = [], 0
    while time.time() - t0 < seconds:
        ts = jax.block_until_ready(train(ts))
        success = float(evaluate(act, ts.actor_ts.params, chunk))
        rows.append({"env_steps": int(ts.global_step), "elapsed_s": time.time() - t0, "greedy_success": success})
        print(f"rejax TD3 seed {seed}: {rows[-1]['env_steps']:>9,} steps {rows[-1]['elapsed_s']:6.0f} s  "
              f"greedy {success:.1%}", flush=True)
        chunk += 1
    return rows


def jaxnav_run(seed: int, out: str) -> list[dict]:
    """`python train.py --seed S` (defaults): its own evaluation after every chunk (the same episodes)
    against the elapsed time in its timing.csv."""
    import os

    from jaxnav.train import checkpoint
    os.makedirs(out, exist_ok=True)
    loop.train(TrainConfig(seed=seed, out=out, total_steps=STUDY_STEPS, **PAPER), out)
    ex = checkpoint.load(out).extra
    rows = [{"env_steps": r["env_steps"], "elapsed_s": t["elapsed_s"], "greedy_success": r["greedy_success"]}
            for r, t in zip(ex["rows"], ex["timing"])]
    print(f"jaxnav seed {seed}: {rows[-1]['elapsed_s']:.0f} s, greedy {rows[-1]['greedy_success']:.1%}", flush=True)
    return rows


def summary(rows: list[dict]) -> dict:
    """First time at >= 95%, the best and the last greedy success."""
    first = next((r for r in rows if r["greedy_success"] >= 0.95), None)
    return {"first_95_s": first["elapsed_s"] if first else None, "first_95_steps": first["env_steps"] if first else None,
            "best": max(r["greedy_success"] for r in rows), "last": rows[-1]["greedy_success"],
            "last_s": rows[-1]["elapsed_s"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.compare", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--seconds", type=float, default=240.0, help="wall-clock budget per run, compile included")
    p.add_argument("--chunk-steps", type=int, default=51_200, help="rejax env steps between evaluations")
    p.add_argument("--json", default="docs/compare.json")
    p.add_argument("--out", default="runs/compare", help="folder for jaxnav's runs")
    ns = p.parse_args(argv)
    res = {"rejax_td3": {}, "jaxnav": {}, "seconds": ns.seconds}
    for seed in range(ns.seeds):
        res["rejax_td3"][seed] = rejax_run(seed, ns.seconds, ns.chunk_steps)
        res["jaxnav"][seed] = jaxnav_run(seed, f"{ns.out}/seed{seed}")
    res["summary"] = {k: {s: summary(v) for s, v in runs.items()} for k, runs in res.items() if isinstance(runs, dict)}
    with open(ns.json, "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
