"""A bank of every unusual map format, with geodesic guidance and moving obstacles, through train.py,
--resume and eval.py (its own file: the heaviest CLI test, so the two test workers share the load)."""
import json
import os

import numpy as np
import pytest
from helpers import TINY, assert_clean_error, inproc, room, write_unusual_maps
from PIL import Image

pytestmark = pytest.mark.slow  # trains, or runs the CLIs in processes of their own


def test_bank_of_unusual_maps_with_geodesic_guidance_and_obstacles(tmp_path):
    """Every unusual format in one bank (a glob and repeated --map), plus a generated map, trained with
    geodesic guidance and 1-2 wandering obstacles per episode, then resumed; eval.py needs --map for a
    bank, evaluates with the checkpoint's guidance and its 2 wandering obstacles, runs the planner on the
    same episodes and writes a GIF."""
    from jaxnav.maps.files import read_blocked, resolve_map_path
    from jaxnav.train import checkpoint
    folder = tmp_path / "maps"
    for path in write_unusual_maps(str(folder)):  # each format reads back as the same room (eval.py's reader)
        np.testing.assert_array_equal(read_blocked(resolve_map_path(path)), room() == 0)
    out = str(tmp_path / "bank")
    flags = [f for f in TINY[2:]] + ["--map", str(folder / "*.png"), "--map", str(folder / "m.bmp"), "--map",
                                     str(folder / "m.map"), "--procedural", "1", "--procedural-size", "24",
                                     "--guidance", "geodesic", "--goals-per-map", "4", "--total-steps", "800",
                                     "--disc-count", "2", "--disc-min-count", "1", "--disc-turn", "0.3",
                                     "--disc-tumble", "0.2", "--disc-stop", "0.1"]
    proc = inproc("train.py", *flags, "--out", out)  # train.py's main() here (test_cli.py runs it as a process)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "map bank: 7 map(s) of 24x24, 28 distance fields" in proc.stderr
    header = open(os.path.join(out, "metrics.csv")).readline().strip()
    assert header.endswith("q_mean,greedy_collision,collision_rate")
    proc = inproc("train.py", "--resume", out, "--total-steps", "1500")  # the program from the compilation cache
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert ("--total-steps 1,500 rounds up to 1,600: whole chunks of --chunk-iters 10 iterations of --num-envs 16"
            in proc.stderr)
    assert len(open(os.path.join(out, "metrics.csv")).read().splitlines()) == 1 + 10
    cfg = checkpoint.load(out).config
    assert cfg.disc_min_count == 1  # resumed with its own settings
    assert (cfg.disc_turn, cfg.disc_tumble, cfg.disc_stop) == (0.3, 0.2, 0.1)
    assert_clean_error(inproc("eval.py", "--checkpoint", out), "bank of 7 maps", "--map")
    assert_clean_error(inproc("eval.py", "--checkpoint", out, "--map", "room16.png", "--disc-count", "0"),
                       "--disc-count", "trained with")
    common = ["--checkpoint", out, "--map", str(folder / "m.map"), "--episodes", "8", "--max-steps", "20",
              "--paths", "2", "--out", str(tmp_path / "ev")]
    proc = inproc("eval.py", *common, "--gif", str(tmp_path / "a.gif"), "--gif-episodes", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(tmp_path / "ev" / "m.json"))
    assert res["guidance"] == "geodesic" and res["episodes"] == 8
    assert res["disc_count"] == 2 and (res["disc_turn"], res["disc_tumble"], res["disc_stop"]) == (0.3, 0.2, 0.1)
    s = res["per_seed"][0]
    assert s["success"]["mean"] + s["collision"]["mean"] + s["timeout"]["mean"] == pytest.approx(1.0)
    gif = Image.open(tmp_path / "a.gif")
    assert gif.n_frames > 1 and gif.size[0] > 1.5 * gif.size[1] > 0  # two episodes side by side, animated
    proc = inproc("eval.py", *common, "--controller", "replan")  # (the follower: test_cli.py, without a checkpoint)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(tmp_path / "ev" / "m-replan.json"))
    assert res["controller"] == "replan" and res["decision_ms"] > 0
    assert res["disc_count"] == 2 and (res["disc_turn"], res["disc_tumble"], res["disc_stop"]) == (0.3, 0.2, 0.1)
    assert "controller replan" in proc.stdout
