"""Benchmarks: environment and trainer throughput, patch samplers, FLOP efficiency, memory.

    python -m jaxnav.studies.bench            # the full benchmark (several minutes on a 2-core CPU)
    python -m jaxnav.studies.bench --quick    # every part at small sizes and a small network, about a minute

Prints a table and writes JSON (and, in full mode, docs/scaling.png). Every figure comes from this run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import compiler, plot
from jaxnav.config import PAPER, TrainConfig
from jaxnav.control import controllers
from jaxnav.env import nav, physics
from jaxnav.env.numpy_env import NumpyNavEnv
from jaxnav.env.robot import Robot
from jaxnav.learn import buffer, ddpg
from jaxnav.maps import geodesic
from jaxnav.maps.files import resolve_map_path
from jaxnav.maps.grid import load_map, unique_cells
from jaxnav.studies.devices import QUICK_NETWORK, device_scaling, devices_here, devices_table
from jaxnav.train import trainer

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout: train.py

# reset and network init compiled (eagerly each would compile a hundred one-operation programs)
reset = jax.jit(nav.vector_reset, static_argnums=2)
init_learner = jax.jit(ddpg.init_learner, static_argnums=(1, 2))


def timed(fn, *args, repeats: int = 3) -> float:
    """Best wall time of `fn(*args)` over `repeats` calls (after one warm-up call)."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def machine() -> dict:
    """CPU model, core count and JAX version."""
    model = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            model = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": model, "cores": os.cpu_count(), "jax": jax.__version__, "backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()]}


def consumed(tree) -> jax.Array:
    """One number that depends on every element of `tree`, so XLA computes all of it (a benchmark that read
    only part of the observation would let XLA drop the rest of the step)."""
    return sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree_util.tree_leaves(tree))


def trainer_reads(obs: nav.Observation, r, terminated, truncated, info: dict) -> tuple:
    """What of a step the training loop uses (`trainer.py`): the whole observation for the actor; the
    reward, flags, next goal vector, next position, the discs' next centres, collision, contact and
    episode length for the buffer and the metrics (the buffer keeps positions, so the final patch is
    rebuilt when sampled, not here)."""
    return (obs, r, terminated, truncated, info["final_obs"].goal, info["final_pos"], info["final_obstacles"].pos,
            info["collision"], info["contact"], info["length"])


def rollout(params: nav.EnvParams, n: int, steps: int) -> tuple:
    """The benchmark's compiled rollout of n environments for `steps` steps with random actions, all that
    the training loop uses of each step consumed (`trainer_reads`): (program, its arguments, compile s)."""
    def roll(key, state):
        def body(s, k):
            k1, k2 = jax.random.split(k)
            obs, s, r, te, tr, info = nav.vector_step(k2, s, nav.random_actions(k1, n), params)
            return s, consumed(trainer_reads(obs, r, te, tr, info))
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    state = reset(jax.random.PRNGKey(0), params, n)[1]
    t = time.perf_counter()
    fn = compiler.jit(roll).lower(jax.random.PRNGKey(1), state).compile()
    return fn, (jax.random.PRNGKey(1), state), time.perf_counter() - t


def env_throughput(params: nav.EnvParams, sizes: list[int], steps: int) -> list[dict]:
    """Full environment steps per second (collision, reward, patch, auto-reset) with random actions
    (`rollout`)."""
    out = []
    for n in sizes:
        fn, args, compile_s = rollout(params, n, steps)
        out.append({"num_envs": n, "steps_per_s": n * steps / timed(fn, *args), "compile_s": compile_s})
    return out


def timed_together(programs: list[tuple], rounds: int) -> list[float]:
    """Best wall time of each `(program, args)` over `rounds` rounds that call each once in turn (after a
    warm-up call each): the machine's slow and fast spells fall on all of them alike, so their ratios
    hold steadier than timing one program after another (docs/speed.md)."""
    for fn, args in programs:
        jax.block_until_ready(fn(*args))
    best = [float("inf")] * len(programs)
    for _ in range(rounds):
        for i, (fn, args) in enumerate(programs):
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def against_static(m, cases: list[tuple], n: int, steps: int, rounds: int) -> tuple[float, list[float]]:
    """Env steps/s at n envs of the static point agent and of each `(robot, discs)` case (as `ROBOTS`),
    timed together."""
    params = [nav.make_params(m)] + [nav.make_params(m, discs=k, robot=robot) for robot, k in cases]
    best = timed_together([rollout(p, n, steps)[:2] for p in params], rounds)
    rates = [n * steps / b for b in best]
    return rates[0], rates[1:]


def numpy_throughput(m, steps: int) -> float:
    """The NumPy baseline: one environment stepped in a Python loop."""
    e = NumpyNavEnv(m, seed=0)
    e.reset()
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, 2))
    t = time.perf_counter()
    for a in acts:
        e.step(a)
    return steps / (time.perf_counter() - t)


def patch_throughput(params: nav.EnvParams, n: int) -> dict:
    """Patches per second for n agents: map_coordinates (reference) against the window-slice sampler."""
    h, w = nav.map_shape(params)
    pos = jax.random.uniform(jax.random.PRNGKey(0), (n, 2)) * jnp.array([h, w], jnp.float32)
    res = {}
    for name, f in (("map_coordinates", physics.patch_map_coordinates), ("slice", physics.patch_slice)):
        fn = compiler.jit(jax.vmap(lambda p, f=f: f(params.map.occupancy, p, params.patch_size)))
        res[name] = n / timed(fn, pos, repeats=10)
    a = jax.vmap(lambda p: physics.patch_map_coordinates(params.map.occupancy, p, params.patch_size))(pos)
    b = jax.vmap(lambda p: physics.patch_slice(params.map.occupancy, p, params.patch_size))(pos)
    res["max_abs_difference"] = float(jnp.max(jnp.abs(a - b)))
    return res


def geodesic_cost(name: str, n_goals: int, n_envs: int, steps: int) -> dict:
    """What geodesic guidance costs: building the distance-field table (its price at reset: fields are
    precomputed per goal cell, a reset is one table index) and the env step with it, against euclidean."""
    m = load_map(resolve_map_path(name))
    rng = np.random.default_rng(0)
    goals = unique_cells(m.pairs[:, 2:])
    goals = goals[rng.permutation(len(goals))[:n_goals]]
    build = lambda: geodesic.field_table(m.blocked, goals)
    table_s = timed(build)
    table = np.concatenate([np.asarray(m.pairs[:4096, :2]), np.repeat(goals, -(-4096 // len(goals)), axis=0)[:4096]], 1)
    rates = {}
    for mode in ("euclidean", "geodesic"):
        params = nav.make_bank_params([m], [table], guidance=mode)
        rates[mode] = env_throughput(params, [n_envs], steps)[0]["steps_per_s"]
    return {"map": name, "shape": list(m.blocked.shape), "goals": len(goals), "table_s": table_s,
            "ms_per_field": 1e3 * table_s / len(goals), "num_envs": n_envs,
            "env_steps_per_s": rates}


def obstacle_cost(m, sizes: list[int], k: int, steps: int, rounds: int) -> list[dict]:
    """The full env step with k moving obstacles against the static one, timed together, at each size."""
    out = []
    for n in sizes:
        static, (moving,) = against_static(m, [(Robot(), k)], n, steps, rounds)
        out.append({"num_envs": n, "obstacles": k, "static_steps_per_s": static, "steps_per_s": moving,
                    "fraction_of_static": moving / static})
    return out


ROBOTS = {  # the robot's costs: (robot, discs), each against the static point agent
    "body 0.5": (Robot(radius=0.5), 0),
    "diff drive, body 0.5, turned patch, 8 discs": (Robot(radius=0.5, drive="diff"), 8),
    "64-beam lidar, 8 discs": (Robot(sensor="lidar"), 8),
    "diff drive, body 0.5, 64-beam lidar, 8 discs": (Robot(radius=0.5, drive="diff", sensor="lidar"), 8),
}


def robot_cost(m, n: int, steps: int, rounds: int, cases: list[str] | None = None) -> dict:
    """Env steps/s at n envs of each `ROBOTS` case (or of `cases`) and of the static point agent, timed
    together, every observation consumed."""
    names = [name for name in ROBOTS if cases is None or name in cases]
    static, rates = against_static(m, [ROBOTS[name] for name in names], n, steps, rounds)
    rows = [{"robot": name, "steps_per_s": rate, "fraction_of_static": rate / static} for name, rate in zip(names, rates)]
    return {"num_envs": n, "static_steps_per_s": static, "rows": rows}


def robot_lines(r: dict) -> list[str]:
    return [f"env steps/s at {r['num_envs']} envs, the static point agent: {r['static_steps_per_s']:,.0f}"] + [
        f"  {row['robot']}: {row['steps_per_s']:,.0f} ({row['fraction_of_static']:.1%} of static)" for row in r["rows"]]


def controller_cost(name: str, n: int, k: int, window: int, network: dict | None = None) -> dict:
    """Milliseconds of one decision for n agents (observation included) with k obstacles: the policy (the
    default network, or `network`'s fields; its cost does not depend on training), the follower and the
    replanner (whole map and a window)."""
    m = load_map(resolve_map_path(name))
    params = nav.make_params(m, discs=k)
    states = reset(jax.random.PRNGKey(0), params, n)[1]
    cfg = TrainConfig(disc_count=k, **PAPER, **(network or {}))
    nets = ddpg.make_networks(cfg.learner)
    actor = init_learner(jax.random.PRNGKey(0), cfg.learner, params.patch_size).actor
    ctrls = {"policy": controllers.learned(ddpg.greedy_act(nets), actor), "follow": controllers.follow(),
             "replan": controllers.replan(params, m.blocked, states.goal),
             f"replan_window_{window}": controllers.replan(params, m.blocked, states.goal, window)}
    ms = {name: 1e3 * controllers.timing(c, params, states, repeats=3) for name, c in ctrls.items()}
    return {"map": name, "agents": n, "obstacles": k, "window": window, "decision_ms": ms}


def matmul_peak(n: int, jit=compiler.jit) -> float:
    """fp32 dense-matmul GFLOP/s of this machine (an n x n by n x n product), compiled by `jit`."""
    a = jnp.ones((n, n), jnp.float32)
    fn = jit(lambda x, y: x @ y)
    return 2 * n**3 / timed(fn, a, a, repeats=5) / 1e9


def update_flops(cfg: TrainConfig, params: nav.EnvParams, repeats: bool = True, jit=compiler.jit) -> tuple[float, float]:
    """XLA's FLOP count of one gradient step, and its achieved GFLOP/s: inside a scan of 20 updates as in
    training (or, with `repeats=False`, one jitted update: a rougher figure that compiles faster)."""
    nets = ddpg.make_networks(cfg.learner)
    ls = init_learner(jax.random.PRNGKey(0), cfg.learner, params.patch_size)
    b = cfg.batch_size
    batch = ddpg.Batch(patch=jnp.zeros((b, 11, 11)), goal=jnp.zeros((b, 2)), action=jnp.zeros((b, 2)),
                       reward=jnp.zeros(b), terminated=jnp.zeros(b), next_patch=jnp.zeros((b, 11, 11)),
                       next_goal=jnp.zeros((b, 2)))
    step = jit(lambda ls, k: ddpg.update(ls, batch, k, nets))
    compiled = step.lower(ls, jax.random.PRNGKey(0)).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    flops = float(cost.get("flops", float("nan")))

    def many(ls, key):  # 20 updates in a scan, as in training
        return jax.lax.scan(lambda s, k: (ddpg.update(s, batch, k, nets)[0], None), ls, jax.random.split(key, 20))[0]

    dt = timed(jit(many), ls, jax.random.PRNGKey(1)) / 20 if repeats else timed(compiled, ls, jax.random.PRNGKey(1))
    return flops, flops / dt / 1e9


def trainer_throughput(cfg: TrainConfig, params: nav.EnvParams, iters: int) -> dict:
    """Env steps and gradient updates per second of the fused loop (after compilation)."""
    cfg = dataclasses.replace(cfg, chunk_iters=iters, warmup_steps=0)
    tr = trainer.make_trainer(cfg)
    ts = tr.init(jax.random.PRNGKey(0), params)
    t = time.perf_counter()
    fn = tr.run_chunk.lower(ts, params).compile()
    compile_s = time.perf_counter() - t
    ts, _ = fn(ts, params)  # warm-up (the buffer fills a little)
    jax.block_until_ready(ts)
    t = time.perf_counter()
    ts, m = fn(ts, params)
    jax.block_until_ready(m)
    dt = time.perf_counter() - t
    return {"num_envs": cfg.num_envs, "env_steps_per_s": iters * cfg.num_envs / dt,
            "updates_per_s": iters * cfg.updates_per_iter / dt, "compile_s": compile_s}




def as_flags(fields: dict) -> list[str]:
    """Config fields as train.py flags: {"goal_features": 8} -> ["--goal-features", "8"]."""
    return [a for k, v in fields.items() for a in ("--" + k.replace("_", "-"), str(v))]


def training_memory(total_steps: int, extra: list[str] = (), cached: bool = False) -> dict:
    """Peak resident set of a `train.py --paper` run (plus `extra` flags) in a child process, and the
    replay buffer's share; compiled afresh, as a first run is, unless `cached`."""
    root = ROOT
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, os.path.join(root, "train.py"), "--paper", "--total-steps", str(total_steps), "--out",
               os.path.join(out, "run"), "--eval-episodes", "100", *extra]
        env = os.environ if cached else {**os.environ, compiler.CACHE_ENV: ""}
        subprocess.run(cmd, check=True, capture_output=True, cwd=root, env=env)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    buf = buffer.nbytes(buffer.init(TrainConfig().buffer_size))
    return {"peak_rss_bytes": peak, "buffer_bytes": buf, "buffer_share": buf / peak, "flags": list(extra)}


def measure(quick: bool) -> dict:
    m = load_map(resolve_map_path("train.png"))
    params = nav.make_params(m)
    sizes = [64] if quick else [1, 64, 512, 4096, 16384]
    res = {"machine": machine(), "quick": quick}
    res["env"] = env_throughput(params, sizes, 20 if quick else 200)
    res["numpy_steps_per_s"] = numpy_throughput(m, 500 if quick else 5000)
    best = max(r["steps_per_s"] for r in res["env"])
    res["speedup_vs_numpy"] = best / res["numpy_steps_per_s"]
    res["patch"] = patch_throughput(params, 512 if quick else 4096)
    res["geodesic"] = geodesic_cost("room16.png" if quick else "maze2.png", 16 if quick else 256, 64 if quick else 512,
                                    20 if quick else 200)
    res["obstacles"] = obstacle_cost(m, [64] if quick else [512, 4096], 8, 20 if quick else 200, 2 if quick else 8)
    whole = ["diff drive, body 0.5, 64-beam lidar, 8 discs"]  # --quick: the case that runs every part of the robot
    res["robot"] = robot_cost(m, 512 if quick else 4096, 20 if quick else 100, 2 if quick else 5, whole if quick else None)
    res["controllers"] = controller_cost("room16.png" if quick else "heldout/clutter.png", 16 if quick else 1000, 8,
                                         4 if quick else 12, QUICK_NETWORK if quick else None)
    side = 512 if quick else 2048  # the peak: the faster of XLA's defaults and the project's options
    res["compiler_options"] = compiler.options()
    res["matmul_gflops"] = {"xla_defaults": matmul_peak(side, jax.jit), "project": matmul_peak(side)}
    res["matmul_peak_gflops"] = max(res["matmul_gflops"].values())
    cfg = TrainConfig(**PAPER)
    small = dataclasses.replace(cfg, **QUICK_NETWORK)
    ucfg = dataclasses.replace(small, batch_size=64) if quick else cfg
    for name, jit in (("update", compiler.jit), ("update_xla_defaults", jax.jit)):
        flops, gflops = update_flops(ucfg, params, repeats=not quick, jit=jit)
        res[name] = {"flops": flops, "gflops": gflops, "fraction_of_peak": gflops / res["matmul_peak_gflops"]}
    res["update_by_batch"] = []
    for b in ([] if quick else [1024, 4096]):  # how the efficiency grows with the matmul sizes
        f, g = update_flops(dataclasses.replace(cfg, batch_size=b), params)
        res["update_by_batch"].append({"batch_size": b, "flops": f, "gflops": g,
                                       "fraction_of_peak": g / res["matmul_peak_gflops"]})
    tcfg = small if quick else cfg
    res["trainer"] = [trainer_throughput(dataclasses.replace(tcfg, num_envs=n, buffer_size=50_000), params,
                                         5 if quick else 50) for n in ([64] if quick else [64, 512, 4096])]
    quick_flags = as_flags({**QUICK_NETWORK, "chunk_iters": 5}) if quick else []
    res["memory"] = training_memory(5120 if quick else 256_000, quick_flags, cached=quick)  # --quick: a smoke test
    return res


def controller_line(c: dict) -> str:
    return (f"one decision for {c['agents']} agents on {c['map']} with {c['obstacles']} obstacles: "
            + ", ".join(f"{k} {v:.3g} ms" for k, v in c["decision_ms"].items()))


def geodesic_line(g: dict) -> str:
    return (f"geodesic fields on {g['map']} ({g['shape'][0]}x{g['shape'][1]}): {g['goals']} goals in {g['table_s']:.2f} s "
            f"= {g['ms_per_field']:.2f} ms per field; env steps/s at {g['num_envs']} envs: euclidean "
            f"{g['env_steps_per_s']['euclidean']:,.0f}, geodesic {g['env_steps_per_s']['geodesic']:,.0f}")


def table(res: dict) -> str:
    mc = res["machine"]
    lines = [f"machine: {mc['cpu']}, {mc['cores']} cores, JAX {mc['jax']} ({mc['backend']})",
             "", "environment (full step, random actions)", f"{'num_envs':>10} {'steps/s':>14} {'compile s':>10}"]
    lines += [f"{r['num_envs']:>10} {r['steps_per_s']:>14,.0f} {r['compile_s']:>10.2f}" for r in res["env"]]
    lines += [f"NumPy baseline (1 env, Python loop): {res['numpy_steps_per_s']:,.0f} steps/s; "
              f"best JAX / NumPy = {res['speedup_vs_numpy']:,.0f}x",
              f"patches/s: map_coordinates {res['patch']['map_coordinates']:,.0f}, slice {res['patch']['slice']:,.0f} "
              f"(max |difference| {res['patch']['max_abs_difference']:.1e})",
              geodesic_line(res["geodesic"]),
              *[f"env steps/s with {o['obstacles']} moving obstacles at {o['num_envs']} envs: {o['steps_per_s']:,.0f} "
                f"against {o['static_steps_per_s']:,.0f} without ({o['fraction_of_static']:.0%})" for o in res["obstacles"]],
              *robot_lines(res["robot"]),
              controller_line(res["controllers"]),
              f"fp32 matmul peak {res['matmul_peak_gflops']:.0f} GFLOP/s (XLA defaults "
              f"{res['matmul_gflops']['xla_defaults']:.0f}, project options {res['matmul_gflops']['project']:.0f}: "
              f"{res['compiler_options'] or 'none'})",
              f"one update {res['update']['flops'] / 1e6:.1f} MFLOP at {res['update']['gflops']:.1f} GFLOP/s = "
              f"{res['update']['fraction_of_peak']:.1%} of peak (with XLA defaults "
              f"{res['update_xla_defaults']['gflops']:.1f} GFLOP/s = {res['update_xla_defaults']['fraction_of_peak']:.1%})",
              *[f"  at batch {u['batch_size']}: {u['flops'] / 1e6:.0f} MFLOP at {u['gflops']:.1f} GFLOP/s = "
                f"{u['fraction_of_peak']:.1%} of peak" for u in res.get("update_by_batch", [])],
              "", "trainer (fused loop)", f"{'num_envs':>10} {'env steps/s':>14} {'updates/s':>10} {'compile s':>10}"]
    lines += [f"{r['num_envs']:>10} {r['env_steps_per_s']:>14,.0f} {r['updates_per_s']:>10,.0f} {r['compile_s']:>10.1f}"
              for r in res["trainer"]]
    mem = res["memory"]
    run = "a train.py --paper run" + (f" with {' '.join(mem['flags'])}" if mem.get("flags") else "")
    lines += [f"peak RSS of {run}: {mem['peak_rss_bytes'] / 2**20:,.0f} MiB, replay buffer "
              f"{mem['buffer_bytes'] / 2**20:.0f} MiB ({mem['buffer_share']:.0%})"]
    return "\n".join(lines)


def reported(res: dict, path: str, text: str) -> int:
    """Write one part's results as JSON and print them under the machine's line."""
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    mc = res["machine"]
    print(f"machine: {mc['cpu']}, {mc['cores']} cores, {mc['backend']}\n{text}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes and a small network, about a minute")
    p.add_argument("--json", default="bench.json", help="where to write the results")
    p.add_argument("--plot", default=None, help="scaling plot PNG (default: docs/scaling.png in full mode)")
    p.add_argument("--only-geodesic", action="store_true", help="only the geodesic-guidance costs (maze2, 256 goals)")
    p.add_argument("--devices", default=None, metavar="N,N,...",
                   help="only the trainer against the number of devices, e.g. 1,2,4 (forced host devices on CPU)")
    p.add_argument("--only-robot", action="store_true", help="only the robot's environment costs (4,096 envs)")
    p.add_argument("--devices-child", type=int, default=None, help=argparse.SUPPRESS)
    ns = p.parse_args(argv)
    if ns.devices_child is not None:
        with open(ns.json, "w") as f:
            json.dump(devices_here(ns.devices_child, ns.quick), f)
        return 0
    if ns.devices is not None:
        res = {"machine": machine(), "devices": device_scaling([int(n) for n in ns.devices.split(",")], ns.quick)}
        return reported(res, ns.json, devices_table(res["devices"]))
    if ns.only_robot:
        m = load_map(resolve_map_path("train.png"))
        res = {"machine": machine(), "robot": robot_cost(m, 512 if ns.quick else 4096, 20 if ns.quick else 100,
                                                                2 if ns.quick else 5)}
        return reported(res, ns.json, "\n".join(robot_lines(res["robot"])))
    if ns.only_geodesic:
        res = {"machine": machine(), "geodesic": geodesic_cost("maze2.png", 256, 512, 200)}
        return reported(res, ns.json, geodesic_line(res["geodesic"]))
    res = measure(ns.quick)
    with open(ns.json, "w") as f:
        json.dump(res, f, indent=1)
    print(table(res))
    plot_path = ns.plot or (None if ns.quick else "docs/scaling.png")
    if plot_path:
        x = np.log2([r["num_envs"] for r in res["env"]])
        img = plot.line_plot(x, {"env steps/s (millions)": np.array([r["steps_per_s"] for r in res["env"]]) / 1e6},
                             "environment steps/s vs log2(num_envs)")
        img.save(plot_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
