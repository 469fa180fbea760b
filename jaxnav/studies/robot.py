"""The robot study: a trained robot against the baselines under its kinematics, on the held-out map
families (`jaxnav.maps.families`), with 8 and 24 moving discs, every controller on the same episodes.

    python train.py --robot-drive diff --robot-radius 0.5 --robot-sensor lidar --disc-count 8 --out runs/robot
    python -m jaxnav.studies.robot runs/robot --episodes 500 --json docs/robot.json

Starts and goals need the clearance a jittered start of the body needs (`--min-clearance`, default
radius + 0.64 rounded up to a tenth); a map with no such cell is skipped and named. With `--bank N` the
run's first N training maps stand in for the families: settings (the shield's) are chosen there.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys

from jaxnav.control import shield
from jaxnav.env.robot import START_JITTER
from jaxnav.evaluation import evaluate
from jaxnav.maps.errors import MapError
from jaxnav.maps.families import FAMILIES
from jaxnav.train import checkpoint

WINDOW = 12  # the replanners plan on the 25 x 25 cells around the robot (the whole map: about 30x the compute)
CONTROLLERS = [("policy", 0, "learned"), ("follow", 0, "follow the guidance"), ("replan", 0, "replan every step"),
               ("replan", 16, "replan, foreseeing 16 steps"), ("mppi", 0, "MPPI")]  # (controller, horizon, label)
SHIELD = " + shield"  # a label ending so runs its controller under the safety shield
ESCAPES = " + shield, escapes"  # and so under the shield with escape continuations
PRIORITIZED = " + shield, prioritized"  # and so a fleet under the prioritized shield
# the shield's options a label may name: a flag alone, a number with its value (ShieldSpec's fields, whose
# annotations are strings under postponed evaluation)
OPTIONS = {f.name: {"bool": None, "int": int, "float": float}[f.type] for f in dataclasses.fields(shield.ShieldSpec)}


def guard_of(label: str) -> shield.ShieldSpec | None:
    """The shield a row's label asks for, None for none: `SHIELD` and any of its options after it, comma
    separated (`escapes`, `retreats`, `prioritized`, `horizon N`, `margin M`: " + shield, horizon 6, margin
    0.1")."""
    _, sep, tail = label.rpartition(SHIELD)
    if not sep or (tail and tail[:2] != ", "):
        return None
    asked = {}
    for option in tail.split(", ")[1:]:
        name, _, value = option.partition(" ")
        try:  # a flag alone, a number with its value: anything else raises
            asked[name] = True if OPTIONS[name] is None and not value else OPTIONS[name](value)
        except (KeyError, TypeError, ValueError):
            names = [n if kind is None else f"{n} N" for n, kind in OPTIONS.items()]
            raise ValueError(f"label {label!r}: the shield's options are "
                             f"{', '.join(map(repr, names[:-1]))} and {names[-1]!r}") from None
    spec = shield.ShieldSpec(**asked)
    spec.check()
    return spec


def start_clearance(cfg) -> float:
    """The starts' and goals' clearance a jittered start of the run's body needs: radius + 0.64, rounded up
    to a tenth."""
    return math.ceil(10 * (cfg.robot_radius + START_JITTER)) / 10


def named(only: str, label: str) -> bool:
    """Whether `label` is one of the comma-separated labels in `only` (a label may hold a comma itself:
    "replan, foreseeing 16 steps")."""
    return f",{label}," in f",{only},"


def write_json(path: str, out: dict) -> bool:
    """Write a study's results to `path` atomically; False, after one line on stderr, where it cannot."""
    try:
        checkpoint.atomic_write(path, json.dumps(evaluate.jsonable(out), indent=1).encode())
    except OSError as e:
        print(f"error: --json: cannot write {e.filename}: {e.strerror}", file=sys.stderr)
        return False
    return True


def row(ev: evaluate.Evaluation) -> dict:
    """Success, collision, timeout, stalled (means over the episodes; over seeds for a policy) and decision cost."""
    mean = lambda k: sum(s[k]["mean"] for s in ev.per_seed) / len(ev.per_seed)
    out = {"success": mean("success"), "collision": mean("collision"), "timeout": mean("timeout"),
           "stalled": mean("stalled"), "decision_ms": ev.decision_ms}
    return {**out, "shield": mean("shield")} if "shield" in ev.per_seed[0] else out


def study(run: str, episodes: int, discs: tuple[int, ...], min_clearance: float | None, seed: int = 0,
          controllers: list = CONTROLLERS, bank: int = 0) -> dict:
    """{map: {discs: {controller label: row}}} and the maps skipped, with why: on the held-out families, or
    with `bank` on the run's first `bank` training maps (where settings are chosen)."""
    if bank < 0:
        raise ValueError(f"--bank must be >= 0, got {bank}")
    loaded = checkpoint.load(run)
    cfg = loaded.config
    clearance = min_clearance or start_clearance(cfg)
    maps = ([(name, None) for name in FAMILIES] if not bank else
            [(f"bank-{i} ({name})", blocked) for i, (name, blocked) in enumerate(loaded.bank[:bank])])
    results, skipped = {}, {}
    for name, blocked in maps:
        path = os.path.join("maps", "families", name) if blocked is None else name
        for k in discs:
            scene = evaluate.Scene.of(cfg, count=k)
            for controller, horizon, label in controllers:
                try:
                    guard = guard_of(label)
                    ev = evaluate.on_map(loaded, path, episodes, cfg.max_steps, seed, n_pictures=0,
                                         controller=controller, scene=scene, window=WINDOW, horizon=horizon,
                                         start_rules={"min_clearance": clearance}, guard=guard, blocked=blocked)
                except MapError as e:  # a map the scene cannot use; any other error ends the study, named
                    skipped[name] = str(e)
                    break
                results.setdefault(name, {}).setdefault(str(k), {})[label] = row(ev)
                print(f"{name} {k:2d} discs  {label:28s} success {row(ev)['success']:6.1%}  collision "
                      f"{row(ev)['collision']:6.1%}", flush=True)
            if name in skipped:
                break
    return {"run": run, "episodes": episodes, "min_clearance": clearance, "results": results, "skipped": skipped}


def table(out: dict) -> str:
    """A markdown table: one row per map and disc count, success / collision per controller."""
    # every controller any row holds, in first-seen order: a run added at one disc count leaves the others blank
    labels = list(dict.fromkeys(lb for by_k in out["results"].values() for rows in by_k.values() for lb in rows))
    lines = ["| map | discs | " + " | ".join(labels) + " |", "|---|---|" + "---|" * len(labels)]
    for name, by_k in out["results"].items():
        for k, rows in by_k.items():
            cells = [f"{rows[lb]['success']:.1%} / {rows[lb]['collision']:.1%}" if lb in rows else "—" for lb in labels]
            lines.append(f"| {name} | {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.robot", description=__doc__.split("\n")[0])
    p.add_argument("run", help="the robot's run folder")
    p.add_argument("--episodes", type=int, default=500)
    p.add_argument("--discs", default="8,24", help="disc counts, comma-separated (default: %(default)s)")
    p.add_argument("--min-clearance", type=float, default=None)
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--bank", type=int, default=0, metavar="N", help="evaluate on the run's first N training maps "
                   "instead of the held-out families: where settings are chosen (default: the families)")
    p.add_argument("--policy-only", default=None, metavar="LABEL", help="evaluate only the run's policy, as LABEL, and "
                   "add its rows to the results in --json (the baselines' episodes are the same for every run); a "
                   f"LABEL ending in '{SHIELD}' runs it under the safety shield, options after it comma-separated "
                   f"('{ESCAPES}': with escapes; ' + shield, horizon 6, margin 0.1')")
    p.add_argument("--only", default=None, help="evaluate only these controllers (comma-separated labels of "
                   "CONTROLLERS) and add their rows to the results in --json")
    ns = p.parse_args(argv)
    try:
        ctrls = [("policy", 0, ns.policy_only)] if ns.policy_only else CONTROLLERS
        guard_of(ns.policy_only or "")  # a bad label fails here, not as every map skipped
        if ns.only:
            ctrls = [c for c in CONTROLLERS if named(ns.only, c[2])]
        out = study(ns.run, ns.episodes, tuple(int(k) for k in ns.discs.split(",")), ns.min_clearance, controllers=ctrls,
                    bank=ns.bank)
        if (ns.policy_only or ns.only) and ns.json and os.path.exists(ns.json):
            with open(ns.json) as f:
                old = json.load(f)
            for name, by_k in out["results"].items():
                for k, rows in by_k.items():
                    old["results"].setdefault(name, {}).setdefault(k, {}).update(rows)
            if ns.policy_only:
                old.setdefault("runs", {})[ns.policy_only] = ns.run
            out = old
    except (checkpoint.CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if ns.json and not write_json(ns.json, out):
        return 2
    print(table(out))
    for name, why in out["skipped"].items():
        print(f"skipped {name}: {why}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
