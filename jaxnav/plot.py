"""Pictures drawn with Pillow alone: training curves and path plots."""
from __future__ import annotations

import io
import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw

SUCCESS = (30, 110, 220)
FAILURE = (220, 40, 40)
START = (20, 160, 60)
GOAL = (240, 150, 0)


def draw_paths(blocked: np.ndarray, paths: Sequence[np.ndarray], success: Sequence[bool], scale: int = 8,
               title: str = "") -> Image.Image:
    """The map (black = blocked) with paths ([T, 2] (row, col) arrays): successes blue, failures red
    and dashed; starts as green discs, goals as orange squares."""
    h, w = blocked.shape
    top = 16 if title else 0
    img = Image.new("RGB", (w * scale, h * scale + top), (255, 255, 255))
    grid = Image.fromarray(np.where(blocked, 0, 255).astype(np.uint8)).resize((w * scale, h * scale), Image.NEAREST)
    img.paste(grid.convert("RGB"), (0, top))
    d = ImageDraw.Draw(img)
    if title:
        d.text((4, 2), title, fill=(0, 0, 0))
    xy = lambda p: (float(p[1]) * scale, float(p[0]) * scale + top)
    for path, ok in zip(paths, success):
        pts = [xy(p) for p in path]
        color = SUCCESS if ok else FAILURE
        if ok:
            d.line(pts, fill=color, width=2)
        else:
            for k in range(0, len(pts) - 1, 2):  # dashed: every other segment
                d.line(pts[k:k + 2], fill=color, width=2)
            x, y = pts[-1]
            d.line([(x - 4, y - 4), (x + 4, y + 4)], fill=color, width=2)
            d.line([(x - 4, y + 4), (x + 4, y - 4)], fill=color, width=2)
    for path in paths:
        x, y = xy(path[0])
        d.ellipse([x - 4, y - 4, x + 4, y + 4], fill=START, outline=(0, 0, 0))
    return img


def draw_goals(img: Image.Image, goals: Sequence[np.ndarray], scale: int = 8, top: int = 0) -> Image.Image:
    """Mark goals as orange squares on a `draw_paths` picture."""
    d = ImageDraw.Draw(img)
    for g in goals:
        x, y = float(g[1]) * scale, float(g[0]) * scale + top
        d.rectangle([x - 4, y - 4, x + 4, y + 4], fill=GOAL, outline=(0, 0, 0))
    return img


def _label(v: float) -> str:
    """Short tick label: 1500000 -> 1.5M, 2000 -> 2k."""
    for div, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(v) >= div:
            return f"{v / div:g}{suffix}"
    return f"{v:g}"


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo if hi > lo else 1.0
    step = 10 ** math.floor(math.log10(span / n))
    for m in (1, 2, 5, 10):
        if span / (m * step) <= n:
            step *= m
            break
    start = math.ceil(lo / step) * step
    return [start + k * step for k in range(int((hi - start) / step) + 1)]


def line_plot(x: np.ndarray, series: dict[str, np.ndarray], title: str, size=(560, 300),
              ylim: tuple[float, float] | None = None) -> Image.Image:
    """A simple line plot with axes, ticks and a legend; `series` maps label -> y values (NaN = gap)."""
    colors = [(30, 110, 220), (220, 40, 40), (20, 160, 60), (240, 150, 0), (120, 60, 180)]
    w, h = size
    left, r, t, b = 60, 10, 22, 30
    img = Image.new("RGB", size, (255, 255, 255))
    d = ImageDraw.Draw(img)
    ys = np.concatenate([np.asarray(v, float).ravel() for v in series.values()])
    ys = ys[np.isfinite(ys)]
    y0, y1 = ylim if ylim else ((ys.min(), ys.max()) if ys.size else (0.0, 1.0))
    if y1 <= y0:
        y0, y1 = y0 - 1, y1 + 1
    x0, x1 = float(np.min(x)), float(np.max(x)) if len(x) else 1.0
    if x1 <= x0:
        x1 = x0 + 1
    px = lambda v: left + (v - x0) / (x1 - x0) * (w - left - r)
    py = lambda v: h - b - (v - y0) / (y1 - y0) * (h - t - b)
    d.rectangle([left, t, w - r, h - b], outline=(0, 0, 0))
    for v in _nice_ticks(y0, y1):
        d.line([(left - 4, py(v)), (left, py(v))], fill=(0, 0, 0))
        d.line([(left, py(v)), (w - r, py(v))], fill=(230, 230, 230))
        d.text((4, py(v) - 6), _label(v), fill=(0, 0, 0))
    for v in _nice_ticks(x0, x1):
        d.line([(px(v), h - b), (px(v), h - b + 4)], fill=(0, 0, 0))
        d.text((px(v) - 12, h - b + 6), _label(v), fill=(0, 0, 0))
    d.text((left, 4), title, fill=(0, 0, 0))
    for k, (label, yv) in enumerate(series.items()):
        c = colors[k % len(colors)]
        yv = np.asarray(yv, float)
        seg: list[tuple[float, float]] = []
        for xi, yi in zip(x, yv):
            if np.isfinite(yi):
                seg.append((px(xi), py(min(max(yi, y0), y1))))
            elif seg:
                d.line(seg, fill=c, width=2) if len(seg) > 1 else None
                seg = []
        if len(seg) > 1:
            d.line(seg, fill=c, width=2)
        d.line([(w - r - 170, t + 10 + 12 * k), (w - r - 156, t + 10 + 12 * k)], fill=c, width=2)
        d.text((w - r - 152, t + 4 + 12 * k), label, fill=c)
    return img


def stack_vertical(images: Sequence[Image.Image]) -> Image.Image:
    """Images one above the other."""
    w = max(i.width for i in images)
    out = Image.new("RGB", (w, sum(i.height for i in images)), (255, 255, 255))
    y = 0
    for i in images:
        out.paste(i, (0, y))
        y += i.height
    return out


def side_by_side(images: Sequence[Image.Image], gap: int = 8) -> Image.Image:
    """Images in a row."""
    h = max(i.height for i in images)
    out = Image.new("RGB", (sum(i.width for i in images) + gap * (len(images) - 1), h), (255, 255, 255))
    x = 0
    for i in images:
        out.paste(i, (x, 0))
        x += i.width + gap
    return out


OBSTACLE = (120, 60, 180)


def map_image(blocked: np.ndarray, scale: int) -> Image.Image:
    """The map in black and white, each cell `scale` pixels wide."""
    h, w = blocked.shape
    return Image.fromarray(np.where(blocked, 0, 255).astype(np.uint8)).resize((w * scale, h * scale), Image.NEAREST)


def scene_panel(base: Image.Image, path: np.ndarray, centres: np.ndarray, goal: np.ndarray, radius: float,
                scale: int, label: str, failed: bool = False, top: int = 14) -> Image.Image:
    """One agent's scene: the map (`map_image`), its path so far [k+1, 2] (blue; red once it failed), the
    agent at its end, its goal and the obstacle discs at `centres` [K, 2], under a line of text."""
    img = Image.new("RGB", (base.width, base.height + top), (255, 255, 255))
    img.paste(base.convert("RGB"), (0, top))
    d = ImageDraw.Draw(img)
    xy = lambda p: (float(p[1]) * scale, float(p[0]) * scale + top)
    d.text((2, 1), label, fill=(0, 0, 0))
    for c in centres:
        x, y = xy(c)
        rr = radius * scale
        d.ellipse([x - rr, y - rr, x + rr, y + rr], fill=OBSTACLE)
    gx, gy = xy(goal)
    d.rectangle([gx - 3, gy - 3, gx + 3, gy + 3], fill=GOAL, outline=(0, 0, 0))
    pts = [xy(p) for p in path]
    if len(pts) > 1:
        d.line(pts, fill=FAILURE if failed else SUCCESS, width=2)
    x, y = pts[-1]
    d.ellipse([x - 3, y - 3, x + 3, y + 3], fill=START, outline=(0, 0, 0))
    return img


def animation_frames(blocked: np.ndarray, paths: np.ndarray, centres: np.ndarray, lengths: np.ndarray,
                     goals: np.ndarray, outcome: Sequence[str], radius: float, scale: int = 4,
                     titles: Sequence[str] | None = None) -> list[Image.Image]:
    """Frames of a few episodes side by side: paths [T+1, e, 2], obstacle centres [T+1, e, K, 2], each panel
    a `scene_panel`; a finished episode stays on its last frame with its outcome."""
    base = map_image(blocked, scale)
    frames = []
    for t in range(int(np.max(lengths)) + 1):
        panels = []
        for e in range(paths.shape[1]):
            k = min(t, int(lengths[e]))
            done = k == int(lengths[e]) and t >= int(lengths[e])
            label = (titles[e] + ": " if titles else "") + (outcome[e] if done else f"step {k}")
            panels.append(scene_panel(base, paths[: k + 1, e], centres[k, e], goals[e], radius, scale, label,
                                      failed=done and outcome[e] != "success"))
        frames.append(side_by_side(panels, gap=4))
    return frames


def gif_bytes(frames: Sequence[Image.Image], ms_per_frame: int = 80) -> bytes:
    """An animated GIF (looping, the last frame held for a second)."""
    out = io.BytesIO()
    pal = [f.convert("P", palette=Image.ADAPTIVE, colors=32) for f in frames]
    durations = [ms_per_frame] * (len(pal) - 1) + [1000]
    pal[0].save(out, format="GIF", save_all=True, append_images=pal[1:], duration=durations, loop=0, optimize=True)
    return out.getvalue()


def robot_colour(i: int) -> tuple[int, int, int]:
    """A distinct colour for robot i of a fleet (hues spread by the golden angle)."""
    h = (i * 0.618034) % 1.0
    k = lambda n: (n + h * 6) % 6
    f = lambda n: int(255 * (0.85 - 0.6 * max(0.0, min(k(n), 4 - k(n), 1))))
    return f(5), f(3), f(1)


def fleet_frame(base: Image.Image, pos: np.ndarray, goal: np.ndarray, trail: np.ndarray, radius: float, scale: int,
                label: str, top: int = 14) -> Image.Image:
    """A fleet at one step: each robot (rows of `pos` [N, 2], NaN when it has left) a disc of its own
    colour with its recent `trail` [k, N, 2] and its goal (`goal` [N, 2]) a square of that colour."""
    img = Image.new("RGB", (base.width, base.height + top), (255, 255, 255))
    img.paste(base.convert("RGB"), (0, top))
    d = ImageDraw.Draw(img)
    xy = lambda p: (float(p[1]) * scale, float(p[0]) * scale + top)
    d.text((2, 1), label, fill=(0, 0, 0))
    rr = max(radius * scale, 2.0)
    for i in range(pos.shape[0]):
        c = robot_colour(i)
        pts = [xy(p) for p in trail[:, i] if np.all(np.isfinite(p))]
        if len(pts) > 1:
            d.line(pts, fill=c, width=1)
        if np.all(np.isfinite(pos[i])):
            gx, gy = xy(goal[i])
            d.rectangle([gx - 2, gy - 2, gx + 2, gy + 2], fill=c, outline=(0, 0, 0))
            x, y = xy(pos[i])
            d.ellipse([x - rr, y - rr, x + rr, y + rr], fill=c, outline=(0, 0, 0))
    return img


def fleet_frames(blocked: np.ndarray, path: np.ndarray, goal: np.ndarray, radius: float, scale: int = 4,
                 title: str = "", trail: int = 12) -> list[Image.Image]:
    """Animation frames of one fleet: positions and goals [T + 1, N, 2] (NaN where a robot has left)."""
    base = map_image(blocked, scale)
    return [fleet_frame(base, path[t], goal[t], path[max(0, t - trail): t + 1], radius, scale,
                        f"{title} step {t}".strip()) for t in range(path.shape[0])]


def fleet_picture(blocked: np.ndarray, path: np.ndarray, goal: np.ndarray, scale: int = 6,
                  title: str = "") -> Image.Image:
    """One fleet's whole run: each robot's path in its own colour from its start (a disc) to where it
    left or ended, its goals as squares of that colour."""
    img = Image.new("RGB", (blocked.shape[1] * scale, blocked.shape[0] * scale + 16), (255, 255, 255))
    img.paste(map_image(blocked, scale).convert("RGB"), (0, 16))
    d = ImageDraw.Draw(img)
    d.text((4, 2), title, fill=(0, 0, 0))
    xy = lambda p: (float(p[1]) * scale, float(p[0]) * scale + 16)
    for i in range(path.shape[1]):
        c = robot_colour(i)
        ok = np.all(np.isfinite(path[:, i]), axis=1)
        pts = [xy(p) for p in path[ok, i]]
        if len(pts) > 1:
            d.line(pts, fill=c, width=2)
        for g in np.unique(goal[ok, i], axis=0):
            gx, gy = xy(g)
            d.rectangle([gx - 3, gy - 3, gx + 3, gy + 3], fill=c, outline=(0, 0, 0))
        if pts:
            x, y = pts[0]
            d.ellipse([x - 4, y - 4, x + 4, y + 4], fill=c, outline=(0, 0, 0))
    return img
