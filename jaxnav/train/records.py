"""A run's records: metrics rows, their CSV, the curves picture and the progress line."""
from __future__ import annotations

import csv
import importlib.util
import io
import math

import jax
import numpy as np

from jaxnav import extras, plot
from jaxnav.config import TrainConfig
from jaxnav.errors import ConfigError
from jaxnav.train import checkpoint, trainer

COLUMNS = ["seed", "chunk", "env_steps", "greedy_success", "success_rate", "ep_return", "ep_length", "episodes",
           "reward", "contact", "saturation", "critic_loss", "actor_loss", "q_mean"]


OBSTACLE_COLUMNS = ["greedy_collision", "collision_rate"]  # appended when the run has moving obstacles or a fleet


def columns(cfg: TrainConfig) -> list[str]:
    """metrics.csv's columns for a config (the static environment's are unchanged)."""
    return COLUMNS + (OBSTACLE_COLUMNS if cfg.discs_seen else [])


def metric_rows(m: trainer.IterMetrics, greedy: np.ndarray, chunk: int, env_steps: np.ndarray,
              greedy_collision: np.ndarray | None = None) -> list[dict]:
    """One metrics row per seed for a chunk of iterations (metrics leaves are [S, iters])."""
    m = jax.tree_util.tree_map(np.asarray, m)
    rows = []
    for s in range(m.reward.shape[0]):
        ep = float(m.episodes[s].sum())
        div = lambda x: float(x[s].sum()) / ep if ep else float("nan")
        rows.append({
            "seed": s, "chunk": chunk, "env_steps": int(env_steps[s]), "greedy_success": float(greedy[s]),
            "success_rate": div(m.successes), "ep_return": div(m.return_sum), "ep_length": div(m.length_sum),
            "episodes": int(ep), "reward": float(m.reward[s].mean()), "contact": float(m.contact[s].mean()),
            "saturation": float(m.saturation[s].mean()), "critic_loss": float(m.critic_loss[s].mean()),
            "actor_loss": float(m.actor_loss[s].mean()), "q_mean": float(m.q_mean[s].mean()),
            "collision_rate": div(m.collisions),
            "greedy_collision": float(greedy_collision[s]) if greedy_collision is not None else float("nan")})
    return rows


def csv_text(rows: list[dict], columns: list[str]) -> str:
    """Rows as CSV with a fixed float format (so equal runs give equal bytes)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in columns])
    return out.getvalue()


def mean_finite(values: list[float]) -> float:
    """The mean of the finite values (NaN where there are none: no episode ended)."""
    v = np.asarray(values, float)
    return float(v[np.isfinite(v)].mean()) if np.isfinite(v).any() else float("nan")


def draw_curves(rows: list[dict], path: str) -> None:
    """curves.png: episode return and success rates against environment steps, one line per seed."""
    seeds = sorted({r["seed"] for r in rows})
    by = {s: [r for r in rows if r["seed"] == s] for s in seeds}
    x = np.array([r["env_steps"] for r in by[seeds[0]]], float)
    ret = {f"seed {s}": np.array([r["ep_return"] for r in by[s]]) for s in seeds}
    succ = {f"greedy, seed {s}": np.array([r["greedy_success"] for r in by[s]]) for s in seeds}
    rates = np.array([[r["success_rate"] for r in by[s]] for s in seeds], float)
    seen = np.isfinite(rates).any(axis=0)  # chunks in which some seed finished an episode
    succ["training episodes (mean)"] = np.where(seen, np.nanmean(np.where(seen, rates, 0.0), axis=0), np.nan)
    img = plot.stack_vertical([
        plot.line_plot(x, succ, "success rate vs environment steps (greedy: fresh start/goal pairs)", ylim=(0, 1)),
        plot.line_plot(x, ret, "mean return of finished training episodes vs environment steps"),
    ])
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    checkpoint.atomic_write(path, buf.getvalue())


def figure(value: float, spec: str) -> str:
    """`value` formatted by `spec`, or a dash as wide where it is NaN (no training episode ended in the chunk)."""
    return format(value, spec) if math.isfinite(value) else "-".rjust(len(format(0.0, spec)))


def clock(seconds: float) -> str:
    """A duration as a reader says it: 45 s, 3 min 20 s, 1 h 05 min."""
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def need_tensorboard(folder: str) -> None:
    """ConfigError naming the extra when tensorboardX is not installed (nothing written)."""
    if importlib.util.find_spec("tensorboardX") is None:
        raise ConfigError(f"--tensorboard {folder}: {extras.hint('tensorboard', 'it')}; tensorboardX is not installed")


def tensorboard(folder: str):
    """A TensorBoard writer into `folder` (ConfigError naming the extra when tensorboardX is missing)."""
    need_tensorboard(folder)
    from tensorboardX import SummaryWriter
    return SummaryWriter(folder)


def log_rows(board, rows: list[dict], cols: list[str]) -> None:
    """Every metrics.csv column of `rows` as a TensorBoard scalar, `seed<S>/<column>` at the row's env steps."""
    for r in rows:
        for c in cols:
            v = r[c]
            if c not in ("seed", "chunk", "env_steps") and isinstance(v, (int, float)) and math.isfinite(v):
                board.add_scalar(f"seed{r['seed']}/{c}", v, r["env_steps"])
    board.flush()


def progress_line(steps: int, total: int, rate: float, row: dict, eta_s: float | None = None, width: int = 24) -> str:
    """The progress bar text: steps, steps per second, success rates, return, and the time left (`eta_s`)."""
    done = min(1.0, steps / total)
    bar = "#" * int(done * width) + "." * (width - int(done * width))
    eta = "" if eta_s is None else f"  {clock(eta_s)} left" if steps < total else "  done"
    return (f"[{bar}] {steps:>11,}/{total:,} steps  {rate / 1e3:6.1f}k steps/s  "
            f"greedy {figure(row['greedy_success'], '6.1%')}  train {figure(row['success_rate'], '6.1%')}  "
            f"return {figure(row['ep_return'], '8.2f')}{eta}")
