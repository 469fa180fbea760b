"""The paper's experiments, reproduced with numbers: train with and without r_margin (several seeds,
vmapped in one program each), then evaluate every seed on the training map and the unseen maps.

    python -m jaxnav.experiments --seeds 3 --out runs/paper --docs docs

Writes the runs under --out, and under --docs: results.md (the table), results.json and path pictures.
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
    p.add_argument("--seeds", type=int, default=3, help="seeds per variant (vmapped)")
    p.add_argument("--total-steps", type=int, default=TrainConfig.total_steps, help="env steps per seed")
    p.add_argument("--episodes", type=int, default=1000, help="evaluation episodes per map and seed")
    p.add_argument("--out", default="runs/paper", help="folder for the training runs")
    p.add_argument("--docs", default="docs", help="folder for the table and pictures")
    ns = p.parse_args(argv)
    os.makedirs(ns.docs, exist_ok=True)
    results, timing = {}, {}
    for variant, no_margin in (("with r_margin", False), ("without r_margin", True)):
        tag = "margin" if not no_margin else "no-margin"
        out = os.path.join(ns.out, tag)
        os.makedirs(out, exist_ok=True)
        cfg = TrainConfig(num_seeds=ns.seeds, no_margin=no_margin, total_steps=ns.total_steps, out=out)
        t = time.time()
        summary = run.train(cfg, out)
        timing[variant] = {"train_s": time.time() - t, "env_steps_per_seed": summary["env_steps"]}
        loaded = checkpoint.load(out)
        results[variant] = {}
        for name in MAPS:
            ev = evaluate.evaluate(loaded, name, ns.episodes, 500, seed=0)
            results[variant][name] = ev.per_seed
            ev.pictures[0].save(os.path.join(ns.docs, f"paths-{tag}-{os.path.splitext(name)[0]}.png"))
            print(f"{variant:>18} {name:>14}: success " + ", ".join(f"{r['success']['mean']:.1%}" for r in ev.per_seed),
                  flush=True)
    table = results_table(results)
    with open(os.path.join(ns.docs, "results.json"), "w") as f:
        json.dump(evaluate.jsonable({"results": results, "timing": timing, "args": vars(ns)}), f, indent=1)
    with open(os.path.join(ns.docs, "results.md"), "w") as f:
        f.write(table + "\n")
    strip = [plot.side_by_side([Image.open(os.path.join(ns.docs, f"paths-{t}-{os.path.splitext(n)[0]}.png"))
                                for n in MAPS]) for t in ("no-margin", "margin")]
    plot.stack_vertical(strip).save(os.path.join(ns.docs, "paths.png"))
    print(table)
    print(json.dumps(timing))
    return 0


if __name__ == "__main__":
    sys.exit(main())
