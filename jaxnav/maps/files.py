"""Map files: images, Moving AI `.map` text maps and ROS map_server `.yaml` maps, read into a blocked grid;
names looked up in the project's `maps/`."""
from __future__ import annotations

import os

import numpy as np
from PIL import Image, UnidentifiedImageError

from jaxnav.maps import rosmap
from jaxnav.maps.errors import MapError


def _luminance(img: Image.Image) -> np.ndarray:
    """Luminance in [0, 255] of any Pillow image, transparency composited onto white."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        arr = np.asarray(img, dtype=np.float64)
        if img.mode == "F":
            scale = 1.0 if arr.max(initial=0.0) <= 1.0 else 255.0
            return arr / scale * 255.0
        return arr / 257.0  # 16-bit range onto 8-bit
    has_alpha = img.mode in ("RGBA", "LA", "PA", "RGBa", "La") or "transparency" in img.info
    if has_alpha:
        rgba = img.convert("RGBA")
        white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        img = Image.alpha_composite(white, rgba)
    return np.asarray(img.convert("L"), dtype=np.float64)


def load_image(path: str) -> np.ndarray:
    """Read an image file as `blocked[H, W]` (luminance < 128 is untraversable)."""
    if not os.path.exists(path):
        raise MapError(f"map {path}: file not found")
    if os.path.isdir(path):
        raise MapError(f"map {path}: is a directory, not an image")
    if os.path.getsize(path) == 0:
        raise MapError(f"map {path}: file is empty")
    try:
        with Image.open(path) as img:
            img.load()
            lum = _luminance(img)
    except UnidentifiedImageError:
        raise MapError(f"map {path}: not an image Pillow can read") from None
    except (OSError, SyntaxError, ValueError) as e:
        raise MapError(f"map {path}: truncated or corrupt image ({e})") from None
    return lum < 128.0


def load_movingai(path: str) -> np.ndarray:
    """Read a Moving AI `.map` file (`type`, `height`, `width`, `map`, rows); '.', 'G', 'S' are passable."""
    try:
        with open(path, encoding="ascii", errors="strict") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise MapError(f"map {path}: file not found") from None
    except IsADirectoryError:
        raise MapError(f"map {path}: is a directory, not a map") from None
    except (UnicodeDecodeError, OSError) as e:
        raise MapError(f"map {path}: not a Moving AI text map ({e.__class__.__name__})") from None
    header: dict[str, str] = {}
    for n, line in enumerate(lines):
        if line.strip() == "map":
            rows = [r.rstrip("\r") for r in lines[n + 1:]]
            break
        parts = line.split()
        if len(parts) == 2:
            header[parts[0]] = parts[1]
    else:
        raise MapError(f"map {path}: Moving AI map has no 'map' line")
    if header.get("type", "octile") != "octile":  # the benchmark's grids are octile; others mean other moves
        raise MapError(f"map {path}: Moving AI map type {header['type']} is not supported (only octile)")
    try:
        h, w = int(header["height"]), int(header["width"])
    except (KeyError, ValueError):
        raise MapError(f"map {path}: Moving AI map needs integer 'height' and 'width' lines") from None
    rows = rows[:h]
    if len(rows) != h or any(len(r) < w for r in rows):
        raise MapError(f"map {path}: Moving AI map has fewer than {h} rows of {w} characters")
    grid = np.array([list(r[:w]) for r in rows])
    return ~np.isin(grid, [".", "G", "S"])


ROS_SUFFIXES = (".yaml", ".yml")


def read_blocked(path: str, unknown_free: bool = False, resolution: float = 0.0) -> np.ndarray:
    """Read any supported map file: an image, a Moving AI `.map`, or a ROS map_server `.yaml` (whose unknown
    cells are untraversable unless `unknown_free`). With `resolution`, resampled to coarser cells of that
    size: metres on a ROS map, the file's own cells (pixels) on the others."""
    if path.lower().endswith(ROS_SUFFIXES):
        return rosmap.read_ros(path, unknown_free, resolution)[0]
    blocked = load_movingai(path) if path.lower().endswith(".map") else load_image(path)
    if not resolution:
        return blocked
    own = rosmap.Frame(resolution=1.0, origin=(0.0, 0.0, 0.0), height=blocked.shape[0])
    return rosmap.coarsen(blocked, own, resolution, path, unit="-pixel")[0]


_PACKAGED_MAPS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")  # maps/, linked or in a wheel


# the project's maps/: shipped in the wheel, or the checkout's own beside the package (an editable install)
MAPS_DIR = _PACKAGED_MAPS if os.path.isdir(_PACKAGED_MAPS) else os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "maps")


def resolve_map_path(name: str, maps_dir: str | None = None) -> str:
    """A path that exists is used as is; otherwise the name is looked up in the project's `maps/` folder
    (so `maze2.png` and `heldout/utrap.png` work from anywhere)."""
    if os.path.exists(name):
        return name
    maps_dir = maps_dir or MAPS_DIR
    candidate = os.path.join(maps_dir, name)
    return candidate if os.path.exists(candidate) or os.sep not in name else name
