"""A training configuration as a TOML file: `--config run.toml` reads one, `--dump-config` writes one, the
flags' names as keys."""
from __future__ import annotations

import dataclasses
import difflib
import json

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from jaxnav.config import RENAMED, TOPICS, ConfigError, TrainConfig, topic, typed


def read_toml(path: str) -> dict:
    """The settings of a `--config` file: the flags' names as keys (with - or _), checked for names and
    types (ConfigError naming the file and the key)."""
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"--config {path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"--config {path}: is a folder") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"--config {path}: not a TOML file ({e})") from None
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {}
    for key, value in raw.items():
        field = RENAMED.get(key.replace("-", "_"), key.replace("-", "_"))
        if field not in names:
            near = difflib.get_close_matches(key.replace("_", "-"), [n.replace("_", "-") for n in names], n=1)
            raise ConfigError(f"--config {path}: no setting {key}" + (f"; did you mean {near[0]}?" if near else ""))
        if field == "map" and isinstance(value, list) and all(isinstance(v, str) for v in value):
            value = ",".join(value)
        values[field] = value
    return typed(values, f"--config {path}")


def to_toml(cfg: TrainConfig) -> str:
    """A config as a `--config` file, by topic, each setting under its flag's name."""
    lines = []
    for name in TOPICS:
        lines.append(f"# {name}")
        for f in dataclasses.fields(cfg):
            if topic(f.name) == name:
                v = getattr(cfg, f.name)
                text = ("true" if v else "false") if isinstance(v, bool) else json.dumps(v) if isinstance(v, str) \
                    else repr(v)
                lines.append(f"{f.name.replace('_', '-')} = {text}")
        lines.append("")
    return "\n".join(lines)
