"""eval.py's logic: find the checkpoint, evaluate on a map, print a table, write JSON and a picture."""
from __future__ import annotations

import argparse
import glob
import io
import json
import os
import sys

import numpy as np

from jaxnav import checkpoint, evaluate, plot, scenarios
from jaxnav.maps import MapError, read_blocked, resolve_map_path

METRICS = ["success", "timeout", "contact", "length_ratio", "min_clearance", "smoothness", "steps"]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eval.py", description="Evaluate a trained jaxnav agent on a map.",
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--map", default=None, help="map: a name in maps/ or a path (default: the training map, "
                                                "when there was one)")
    p.add_argument("--checkpoint", default=None, help="checkpoint file or run folder (default: latest under runs/)")
    p.add_argument("--episodes", type=int, default=1000, help="greedy episodes from random valid start/goal pairs")
    p.add_argument("--max-steps", type=int, default=500, help="episode time limit")
    p.add_argument("--seed", type=int, default=0, help="seed of the start/goal draw")
    p.add_argument("--scenarios", default=None, help="a Moving AI .scen file or a CSV of cell pairs (overrides --episodes)")
    p.add_argument("--paths", type=int, default=12, help="paths drawn in the picture")
    p.add_argument("--out", default=None, help="output folder (default: <run folder>/eval)")
    return p


def latest_run(root: str = "runs") -> str:
    found = sorted(glob.glob(os.path.join(root, "*", checkpoint.FILENAME)), key=os.path.getmtime)
    if not found:
        raise checkpoint.CheckpointError(f"no checkpoint under {root}/: train first or pass --checkpoint")
    return found[-1]


def table(ev: evaluate.Evaluation) -> str:
    """A text table: one row per seed (mean +- std over episodes), then mean +- std over seeds."""
    head = f"{'seed':>6} " + " ".join(f"{m:>16}" for m in METRICS)
    lines = [f"map {ev.map_name} ({ev.guidance} guidance)", head]
    for s, res in enumerate(ev.per_seed):
        lines.append(f"{s:>6} " + " ".join(f"{res[m]['mean']:>8.3f} ±{res[m]['std']:<6.3f}" for m in METRICS))
    if len(ev.per_seed) > 1:
        means = {m: np.array([r[m]["mean"] for r in ev.per_seed]) for m in METRICS}
        lines.append(f"{'all':>6} " + " ".join(f"{np.nanmean(v):>8.3f} ±{np.nanstd(v):<6.3f}" for v in means.values()))
    return "\n".join(lines)


def check(ns: argparse.Namespace) -> None:
    for flag in ("episodes", "max_steps", "paths"):
        v = getattr(ns, flag)
        if v <= 0 and not (flag == "paths" and v == 0):
            raise ValueError(f"--{flag.replace('_', '-')} must be a positive integer, got {v}")


def main(argv: list[str] | None = None) -> int:
    ns = parser().parse_args(argv)
    try:
        check(ns)
        path = ns.checkpoint or latest_run()
        loaded = checkpoint.load(path)
        run_dir = path if os.path.isdir(path) else os.path.dirname(os.path.abspath(path))
        if ns.map is None and len(loaded.bank) > 1:
            raise ValueError(f"--map: the checkpoint was trained on a bank of {len(loaded.bank)} maps; name the map")
        map_name = ns.map or loaded.map_name
        blocked = read_blocked(resolve_map_path(map_name)) if ns.map else loaded.blocked
        pairs = scenarios.load(ns.scenarios, blocked) if ns.scenarios else None
        n = len(pairs) if pairs is not None else ns.episodes
        ev = evaluate.evaluate(loaded, map_name, n, ns.max_steps, ns.seed, pairs=pairs, blocked=blocked,
                               n_pictures=ns.paths)
        stem = os.path.splitext(os.path.basename(map_name))[0]
        out = ns.out or os.path.join(run_dir, "eval")
        os.makedirs(out, exist_ok=True)
        result = {"map": map_name, "checkpoint": path, "guidance": loaded.config.guidance, "episodes": n, "max_steps": ns.max_steps, "seed": ns.seed,
                  "scenarios": ns.scenarios, "per_seed": ev.per_seed}
        checkpoint.atomic_write(os.path.join(out, f"{stem}.json"), json.dumps(evaluate.jsonable(result), indent=1).encode())
        buf = io.BytesIO()
        plot.side_by_side(ev.pictures).save(buf, format="PNG")
        checkpoint.atomic_write(os.path.join(out, f"{stem}.png"), buf.getvalue())
    except (MapError, scenarios.ScenarioError, checkpoint.CheckpointError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table(ev))
    print(f"wrote {os.path.join(out, stem + '.json')} and {os.path.join(out, stem + '.png')}")
    return 0
