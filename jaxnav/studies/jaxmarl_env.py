"""JaxMARL's JaxNav environment, stepped as `bench.env_throughput` steps jaxnav's: a peer's figure for the
same machine. Imports only JAX and JaxMARL, so it runs in a venv of its own (JaxMARL is no dependency):

    python -m venv jm && jm/bin/pip install jaxmarl==0.2.0
    jm/bin/python jaxnav/studies/jaxmarl_env.py --beams 64 --envs 4096 --agents 1

Random continuous actions, the environment's own auto-reset (`MultiAgentEnv.step`), every observation,
reward and done consumed; its default map (`Grid-Rand-Poly`, 11x11 cells with 30% filled) and lidar
(ranges sampled every 0.05 cells up to 6). Agent-steps/s = envs x agents x steps / seconds, best of 3.
"""
from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp


def throughput(n_envs: int, agents: int, beams: int, steps: int) -> float:
    from jaxmarl.environments.jaxnav.jaxnav_env import JaxNav
    env = JaxNav(num_agents=agents, lidar_num_beams=beams)
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)

    def roll(key):
        obs, state = reset(jax.random.split(key, n_envs))

        def body(s, k):
            k_act, k_step = jax.random.split(k)
            acts = {a: jax.random.uniform(jax.random.fold_in(k_act, i), (n_envs, 2), minval=-1.0, maxval=1.0)
                    for i, a in enumerate(env.agents)}
            obs, s, r, d, _ = step(jax.random.split(k_step, n_envs), s, acts)
            total = sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree_util.tree_leaves((obs, r, d)))
            return s, total

        return jax.lax.scan(body, state, jax.random.split(key, steps))[1]

    fn = jax.jit(roll).lower(jax.random.PRNGKey(0)).compile()
    jax.block_until_ready(fn(jax.random.PRNGKey(1)))
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(fn(jax.random.PRNGKey(1)))
        best = min(best, time.perf_counter() - t)
    return n_envs * agents * steps / best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=4096)
    p.add_argument("--agents", type=int, default=1)
    p.add_argument("--beams", type=int, default=64)
    p.add_argument("--steps", type=int, default=20)
    ns = p.parse_args()
    rate = throughput(ns.envs, ns.agents, ns.beams, ns.steps)
    print(f"JaxMARL JaxNav {jax.__version__}: {ns.envs} envs x {ns.agents} agents, {ns.beams} beams: "
          f"{rate:,.0f} agent-steps/s")


if __name__ == "__main__":
    main()
