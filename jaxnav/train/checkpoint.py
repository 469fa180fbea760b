"""Checkpoints: one file holding the config, the map and the full training state, written atomically.

Layout: 8-byte magic, 32-byte SHA-256 of the payload, then the payload (flax msgpack). A truncated or
corrupted file fails the checksum and is reported as such; a reader never sees a half-written file
because writes go to a temporary file that is flushed, synced and renamed over the old one.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from typing import Any

import jax
import numpy as np
from flax import serialization

from jaxnav.config import PAPER, RENAMED, TrainConfig, typed, validate
from jaxnav.errors import ConfigError

MAGIC = b"JAXNAV01"
FILENAME = "checkpoint.ckpt"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the reason."""


def atomic_write(path: str, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the new one, never a part (an
    OSError names `path`)."""
    try:
        _replace_with(path, data)
    except OSError as e:
        raise OSError(e.errno, e.strerror, path) from None


def _replace_with(path: str, data: bytes) -> None:
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # what a plain open() would have given, not mkstemp's 0600
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save(path: str, cfg: TrainConfig, maps: list[tuple[str, np.ndarray]], state: Any, extra: dict) -> None:
    """Write a checkpoint: config, the training maps as (name, blocked), training state and `extra`."""
    tree = {
        "config": json.dumps(dataclasses.asdict(cfg)),
        "map": {"blocked": np.asarray(maps[0][1], np.uint8), "name": maps[0][0]},
        "bank": {str(k): {"blocked": np.asarray(b, np.uint8), "name": n} for k, (n, b) in enumerate(maps)},
        "state": serialization.to_state_dict(state),
        "extra": json.dumps(extra),
    }
    payload = serialization.msgpack_serialize(tree)
    atomic_write(path, MAGIC + hashlib.sha256(payload).digest() + payload)


@dataclasses.dataclass
class Loaded:
    """A checkpoint's contents; `state` is a nested dict (see `restore_into`)."""

    config: TrainConfig
    blocked: np.ndarray  # the first (for most runs the only) training map
    map_name: str
    state: dict
    extra: dict
    bank: list[tuple[str, np.ndarray]]  # every training map, as (name, blocked)


def stored_config(values: dict, path: str) -> TrainConfig:
    """The stored configuration, its types and values checked as the flags' are (CheckpointError naming
    the key)."""
    try:
        cfg = TrainConfig(**typed(values, f"checkpoint {path}: its stored config"))
        validate(cfg)
    except ConfigError as e:
        text = str(e)
        raise CheckpointError(text if text.startswith("checkpoint") else
                              f"checkpoint {path}: its stored config cannot run ({text})") from None
    return cfg


def load(path: str) -> Loaded:
    """Read and verify a checkpoint file (or the checkpoint inside a run folder)."""
    if os.path.isdir(path):
        path = os.path.join(path, FILENAME)
    if not os.path.exists(path):
        raise CheckpointError(f"checkpoint {path}: file not found")
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 40 or data[:8] != MAGIC:
        raise CheckpointError(f"checkpoint {path}: not a jaxnav checkpoint (bad header or too short)")
    payload = data[40:]
    if hashlib.sha256(payload).digest() != data[8:40]:
        raise CheckpointError(f"checkpoint {path}: truncated or corrupted (checksum mismatch)")
    try:
        tree = serialization.msgpack_restore(payload)
        fields = {f.name for f in dataclasses.fields(TrainConfig)}
        cfg_dict = {RENAMED.get(k, k): v for k, v in json.loads(tree["config"]).items()}  # written before the renames
        cfg_dict.setdefault("policy", "online")  # checkpoints from before --policy evaluated the online actor
        for key, value in PAPER.items():  # checkpoints from before the defaults left the paper's
            cfg_dict.setdefault(key, value)
        cfg = stored_config({k: v for k, v in cfg_dict.items() if k in fields}, path)
        stored = tree.get("bank") or {"0": tree["map"]}
        bank = [(str(stored[k]["name"]), np.asarray(stored[k]["blocked"]).astype(bool))
                for k in sorted(stored, key=int)]
        return Loaded(config=cfg, blocked=bank[0][1], map_name=bank[0][0], state=tree["state"],
                      extra=json.loads(tree["extra"]), bank=bank)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: unreadable contents ({e.__class__.__name__}: {e})") from None


def restore_into(template: Any, state: dict, path: str) -> Any:
    """Fill a pytree `template` from a checkpoint's state dict, checking every shape."""
    try:
        restored = serialization.from_state_dict(template, state)
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path}: does not match this configuration ({e})") from None
    bad = [(a.shape, b.shape) for a, b in zip(jax.tree_util.tree_leaves(template), jax.tree_util.tree_leaves(restored))
           if np.shape(a) != np.shape(b)]
    if bad:
        raise CheckpointError(f"checkpoint {path}: array shapes differ from this configuration, e.g. "
                              f"{bad[0][1]} stored where {bad[0][0]} is expected")
    return restored
