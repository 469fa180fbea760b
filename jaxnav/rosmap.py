"""ROS map_server maps: a `.yaml` beside an image (`.pgm` most often), read as map_server reads them.

    image: office.pgm          # relative to the yaml file
    resolution: 0.05           # metres per cell
    origin: [-10.0, -10.0, 0.0]  # the pose of the lower-left pixel (x, y, yaw)
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196

As map_server does in its default trinary mode: v is the mean of a pixel's channels (an alpha channel
included), replaced by 255 - v with `negate: 1`; the occupancy probability is p = (255 - v) / 255;
p > occupied_thresh is occupied, p < free_thresh is free, anything between is unknown. Unknown cells are
untraversable unless `unknown_free`. The flat key: value layout map_server writes is parsed here, so no
YAML library is needed.
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
from PIL import Image, UnidentifiedImageError

from jaxnav.maps import MapError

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


def _value(text: str, path: str, key: str):
    text = text.strip()
    if text.startswith("[") and text.endswith("]"):
        try:
            return [float(v) for v in text[1:-1].split(",") if v.strip()]
        except ValueError:
            raise MapError(f"map {path}: '{key}' must be a list of numbers, got {text}") from None
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    try:
        return float(text)
    except ValueError:
        return text


def parse_yaml(path: str) -> dict:
    """The flat `key: value` mapping of a map_server yaml file (comments and quotes allowed)."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise MapError(f"map {path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"map {path}: cannot read it ({e.__class__.__name__})") from None
    out = {}
    for n, line in enumerate(lines, 1):
        line = line.split("#", 1)[0].rstrip()
        if not line.strip():
            continue
        if ":" not in line:
            raise MapError(f"map {path}: line {n} is not 'key: value'")
        key, text = line.split(":", 1)
        out[key.strip()] = _value(text, path, key.strip())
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


def frame_line(path: str) -> str:
    """A ROS map's frame in words: its resolution and origin."""
    f = read_ros(path)[1]
    return f"{f.resolution:g} m per cell, origin ({f.origin[0]:g}, {f.origin[1]:g}, yaw {f.origin[2]:g})"


def read_ros(path: str, unknown_free: bool = False) -> tuple[np.ndarray, Frame]:
    """`blocked[H, W]` and the world frame of a map_server yaml file (MapError naming what is wrong)."""
    meta = parse_yaml(path)
    missing = [k for k in REQUIRED if k not in meta]
    if missing:
        raise MapError(f"map {path}: missing key(s) {', '.join(missing)}")
    occ, free = meta["occupied_thresh"], meta["free_thresh"]
    if not all(isinstance(v, float) for v in (occ, free, meta["resolution"])):
        raise MapError(f"map {path}: resolution, occupied_thresh and free_thresh must be numbers")
    if not 0.0 <= free < occ <= 1.0:
        raise MapError(f"map {path}: thresholds out of order (need 0 <= free_thresh < occupied_thresh <= 1, got "
                       f"free_thresh {free:g}, occupied_thresh {occ:g})")
    if meta["resolution"] <= 0:
        raise MapError(f"map {path}: resolution must be > 0, got {meta['resolution']:g}")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapError(f"map {path}: origin must be [x, y, yaw]")
    if str(meta.get("mode", "trinary")) != "trinary":
        raise MapError(f"map {path}: only map_server's trinary mode is supported, got mode {meta['mode']}")
    image = os.path.join(os.path.dirname(os.path.abspath(path)), str(meta["image"]))  # absolute stays absolute
    try:
        with Image.open(image) as img:
            img.load()
            arr = channels(img)
    except FileNotFoundError:
        raise MapError(f"map {path}: its image {meta['image']} was not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise MapError(f"map {path}: its image {meta['image']} cannot be read ({e.__class__.__name__})") from None
    value = arr.mean(axis=-1)
    if int(meta["negate"]):
        value = 255.0 - value
    p = (255.0 - value) / 255.0
    occupied, known_free = p > occ, p < free
    blocked = occupied | (~known_free & ~np.asarray(unknown_free))
    frame = Frame(resolution=float(meta["resolution"]), origin=(origin[0], origin[1], origin[2]), height=blocked.shape[0])
    return blocked, frame
