"""The experiments, with numbers. Several seeds are trained at once (vmapped), then every seed is
evaluated on the training map, the unseen maps, maze2 and (guidance study) the held-out maps.

    python -m jaxnav.experiments --seeds 3 --out runs/paper --docs docs                   # the paper's ablation
    python -m jaxnav.experiments --study guidance --seeds 3 --out runs/guidance --docs docs

The paper's study trains on train.png with and without r_margin; the guidance study trains the paper's
method (train.png, euclidean guidance) against an agent trained on a bank of procedural maps with
geodesic guidance. Writes the runs under --out, and under --docs the table (<study>.md), the JSON and
path pictures.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from PIL import Image

from jaxnav import checkpoint, evaluate, plot, run
from jaxnav.config import TrainConfig

MAPS = ["train.png", "shapes.png", "corridor.png", "maze2.png"]
HELDOUT = ["heldout/clutter.png", "heldout/rooms.png", "heldout/corridors.png", "heldout/maze.png",
           "heldout/traps.png"]  # never used for training, tuning or any decision (maps/validation/ were)
BANK = "bank (32 procedural maps, geodesic, action-reg 0.01)"
STUDIES = {
    "paper": {"with r_margin": {}, "without r_margin": {"no_margin": True}},
    "guidance": {"paper (train.png, euclidean)": {},
                 BANK: {"procedural": 32, "guidance": "geodesic", "action_reg": 0.01}},
}
TAGS = {"with r_margin": "margin", "without r_margin": "no-margin", "paper (train.png, euclidean)": "paper",
        BANK: "bank-geodesic"}
COLUMNS = [("success", "success", "{:.1%}"), ("length_ratio", "length / shortest", "{:.3f}"),
           ("contact", "wall contact", "{:.3f}"), ("min_clearance", "min clearance", "{:.2f}"),
           ("smoothness", "heading change (rad/step)", "{:.3f}"), ("steps", "steps to goal", "{:.1f}")]


def over_seeds(per_seed: list[dict], metric: str) -> tuple[float, float]:
    """Mean and standard deviation over seeds of a metric's per-seed mean."""
    v = np.array([r[metric]["mean"] for r in per_seed], float)
    return float(np.nanmean(v)), float(np.nanstd(v))


def results_table(results: dict) -> str:
    """Markdown: one row per (variant, map), mean +- std over seeds."""
    head = "| variant | map | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for variant, maps in results.items():
        for name, per_seed in maps.items():
            cells = []
            for key, _, fmt in COLUMNS:
                m, s = over_seeds(per_seed, key)
                cells.append(f"{fmt.format(m)} ± {fmt.format(s)}")
            lines.append(f"| {variant} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.experiments", description=__doc__.splitlines()[0])
    p.add_argument("--study", choices=sorted(STUDIES), default="paper", help="which comparison to run")
    p.add_argument("--seeds", type=int, default=3, help="seeds per variant (vmapped)")
    p.add_argument("--total-steps", type=int, default=TrainConfig.total_steps, help="env steps per seed")
    p.add_argument("--episodes", type=int, default=1000, help="evaluation episodes per map and seed")
    p.add_argument("--out", default="runs/paper", help="folder for the training runs")
    p.add_argument("--docs", default="docs", help="folder for the table and pictures")
    ns = p.parse_args(argv)
    os.makedirs(ns.docs, exist_ok=True)
    maps = MAPS + (HELDOUT if ns.study == "guidance" else [])
    stem = "results" if ns.study == "paper" else ns.study
    results, timing = {}, {}
    for variant, changes in STUDIES[ns.study].items():
        tag = TAGS[variant]
        out = os.path.join(ns.out, tag)
        os.makedirs(out, exist_ok=True)
        cfg = TrainConfig(num_seeds=ns.seeds, total_steps=ns.total_steps, out=out, **changes)
        t = time.time()
        summary = run.train(cfg, out)
        timing[variant] = {"train_s": time.time() - t, "env_steps_per_seed": summary["env_steps"]}
        loaded = checkpoint.load(out)
        results[variant] = {}
        for name in maps:
            ev = evaluate.evaluate(loaded, name, ns.episodes, 500, seed=0)
            results[variant][name] = ev.per_seed
            ev.pictures[0].save(os.path.join(ns.docs, f"paths-{tag}-{picture_name(name)}.png"))
            print(f"{variant:>18} {name:>14}: success " + ", ".join(f"{r['success']['mean']:.1%}" for r in ev.per_seed),
                  flush=True)
    table = results_table(results)
    with open(os.path.join(ns.docs, f"{stem}.json"), "w") as f:
        json.dump(evaluate.jsonable({"results": results, "timing": timing, "args": vars(ns)}), f, indent=1)
    with open(os.path.join(ns.docs, f"{stem}.md"), "w") as f:
        f.write(table + "\n")
    strip = [plot.side_by_side([Image.open(os.path.join(ns.docs, f"paths-{TAGS[v]}-{picture_name(n)}.png"))
                                for n in maps]) for v in reversed(list(STUDIES[ns.study]))]
    plot.stack_vertical(strip).save(os.path.join(ns.docs, "paths.png" if ns.study == "paper" else f"paths-{stem}.png"))
    print(table)
    print(json.dumps(timing))
    return 0


def picture_name(map_name: str) -> str:
    """File-name part for a map's picture: heldout/maze3.png -> heldout-maze3."""
    return os.path.splitext(map_name)[0].replace("/", "-")


if __name__ == "__main__":
    sys.exit(main())
