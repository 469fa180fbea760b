"""The fleet study: a trained fleet against the baselines on the same fleets, and what fleets cost.

    python train.py --agents 8 --robot-radius 0.5 --num-envs 64 --out runs/fleet
    python -m jaxnav.studies.fleet runs/fleet --fleets 25 --json docs/fleet.json

- held out: 8 robots per map on the held-out families (`maps/families/`, never trained on), episodic,
  starts and goals `--min-clearance` from the walls (the family maps have few cells 3 cells clear);
- lifelong: `--robots` robots on the warehouse map (`maps/warehouse.png`) for `--horizon` steps;
- speed: robot-steps/s of `fleet.vector_step` at 512 environments x 8 robots against `nav.vector_step`
  at 4,096 single-robot environments (same robot, same bank, everything the trainer reads consumed), and
  one environment of `--big` robots on the warehouse map.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax

from jaxnav import compiler
from jaxnav.env import fleet, nav
from jaxnav.evaluation import fleet_eval
from jaxnav.maps.errors import MapError
from jaxnav.maps.families import FAMILIES
from jaxnav.maps.files import read_blocked
from jaxnav.studies.bench import consumed, env_throughput, timed, trainer_reads
from jaxnav.studies.robot import ESCAPES, PRIORITIZED, SHIELD, guard_of, named, write_json
from jaxnav.train import bank, checkpoint

CONTROLLERS = [("policy", "learned"), ("follow", "follow the guidance"), ("replan", "replan, foreseeing"),
               ("prioritized", "prioritized replanning"), ("mppi", "MPPI"), ("policy", "learned + shield")]
WAREHOUSE = os.path.join("maps", "warehouse.png")


def run_on(loaded, cfg, path: str, fleets: int, seed: int, controllers=CONTROLLERS) -> dict:
    """{controller label: summary with decision_ms} on one map."""
    out = {}
    blocked = read_blocked(path)
    for controller, label in controllers:
        ev = fleet_eval.on_map(loaded, cfg, path, blocked, fleets, seed, controller, guard=guard_of(label))
        mean = {k: sum(s[k] for s in ev.per_seed) / len(ev.per_seed) for k in ev.per_seed[0]}  # over a policy's seeds
        row = {**mean, "decision_ms": ev.decision_ms}
        out[label] = row
        print(f"{os.path.basename(path):14s} {label:24s} " + "  ".join(f"{k} {v:.4g}" for k, v in row.items()), flush=True)
    return out


def held_out(loaded, agents: int, fleets: int, min_clearance: float, seed: int,
             controllers=CONTROLLERS) -> tuple[dict, dict]:
    cfg = dataclasses.replace(loaded.config, min_clearance=min_clearance)
    cfg = fleet_eval.fleet_config(cfg, agents, "episodic", cfg.horizon, cfg.max_steps, cfg.robot)
    results, skipped = {}, {}
    for name in FAMILIES:
        try:
            results[name] = run_on(loaded, cfg, os.path.join("maps", "families", name), fleets, seed, controllers)
        except (MapError, ValueError) as e:
            skipped[name] = str(e)
            print(f"skipped {name}: {e}", flush=True)
    return results, skipped


def lifelong(loaded, robots: int, horizon: int, min_clearance: float, seed: int, controllers=CONTROLLERS) -> dict:
    cfg = dataclasses.replace(loaded.config, min_clearance=min_clearance)
    cfg = fleet_eval.fleet_config(cfg, robots, "lifelong", horizon, loaded.config.max_steps, cfg.robot)
    return run_on(loaded, cfg, WAREHOUSE, 1, seed, controllers)


def fleet_throughput(fp: fleet.FleetParams, n_envs: int, steps: int) -> float:
    """Robot-steps/s of `fleet.vector_step`, random actions, everything the trainer reads consumed."""
    def roll(key, fs):
        def body(s, k):
            k1, k2 = jax.random.split(k)
            obs, s, r, te, tr, info = fleet.vector_step(k2, s, nav.random_actions(k1, n_envs * fp.agents), fp)
            return s, consumed(trainer_reads(obs, r, te, tr, info)) + consumed(info["valid"])
        return jax.lax.scan(body, fs, jax.random.split(key, steps))

    fs = compiler.jit(fleet.vector_reset, static_argnums=2)(jax.random.PRNGKey(0), fp, n_envs)[1]
    fn = compiler.jit(roll).lower(jax.random.PRNGKey(1), fs).compile()
    return n_envs * fp.agents * steps / timed(fn, jax.random.PRNGKey(1), fs)


def speed(loaded, steps: int, big: int, min_clearance: float) -> dict:
    """The fleet's robot-steps/s against the single robot's, and one big fleet's."""
    cfg = loaded.config
    maps = bank.bank_for(cfg)
    single = bank.env_params_for(maps, dataclasses.replace(cfg, agents=1))
    fp = bank.env_params_for(maps, dataclasses.replace(cfg, agents=8, fleet="episodic"))
    one = env_throughput(single, [4096], steps)[0]["steps_per_s"]
    eight = fleet_throughput(fp, 512, steps)
    out = {"single_4096_envs": one, "fleet_512x8": eight, "fraction": eight / one}
    print(f"robot-steps/s: single robot, 4,096 envs {one:,.0f}; 512 fleets of 8 {eight:,.0f} ({eight / one:.1%})",
          flush=True)
    if big:
        wcfg = dataclasses.replace(cfg, agents=big, fleet="lifelong", min_clearance=min_clearance, map=WAREHOUSE,
                                   procedural=0)
        wp = bank.env_params_for(bank.bank_for(wcfg), wcfg)
        t = time.perf_counter()
        rate = fleet_throughput(wp, 1, max(4, steps // 8))
        out[f"warehouse_1x{big}"] = rate
        print(f"one warehouse fleet of {big:,} robots: {rate:,.0f} robot-steps/s ({time.perf_counter() - t:.0f} s "
              "with compiling)", flush=True)
    return out


def table(rows: dict, keys: list[str]) -> str:
    """A markdown table: one row per map and controller."""
    lines = ["| map | controller | " + " | ".join(keys) + " |", "|---|---|" + "---|" * len(keys)]
    for name, by_ctrl in rows.items():
        for label, r in by_ctrl.items():
            cells = [f"{r[k]:.1%}" if k in ("success", "collision", "deadlock") else f"{r[k]:.4g}" for k in keys]
            lines.append(f"| {name} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.fleet", description=__doc__.split("\n")[0])
    p.add_argument("run", help="the fleet's run folder")
    p.add_argument("--fleets", type=int, default=25, help="fleets of 8 per held-out map (default: %(default)s)")
    p.add_argument("--min-clearance", type=float, default=1.5)
    p.add_argument("--seed", type=int, default=0, help="the draw of the held-out fleets and the warehouse's "
                   "start (default: %(default)s; --json's rows are of one draw: give another --json for another)")
    p.add_argument("--robots", type=int, default=256, help="robots of the lifelong warehouse fleet (0: skip it)")
    p.add_argument("--horizon", type=int, default=2000)
    p.add_argument("--steps", type=int, default=100, help="steps timed per throughput figure (0: skip speed)")
    p.add_argument("--big", type=int, default=2000, help="robots of the one big warehouse fleet timed (0: skip it)")
    p.add_argument("--parts", default="held_out,lifelong,speed")
    p.add_argument("--json", default=None, help="write the results here (parts not run are kept from it)")
    p.add_argument("--policy-only", default=None, metavar="LABEL", help="held out: evaluate only the run's policy, as "
                   "LABEL, and add its rows to those in --json (the baselines' fleets are the same for every run); a "
                   f"LABEL ending in '{SHIELD}' runs it under the safety shield ('{ESCAPES}': with escapes; "
                   f"'{PRIORITIZED}': robot 0 first, each against the actions chosen before it; "
                   "' + shield, prioritized, escapes': both)")
    p.add_argument("--only", default=None, help="held out: evaluate only these controllers (comma-separated labels of "
                   "CONTROLLERS) and add their rows to those in --json")
    ns = p.parse_args(argv)
    try:
        guard_of(ns.policy_only or "")  # a bad label fails here, not as every map skipped
        loaded = checkpoint.load(ns.run)
        out = {}
        if ns.json and os.path.exists(ns.json):
            with open(ns.json) as f:
                out = json.load(f)
        out.setdefault("run", ns.run)
        parts = ns.parts.split(",")
        some = [("policy", ns.policy_only)] if ns.policy_only else [c for c in CONTROLLERS
                                                                   if ns.only and named(ns.only, c[1])]
        settings = {"fleets": ns.fleets, "agents": 8, "min_clearance": ns.min_clearance,
                    **({"seed": ns.seed} if ns.seed else {})}  # seed 0's files as before
        drawn = out.get("held_out_settings", {}).get("seed", 0)
        if "held_out" in parts and some and "held_out" in out and drawn != ns.seed:
            raise ValueError(f"--seed {ns.seed}: {ns.json} holds the fleets drawn with seed {drawn}; give another --json")
        if "held_out" in parts and some:
            out.setdefault("held_out_settings", settings)
            rows, _ = held_out(loaded, 8, ns.fleets, ns.min_clearance, ns.seed, some)
            for name, by_ctrl in rows.items():
                out.setdefault("held_out", {}).setdefault(name, {}).update(by_ctrl)
            if ns.policy_only:
                out.setdefault("runs", {})[ns.policy_only] = ns.run
        elif "held_out" in parts:
            out["held_out"], out["skipped"] = held_out(loaded, 8, ns.fleets, ns.min_clearance, ns.seed)
            out["held_out_settings"] = settings
        if "lifelong" in parts and ns.robots:
            rows = lifelong(loaded, ns.robots, ns.horizon, ns.min_clearance, ns.seed, some or CONTROLLERS)
            out["lifelong"] = {**out.get("lifelong", {}), **rows} if some else rows
            out["lifelong_settings"] = {"robots": ns.robots, "horizon": ns.horizon}
        if "speed" in parts and ns.steps:
            out["speed"] = speed(loaded, ns.steps, ns.big, ns.min_clearance)
    except (checkpoint.CheckpointError, MapError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if ns.json and not write_json(ns.json, out):
        return 2
    if "held_out" in out:
        print(table(out["held_out"], ["success", "collision", "deadlock", "makespan", "sum_of_costs", "decision_ms"]))
    if "lifelong" in out:
        print(table({"warehouse": out["lifelong"]}, ["throughput", "collisions_per_1000", "deadlock", "decision_ms"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
