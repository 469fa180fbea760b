"""What a run needs in memory, from shapes alone, against what the machine has now."""
from __future__ import annotations

import jax
import numpy as np

from jaxnav.config import TrainConfig
from jaxnav.env import nav, physics
from jaxnav.learn import buffer
from jaxnav.maps.grid import MAX_PAIRS
from jaxnav.train.bank import STARTS_PER_GOAL


def estimate_bytes(cfg: TrainConfig, map_shape: tuple[int, int], n_maps: int = 1) -> dict[str, int]:
    """Memory a run needs, from shapes alone: replay buffer, map bank and per-environment state."""
    per_transition = sum(int(np.prod(x.shape)) * x.dtype.itemsize
                         for x in jax.tree_util.tree_leaves(buffer.transition_spec(cfg.discs_seen, nav.goal_size(cfg.robot),
                                                                               cfg.robot_drive == "diff")))
    buf = cfg.buffer_size * per_transition * cfg.num_seeds
    h, w = map_shape
    pad = 2 * physics.PAD
    per_map = 4 * ((h + pad) * (w + pad) + h * w)
    if cfg.guidance == "geodesic":
        per_map += 20 * cfg.goals_per_map * STARTS_PER_GOAL + 4 * cfg.goals_per_map * (h + 4) * (w + 4)
    else:
        per_map += 20 * MAX_PAIRS
    maps = 2 * n_maps * per_map  # training and evaluation copies
    # per env and step: observation, state, action, transition and their auto-reset copies (~4 KB, twice
    # that with the obstacles' patch channel, plus their centres)
    seen = cfg.discs_seen
    envs = (cfg.steps_per_iter + cfg.eval_episodes) * cfg.num_seeds * (4096 * (2 if seen else 1) + 256 * seen)
    # the device copy, the host copy made for the checkpoint and its serialised bytes
    return {"buffer": buf, "maps": maps, "envs": envs, "total": 3 * buf + maps + envs + 256 * 2**20}


def available_bytes() -> int:
    """Physical memory available now (Linux), or a large number where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 1 << 62
