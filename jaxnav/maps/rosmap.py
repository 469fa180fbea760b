"""ROS map_server maps: a `.yaml` beside an image (`.pgm` most often), read as map_server reads them.

    image: office.pgm          # relative to the yaml file
    resolution: 0.05           # metres per cell
    origin: [-10.0, -10.0, 0.0]  # the pose of the lower-left pixel (x, y, yaw)
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196

As map_server does in its default trinary mode: v is the mean of a pixel's channels (an alpha channel
included), replaced by 255 - v with `negate: 1` (or `true`, as nav2 writes it); the occupancy
probability is p = (255 - v) / 255; p > occupied_thresh is occupied, p < free_thresh is free, anything
between is unknown. `mode: scale` reads the same, but a transparent pixel is unknown and its colour
channels alone give v; `mode: raw` takes v itself as the occupancy percentage (0 free, 100 occupied,
above 100 unknown). Unknown cells are untraversable unless `unknown_free`. The yaml that map_server and
nav2 write (flat `key: value` lines, lists in brackets or as `- item` lines below their key) is parsed
here, so no YAML library is needed; every error names the file and the key.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
from PIL import Image, UnidentifiedImageError

from jaxnav.maps.errors import MapError

REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")


@dataclasses.dataclass(frozen=True)
class Frame:
    """Where a grid lies in the world: metres per cell and the lower-left corner's pose."""

    resolution: float
    origin: tuple[float, float, float]
    height: int  # rows of the grid (row 0 is the image's top)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """(row, col) positions in cells [..., 2] -> (x, y) in metres (yaw of the origin applied)."""
        pts = np.asarray(points, np.float64)
        x, y = pts[..., 1] * self.resolution, (self.height - pts[..., 0]) * self.resolution
        c, s = np.cos(self.origin[2]), np.sin(self.origin[2])
        return np.stack([self.origin[0] + c * x - s * y, self.origin[1] + s * x + c * y], axis=-1)


MODES = ("trinary", "scale", "raw")
TRUE, FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")  # YAML's booleans, and map_server's 0 / 1


def _number_list(items: list[str], path: str, key: str) -> list[float]:
    try:
        return [float(v) for v in items]
    except ValueError:
        raise MapError(f"map {path}: key '{key}' must be a list of numbers, got {items}") from None


def _value(text: str, path: str, key: str):
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        return _number_list([v.strip() for v in text[1:-1].split(",") if v.strip()], path, key)
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    try:
        return float(text)
    except ValueError:
        return text


def _flag(value, path: str, key: str) -> bool:
    """A yaml boolean: 0 / 1 as map_server writes it, true / false as nav2 does."""
    text = str(int(value) if isinstance(value, float) and value in (0.0, 1.0) else value).strip().lower()
    if text not in TRUE + FALSE:
        raise MapError(f"map {path}: key '{key}' must be 0, 1, true or false, got {value}")
    return text in TRUE


def parse_yaml(path: str) -> dict:
    """The flat `key: value` mapping of a map_server yaml file (comments and quotes allowed)."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise MapError(f"map {path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"map {path}: cannot read it ({e.__class__.__name__})") from None
    out, listing = {}, None  # listing: the key whose `- item` lines follow
    for n, line in enumerate(lines, 1):
        line = line.split("#", 1)[0].rstrip()
        if not line.strip():
            continue
        if line.strip().startswith("- "):
            if listing is None:
                raise MapError(f"map {path}: line {n} is a list item under no key")
            out[listing].append(line.strip()[2:].strip())
            continue
        if listing is not None:
            out[listing] = _number_list(out[listing], path, listing)
            listing = None
        if ":" not in line:
            raise MapError(f"map {path}: line {n} is not 'key: value'")
        key, text = (s.strip() for s in line.split(":", 1))
        if text:
            out[key] = _value(text, path, key)
        else:
            out[key], listing = [], key
    if listing is not None:
        out[listing] = _number_list(out[listing], path, listing)
    return out


def channels(img: Image.Image) -> np.ndarray:
    """float64[H, W, C]: a pixel's 8-bit channels as map_server sees them (palette images expanded)."""
    if img.mode == "P":
        img = img.convert("RGBA" if "transparency" in img.info else "RGB")
    elif img.mode in ("1", "I;16", "I;16B", "I;16L", "I", "F"):
        arr = np.asarray(img, np.float64)
        return (arr * 255.0 if img.mode == "1" else arr / 257.0 if img.mode.startswith("I;16") else arr)[..., None]
    arr = np.asarray(img, np.float64)
    return arr if arr.ndim == 3 else arr[..., None]


def classify(arr: np.ndarray, mode: str, negate: bool, occ: float, free: float) -> tuple[np.ndarray, np.ndarray]:
    """(occupied, known free) cells of an image's channels [H, W, C] under a map_server mode."""
    alpha = arr.shape[-1] in (2, 4)
    colour = arr[..., :-1] if alpha and mode != "trinary" else arr  # trinary averages alpha in, as map_server
    value = colour.mean(axis=-1)
    if mode == "raw":
        known = value <= 100.0  # above 100 (255 most often) is unknown
        return known & (value > occ * 100.0), value < free * 100.0
    if negate:
        value = 255.0 - value
    p = (255.0 - value) / 255.0
    occupied, known_free = p > occ, p < free
    if alpha and mode == "scale":  # a transparent pixel is unknown
        clear = arr[..., -1] < 255.0
        occupied, known_free = occupied & ~clear, known_free & ~clear
    return occupied, known_free


def frame_line(path: str, resolution: float = 0.0) -> str:
    """A ROS map's frame in words: its resolution and origin."""
    return describe(read_ros(path, resolution=resolution)[1])


def describe(f: Frame) -> str:
    """A frame in words: its resolution and origin."""
    return f"{f.resolution:g} m per cell, origin ({f.origin[0]:g}, {f.origin[1]:g}, yaw {f.origin[2]:g})"


def coarsen(blocked: np.ndarray, frame: Frame, resolution: float, path: str, unit: str = " m") -> tuple[np.ndarray, Frame]:
    """The grid resampled to cells of `resolution` metres (of the map's `unit`), a whole multiple of the
    map's: a coarse cell is blocked if any of its fine cells is (the map's edge padded with blocked cells,
    as outside it is); the origin, the lower-left corner, stays where it was."""
    factor = resolution / frame.resolution
    k = int(round(factor))
    if k < 1 or abs(factor - k) > 1e-6 * factor:
        raise MapError(f"map {path}: --resolution {resolution:g} must be a whole multiple of its "
                       f"{frame.resolution:g}{unit} cells")
    h, w = blocked.shape
    top, right = (-h) % k, (-w) % k  # the padding goes on top, so the lower-left corner keeps its place
    grid = np.pad(blocked, ((top, 0), (0, right)), constant_values=True)
    coarse = grid.reshape(grid.shape[0] // k, k, grid.shape[1] // k, k).any(axis=(1, 3))
    return coarse, Frame(resolution=frame.resolution * k, origin=frame.origin, height=coarse.shape[0])


def read_ros(path: str, unknown_free: bool = False, resolution: float = 0.0) -> tuple[np.ndarray, Frame]:
    """`blocked[H, W]` and the world frame of a map_server yaml file (MapError naming what is wrong), at
    its own resolution or resampled to cells of `resolution` metres (`coarsen`)."""
    meta = parse_yaml(path)
    missing = [k for k in REQUIRED if k not in meta]
    if missing:
        raise MapError(f"map {path}: missing key(s) {', '.join(missing)}")
    occ, free = meta["occupied_thresh"], meta["free_thresh"]
    for key in ("resolution", "occupied_thresh", "free_thresh"):
        if not isinstance(meta[key], float):
            raise MapError(f"map {path}: key '{key}' must be a number, got {meta[key]}")
    if not 0.0 <= free < occ <= 1.0:
        raise MapError(f"map {path}: thresholds out of order (need 0 <= free_thresh < occupied_thresh <= 1, got "
                       f"free_thresh {free:g}, occupied_thresh {occ:g})")
    if meta["resolution"] <= 0:
        raise MapError(f"map {path}: key 'resolution' must be > 0, got {meta['resolution']:g}")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapError(f"map {path}: key 'origin' must be [x, y, yaw], got {origin}")
    mode = str(meta.get("mode", "trinary"))
    if mode not in MODES:
        raise MapError(f"map {path}: key 'mode' must be one of {', '.join(MODES)}, got {mode}")
    negate = _flag(meta["negate"], path, "negate")
    image = os.path.join(os.path.dirname(os.path.abspath(path)), str(meta["image"]))  # absolute stays absolute
    try:
        with Image.open(image) as img:
            img.load()
            arr = channels(img)
    except FileNotFoundError:
        raise MapError(f"map {path}: key 'image': {meta['image']} was not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise MapError(f"map {path}: key 'image': {meta['image']} cannot be read ({e.__class__.__name__})") from None
    occupied, known_free = classify(arr, mode, negate, occ, free)
    blocked = occupied | (~known_free & ~np.asarray(unknown_free))
    frame = Frame(resolution=float(meta["resolution"]), origin=(origin[0], origin[1], origin[2]), height=blocked.shape[0])
    return coarsen(blocked, frame, resolution, path) if resolution else (blocked, frame)
