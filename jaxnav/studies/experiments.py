"""The experiments, with numbers. Several seeds are trained at once (vmapped), then every seed is
evaluated, and next to it the controllers that learn nothing, on the same episodes.

    python -m jaxnav.studies.experiments --seeds 3 --out runs/paper --docs docs                   # the paper's ablation
    python -m jaxnav.studies.experiments --study guidance --seeds 3 --out runs/guidance --docs docs
    python -m jaxnav.studies.experiments --study obstacles --seeds 3 --out runs/obstacles --docs docs
    python -m jaxnav.studies.experiments --study obstacles --variants mixed --seeds 3 --out runs/obstacles --docs docs
    python -m jaxnav.studies.experiments --study obstacles --baselines-only --densities 48 --docs docs
    python -m jaxnav.studies.experiments --study obstacles --baselines-only --baselines local-foresee --docs docs
    python -m jaxnav.studies.experiments --study wandering --seeds 3 --episodes 250 --out runs/obstacles --docs docs
    python -m jaxnav.studies.experiments --study tumbling --reuse --seeds 3 --episodes 250 --out runs/obstacles --docs docs
    python -m jaxnav.studies.experiments --study stopping --reuse --seeds 3 --episodes 250 --out runs/obstacles --docs docs
    python -m jaxnav.studies.experiments --study guidance --baselines-only --docs docs           # add baselines only
    python -m jaxnav.studies.experiments --study training --seeds 3 --docs docs   # baselines on train.py's final evaluation

The paper's study trains on train.png with and without r_margin; the guidance study trains the paper's
method (train.png, euclidean guidance) against an agent trained on a bank of procedural maps with
geodesic guidance; the obstacles study trains that agent with 8 moving obstacles, with 24, with a mix
of 4 to 24 per episode and with 48, and evaluates each on the held-out maps with 8, 24 and 48 of them;
the wandering study evaluates the 24-disc agent and one trained on wandering discs (each turning by up
to WANDER_TURN radians a step, `--disc-turn`) on the held-out maps with 8 and 24 wandering discs;
the tumbling study evaluates those two agents and one trained on tumbling discs (each taking a new
heading anywhere on the circle with probability TUMBLE_RATE a step, `--disc-tumble`) with 8 and 24
tumbling discs; the stopping study evaluates those three agents and one trained on discs that stop and
go (each halting, or setting off again on a fresh course, with probability STOP_RATE a step,
`--disc-stop`) with 8 and 24 such discs.
Every table also has the baselines of `jaxnav.control.controllers` (`follow` under each guidance the study
uses, and `replan`), on the same episodes. `--baselines-only` skips training and adds the baseline
rows to the study's existing JSON under --docs; `--variants` trains (or with --reuse evaluates) only
the variants it names by tag and keeps every other row, baselines included, from that JSON;
`--densities` (with --reuse or --baselines-only) evaluates at only the obstacle counts it names and
keeps every other setting, and `--baselines` (with --baselines-only) only the baselines it names.
Writes the runs under --out, and under --docs the table (<study>.md), the JSON and path pictures.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import NamedTuple

import numpy as np
from PIL import Image

from jaxnav import plot
from jaxnav.config import PAPER, STUDY_STEPS, TrainConfig
from jaxnav.env import nav
from jaxnav.env.discs import MOTION
from jaxnav.evaluation import evaluate
from jaxnav.train import bank, checkpoint, loop

MAPS = ["train.png", "shapes.png", "corridor.png", "maze2.png"]
HELDOUT = ["heldout/clutter.png", "heldout/rooms.png", "heldout/corridors.png", "heldout/maze.png",
           "heldout/traps.png"]  # never used for training, tuning or any decision (maps/validation/ were)
BANK = "bank (32 procedural maps, geodesic, action-reg 0.01)"
MOVING = "bank + 8 moving obstacles (geodesic, action-reg 0.01)"
DENSE = "bank + 24 moving obstacles (geodesic, action-reg 0.01)"
MIXED = "bank + 4-24 moving obstacles (geodesic, action-reg 0.01)"
DENSER = "bank + 48 moving obstacles (geodesic, action-reg 0.01)"
WANDER = "bank + 24 wandering obstacles (geodesic, action-reg 0.01)"
TUMBLE = "bank + 24 tumbling obstacles (geodesic, action-reg 0.01)"
STOP = "bank + 24 stop-and-go obstacles (geodesic, action-reg 0.01)"
WANDER_TURN = 0.5  # radians a wandering disc may turn per step (--disc-turn)
TUMBLE_RATE = 0.1  # chance per step that a tumbling disc takes a new heading (--disc-tumble)
STOP_RATE = 0.1  # chance per step that a moving disc halts, and that a halted one sets off (--disc-stop)
BANK_CFG = {"procedural": 32, "guidance": "geodesic", "action_reg": 0.01}
STUDIES = {
    "paper": {"with r_margin": PAPER, "without r_margin": {**PAPER, "no_margin": True}},
    "guidance": {"paper (train.png, euclidean)": PAPER, BANK: BANK_CFG},
    "obstacles": {MOVING: {**BANK_CFG, "disc_count": 8}, DENSE: {**BANK_CFG, "disc_count": 24},
                  MIXED: {**BANK_CFG, "disc_count": 24, "disc_min_count": 4}, DENSER: {**BANK_CFG, "disc_count": 48}},
    "wandering": {DENSE: {**BANK_CFG, "disc_count": 24},
                  WANDER: {**BANK_CFG, "disc_count": 24, "disc_turn": WANDER_TURN}},
    "tumbling": {DENSE: {**BANK_CFG, "disc_count": 24},
                 WANDER: {**BANK_CFG, "disc_count": 24, "disc_turn": WANDER_TURN},
                 TUMBLE: {**BANK_CFG, "disc_count": 24, "disc_tumble": TUMBLE_RATE}},
}
STUDIES["stopping"] = {**STUDIES["tumbling"], STOP: {**BANK_CFG, "disc_count": 24, "disc_stop": STOP_RATE}}
MOVING_STUDIES = ("obstacles", "wandering", "tumbling", "stopping")
MAPS_OF = {"paper": MAPS, "guidance": MAPS + HELDOUT, **{study: HELDOUT for study in MOVING_STUDIES}}
# discs per episode at evaluation (the static studies: none)
DENSITIES = {"obstacles": (8, 24, 48), "wandering": (8, 24), "tumbling": (8, 24), "stopping": (8, 24)}
# the discs' courses at evaluation, the same for every row whatever a run trained on (other studies: STRAIGHT)
STRAIGHT = dict.fromkeys(MOTION, 0.0)
STUDY_MOTION = {"wandering": {**STRAIGHT, "turn": WANDER_TURN}, "tumbling": {**STRAIGHT, "tumble": TUMBLE_RATE},
                "stopping": {**STRAIGHT, "stop": STOP_RATE}}
FOLLOW_GUIDANCE = {"paper": ("euclidean",), "guidance": ("euclidean", "geodesic"),
                   **{study: ("geodesic",) for study in MOVING_STUDIES}}
TAGS = {"with r_margin": "margin", "without r_margin": "no-margin", "paper (train.png, euclidean)": "paper",
        BANK: "bank-geodesic", MOVING: "moving", DENSE: "dense", MIXED: "mixed",
        DENSER: "dense48", WANDER: "wander", TUMBLE: "tumble", STOP: "stop"}
COLUMNS = [("success", "success", "{:.1%}"), ("collision", "collision", "{:.1%}"),
           ("length_ratio", "length / shortest", "{:.3f}"), ("contact", "wall contact", "{:.3f}"),
           ("min_clearance", "min clearance", "{:.2f}"), ("smoothness", "heading change (rad/step)", "{:.3f}"),
           ("steps", "steps to goal", "{:.1f}")]


def follow_name(guidance: str) -> str:
    return f"no learning: follow the {guidance} goal vector"


REPLAN = "classical: replan the shortest path every step"
REPLAN_WINDOW = 12  # the local replanner's window: (2 x 12 + 1)^2 cells around the agent
LOCAL = f"classical: replan on the {2 * REPLAN_WINDOW + 1}x{2 * REPLAN_WINDOW + 1} cells around the agent"
# the foreseeing replanner's horizon, chosen on maps/validation/ for each study's discs (docs/experiments.md)
REPLAN_HORIZON = {"obstacles": 16, "wandering": 16, "tumbling": 8, "stopping": 4}


MPPI = "classical: MPPI, as Nav2's (128 samples, 16 steps)"


def foresee_name(horizon: int) -> str:
    return f"{LOCAL}, foreseeing the discs' courses {horizon} steps ahead"


class Baseline(NamedTuple):
    """A controller that learns nothing, as a row of a study's table."""

    label: str
    tag: str  # for --baselines
    controller: str  # "follow" or "replan"
    guidance: str
    window: int = 0
    horizon: int = 0


def study_baselines(study: str) -> list[Baseline]:
    """The follower under each guidance of the study and the replanner; with moving obstacles also the
    local replanner (it differs from the whole-map one only then), without and with foresight, and MPPI."""
    rows = [Baseline(follow_name(g), f"follow-{g}", "follow", g) for g in FOLLOW_GUIDANCE[study]]
    rows.append(Baseline(REPLAN, "replan", "replan", "euclidean"))
    if study in DENSITIES:
        h = REPLAN_HORIZON[study]
        rows += [Baseline(LOCAL, "local", "replan", "euclidean", REPLAN_WINDOW),
                 Baseline(foresee_name(h), "local-foresee", "replan", "euclidean", REPLAN_WINDOW, h)]
    if study != "paper":  # MPPI plans on the geodesic field, which the paper's setting does not have
        rows.append(Baseline(MPPI, "mppi", "mppi", "geodesic"))
    return rows


def over_seeds(per_seed: list[dict], metric: str) -> tuple[float, float]:
    """Mean and standard deviation over seeds of a metric's per-seed mean (NaN for a metric not measured)."""
    v = np.array([r[metric]["mean"] if metric in r and r[metric]["mean"] is not None else np.nan for r in per_seed],
                 float)
    return (float(np.nanmean(v)), float(np.nanstd(v))) if np.isfinite(v).any() else (np.nan, np.nan)


def results_table(results: dict, decision_ms: dict | None = None, with_collisions: bool = False) -> str:
    """Markdown: one row per (variant, map[, obstacles]): mean +- std over seeds (one value for a baseline)."""
    cols = [c for c in COLUMNS if with_collisions or c[0] != "collision"]
    extra = ["decision (ms, all episodes)"] if decision_ms else []
    head = "| variant | map | " + " | ".join([c[1] for c in cols] + extra) + " |"
    lines = [head, "|" + "---|" * (len(cols) + 2 + len(extra))]
    for variant, maps in results.items():
        for name, per_seed in maps.items():
            cells = []
            for key, _, fmt in cols:
                m, s = over_seeds(per_seed, key)
                text = "—" if not np.isfinite(m) else fmt.format(m)
                cells.append(text if len(per_seed) == 1 or not np.isfinite(m) else f"{text} ± {fmt.format(s)}")
            if decision_ms:
                cells.append(f"{decision_ms[variant][name]:.3g}")
            lines.append(f"| {variant} | {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def map_key(name: str, k: int | None) -> str:
    return name if k is None else f"{name}, {k} obstacles"


def scenes(study: str, densities: tuple[int, ...] = ()) -> list[int | None]:
    """The obstacle counts a study evaluates at (`densities` if given, else all of the study's; None: a
    static study)."""
    return list(densities or DENSITIES.get(study, (None,)))


def setting_keys(study: str, densities: tuple[int, ...] = ()) -> list[str]:
    """Every (map, obstacle count) a run evaluates, as the results' keys, in the table's order."""
    return [map_key(name, k) for name in MAPS_OF[study] for k in scenes(study, densities)]


def evaluate_all(study: str, label: str, loaded, controller: str, guidance: str, episodes: int, docs: str,
                 results: dict, decision: dict, tag: str, pictures: bool = True, window: int = 0,
                 horizon: int = 0, densities: tuple[int, ...] = ()) -> None:
    """One controller (or a checkpoint's policy) on every map and density of a study (or those of
    `densities`), into `results`."""
    cfg = loaded.config if loaded is not None else TrainConfig()
    results.setdefault(label, {})
    decision.setdefault(label, {})
    for name in MAPS_OF[study]:
        for k in scenes(study, densities):
            scene = evaluate.Scene.of(cfg, guidance=guidance, count=k or 0, **STUDY_MOTION.get(study, STRAIGHT))
            t = time.time()
            ev = evaluate.on_map(loaded, name, episodes, 500, seed=0, controller=controller, scene=scene,
                                   window=window, horizon=horizon)
            key = map_key(name, k)
            results[label][key] = ev.per_seed
            decision[label][key] = ev.decision_ms
            if pictures:
                suffix = "" if k is None else f"-{k}"
                stem = f"paths-{picture_tag(study, tag)}-{picture_name(name)}{suffix}"
                ev.pictures[0].save(os.path.join(docs, f"{stem}.png"))
            print(f"{label:>40} {key:>28}: success " + ", ".join(f"{r['success']['mean']:.1%}" for r in ev.per_seed)
                  + f"  ({time.time() - t:.0f} s, decision {ev.decision_ms:.3g} ms)", flush=True)


def baselines(rows: list[Baseline], study: str, episodes: int, docs: str, results: dict, decision: dict,
              densities: tuple[int, ...] = ()) -> None:
    """Baselines of a study on its episodes."""
    for b in rows:
        evaluate_all(study, b.label, None, b.controller, b.guidance, episodes, docs, results, decision, b.tag,
                     pictures=False, window=b.window, horizon=b.horizon, densities=densities)


def animation(loaded, map_name: str, obstacles: int, episodes: int = 3, frames: int = 150) -> bytes:
    """A GIF of the same few episodes under the policy (first seed), the follower and the replanner,
    one row each, for the first `frames` steps."""
    scene = evaluate.Scene.of(loaded.config, count=obstacles)
    rows = []
    for controller in ("policy", "follow", "replan"):
        ev = evaluate.on_map(loaded, map_name, episodes, 500, seed=0, controller=controller, scene=scene)
        rows.append(evaluate.episode_frames(ev, ev.recorded[0], episodes, scene.discs.radius, frames))
    n = max(len(r) for r in rows)
    return plot.gif_bytes([plot.stack_vertical([r[min(t, len(r) - 1)] for r in rows]) for t in range(n)])


def training_baselines(seeds: int, docs: str) -> dict:
    """The follower and the replanner on the episodes of the final greedy evaluation of `python train.py
    --paper --total-steps 2048000 --seed S` for S = 0 .. seeds - 1: the same start/goal table and key as the run's
    last chunk. No training."""
    import jax

    from jaxnav.control import controllers, rollout
    out = {}
    for seed in range(seeds):
        cfg = TrainConfig(seed=seed, total_steps=STUDY_STEPS, **PAPER)
        maps = bank.bank_for(cfg)
        params = bank.eval_params_for(maps, cfg)
        last = -(-cfg.iterations // cfg.chunk_iters) - 1
        key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 10_000 + last)
        starts = nav.fresh_states(key, params, cfg.eval_episodes)
        for ctrl in (controllers.follow(), controllers.replan(params, maps[0].blocked, starts.goal)):
            ep = rollout.run_greedy(ctrl.act, ctrl.params, params, key, cfg.eval_episodes, starts=starts)
            out.setdefault(ctrl.name, []).append(float(ep.success.mean()))
        print(f"seed {seed}: " + ", ".join(f"{k} {v[-1]:.1%}" for k, v in out.items()), flush=True)
    with open(os.path.join(docs, "training-baselines.json"), "w") as f:
        json.dump({"greedy_success": out, "episodes": TrainConfig().eval_episodes, "seeds": seeds}, f, indent=1)
    return out


def picked(own: dict, tags: str, what: str) -> list:
    """The values of `own` (tag: value, in order) whose tags `tags` names, comma-separated (empty: all of
    them); ValueError listing the tags for a tag not among them (`what`: "the obstacles study's variants")."""
    wanted = [t for t in tags.split(",") if t]
    if any(t not in own for t in wanted):
        raise ValueError(f"{what} are {', '.join(own) or 'none'}, got {tags!r}")
    return [v for t, v in own.items() if not wanted or t in wanted]


def chosen_variants(study: str, tags: str) -> dict[str, dict]:
    """The study's variants (name: config changes) that `tags` names (`picked`)."""
    names = picked({TAGS[v]: v for v in STUDIES.get(study, {})}, tags, f"--variants: the {study} study's variants")
    return {v: STUDIES[study][v] for v in names}


def chosen_densities(study: str, text: str) -> tuple[int, ...]:
    """The obstacle counts that `text` names, comma-separated (empty: none chosen, so all of the study's);
    ValueError unless they are among the study's."""
    own = DENSITIES.get(study, ())
    try:
        wanted = tuple(int(t) for t in text.split(",") if t)
    except ValueError:
        wanted = (-1,)
    if any(k not in own for k in wanted):
        raise ValueError(f"--densities: the {study} study evaluates at "
                         f"{', '.join(map(str, own)) + ' obstacles' if own else 'no obstacle counts'}, got {text!r}")
    return wanted


def chosen_baselines(study: str, tags: str) -> list[Baseline]:
    """The study's baselines that `tags` names (`picked`)."""
    return picked({b.tag: b for b in study_baselines(study)}, tags, f"--baselines: the {study} study's baselines")


def redone_rows(old: dict, study: str, variants: list[str] | None, chosen: list[Baseline] | None = None) -> list[str]:
    """The rows of a study's saved results that a partial run evaluates again: the variants it trains, or
    with `variants` None (--baselines-only) the `chosen` baselines, by default every row but the study's
    variants."""
    if variants is not None:
        return list(variants)
    return [b.label for b in chosen] if chosen is not None else [v for v in old if v not in STUDIES[study]]


def kept_cells(old: dict, rows: list[str], keys: list[str]) -> dict:
    """What a partial run keeps of saved results (or of their decision times): every row it does not
    evaluate again, and of those it does, the settings it does not (rows left empty are dropped)."""
    kept = {v: cells if v not in rows else {k: c for k, c in cells.items() if k not in keys}
            for v, cells in old.items()}
    return {v: cells for v, cells in kept.items() if cells}


def ordered(results: dict, study: str) -> dict:
    """The table's order: the study's variants as listed in STUDIES, then the baselines; within a row,
    its settings map by map, densities in the study's order."""
    keys = setting_keys(study)
    cells = lambda row: {k: row[k] for k in [*keys, *row] if k in row}
    return {v: cells(results[v]) for v in [*STUDIES.get(study, {}), *results] if v in results}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxnav.studies.experiments", description=__doc__.splitlines()[0])
    p.add_argument("--study", choices=sorted(STUDIES) + ["training"], default="paper", help="which comparison to run")
    p.add_argument("--seeds", type=int, default=3, help="seeds per variant (vmapped)")
    p.add_argument("--total-steps", type=int, default=STUDY_STEPS, help="env steps per seed (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=1000, help="evaluation episodes per map and seed")
    p.add_argument("--out", default="runs/paper", help="folder for the training runs")
    p.add_argument("--docs", default="docs", help="folder for the table and pictures")
    p.add_argument("--baselines-only", action="store_true",
                   help="no training: add the baselines to the study's results already in --docs")
    p.add_argument("--reuse", action="store_true", help="evaluate the runs already under --out instead of training")
    p.add_argument("--variants", default="", help="only these variants of the study, by tag (comma-separated, e.g. "
                   "mixed); every other row is kept from the study's JSON under --docs")
    p.add_argument("--baselines", default="", help="with --baselines-only: only these baselines, by tag "
                   "(comma-separated, e.g. local-foresee); the other rows are kept")
    p.add_argument("--densities", default="", help="evaluate only at these obstacle counts (comma-separated, e.g. "
                   "48); every other setting is kept from the study's JSON under --docs")
    ns = p.parse_args(argv)
    if ns.variants and ns.baselines_only:
        p.error("--variants and --baselines-only: choose one (the first trains variants, the second none)")
    if ns.baselines and not ns.baselines_only:
        p.error("--baselines chooses among the baselines that --baselines-only evaluates: add --baselines-only")
    try:
        variants = chosen_variants(ns.study, ns.variants)
        densities = chosen_densities(ns.study, ns.densities)
        rows = chosen_baselines(ns.study, ns.baselines) if ns.study in STUDIES else []
    except ValueError as e:
        p.error(str(e))
    if ns.densities and not (ns.baselines_only or ns.reuse):
        p.error("--densities keeps the other settings of the runs already evaluated, so it does not train: "
                "add --reuse (or --baselines-only)")
    stem = "results" if ns.study == "paper" else ns.study
    json_path = os.path.join(ns.docs, f"{stem}.json")
    partial = ns.study != "training" and (ns.baselines_only or bool(ns.variants) or bool(densities))
    if partial and not os.path.isfile(json_path):
        flag = "baselines-only" if ns.baselines_only else "variants" if ns.variants else "densities"
        p.error(f"--{flag} adds to {json_path}, which does not exist: run the whole study first")
    os.makedirs(ns.docs, exist_ok=True)
    if ns.study == "training":
        training_baselines(ns.seeds, ns.docs)
        return 0
    results, decision, timing = {}, {}, {}
    if partial:
        with open(json_path) as f:
            old = json.load(f)
        redo = redone_rows(old["results"], ns.study, None if ns.baselines_only else list(variants),
                           rows if ns.baselines else None)
        keys = setting_keys(ns.study, densities)
        results = kept_cells(old["results"], redo, keys)
        decision, timing = kept_cells(old.get("decision_ms", {}), redo, keys), old.get("timing", {})
    for variant, changes in ({} if ns.baselines_only else variants).items():
        tag = TAGS[variant]
        out = os.path.join(ns.out, tag)
        if not ns.reuse:
            os.makedirs(out, exist_ok=True)
            cfg = TrainConfig(num_seeds=ns.seeds, total_steps=ns.total_steps, out=out, **changes)
            t = time.time()
            summary = loop.train(cfg, out)
            timing[variant] = {"train_s": time.time() - t, "env_steps_per_seed": summary["env_steps"]}
        loaded = checkpoint.load(out)
        evaluate_all(ns.study, variant, loaded, "policy", loaded.config.guidance, ns.episodes, ns.docs, results,
                     decision, tag, densities=densities)
    if not ns.variants:
        baselines(rows, ns.study, ns.episodes, ns.docs, results, decision, densities)
    results = ordered(results, ns.study)
    moving = ns.study in DENSITIES
    table = results_table(results, decision if moving else None, with_collisions=moving)
    saved = evaluate.jsonable({"results": results, "decision_ms": decision, "timing": timing, "args": vars(ns)})
    checkpoint.atomic_write(json_path, json.dumps(saved, indent=1).encode())  # the rows a later partial run keeps
    checkpoint.atomic_write(os.path.join(ns.docs, f"{stem}.md"), (table + "\n").encode())
    if MOVING in variants and not ns.baselines_only:
        gif = animation(checkpoint.load(os.path.join(ns.out, TAGS[MOVING])), "heldout/maze.png", 8)
        checkpoint.atomic_write(os.path.join(ns.docs, "obstacles.gif"), gif)
    if not ns.baselines_only:
        names = [f"{picture_name(n)}{'' if k is None else f'-{k}'}" for n in MAPS_OF[ns.study] for k in scenes(ns.study)]
        picture = path_strip([[os.path.join(ns.docs, f"paths-{picture_tag(ns.study, TAGS[v])}-{n}.png") for n in names]
                              for v in reversed(list(STUDIES[ns.study]))])
        picture.save(os.path.join(ns.docs, "paths.png" if ns.study == "paper" else f"paths-{stem}.png"))
    print(table)
    print(json.dumps(timing))
    return 0


def path_strip(files: list[list[str]]) -> Image.Image:
    """The path pictures, a row per variant and a column per setting; a picture not there (a variant
    that a partial run did not evaluate at some setting) is left blank, a variant with none left out."""
    size = [next((Image.open(f).size for f in column if os.path.isfile(f)), (1, 1)) for column in zip(*files)]
    blank = lambda k: Image.new("RGB", size[k], (255, 255, 255))
    rows = [[Image.open(f) if os.path.isfile(f) else blank(k) for k, f in enumerate(row)]
            for row in files if any(map(os.path.isfile, row))]
    return plot.stack_vertical([plot.side_by_side(r) for r in rows])


def picture_tag(study: str, tag: str) -> str:
    """A variant's tag in its path pictures' names: with the study's name where the study evaluates the
    variant under other discs than another study does (dense -> dense-wandering)."""
    return f"{tag}-{study}" if study in STUDY_MOTION else tag


def picture_name(map_name: str) -> str:
    """File-name part for a map's picture: heldout/maze3.png -> heldout-maze3."""
    return os.path.splitext(map_name)[0].replace("/", "-")


if __name__ == "__main__":
    sys.exit(main())
