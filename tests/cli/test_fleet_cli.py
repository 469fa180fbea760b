"""Fleets from the command line: train.py and eval.py with --agents, both modes, on image, ROS and Moving AI maps
(the three formats load through one function: the Moving AI map is evaluated, not trained on)."""
import json
import os

import numpy as np
import pytest
from helpers import assert_clean_error, inproc
from PIL import Image

pytestmark = pytest.mark.slow  # trains

FAST = ["--num-envs", "8", "--total-steps", "2400", "--warmup-steps", "800", "--chunk-iters", "50",
        "--eval-episodes", "16", "--batch-size", "32", "--buffer-size", "4000", "--hidden", "16", "--conv", "4x3x2",
        "--goal-features", "8", "--goals-per-map", "8", "--min-clearance", "1.5", "--min-goal-dist", "5"]


def write_maps(tmp_path):
    """One 30 x 30 room with a wall across it as a PNG, a ROS map_server map and a Moving AI map."""
    b = np.zeros((30, 30), bool)
    b[:, :1] = b[:, -1:] = b[:1] = b[-1:] = True
    b[14:16, 6:22] = True
    Image.fromarray(np.where(b, 0, 255).astype(np.uint8)).save(tmp_path / "hall.png")
    Image.fromarray(np.where(b, 0, 254).astype(np.uint8)).save(tmp_path / "office.pgm")
    (tmp_path / "office.yaml").write_text("image: office.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n"
                                          "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    rows = ["".join("@" if c else "." for c in r) for r in b]
    (tmp_path / "arena.map").write_text("type octile\nheight 30\nwidth 30\nmap\n" + "\n".join(rows) + "\n")


def test_fleets_train_and_evaluate_in_both_modes_on_every_map_format(tmp_path):
    """A lifelong fleet trains on a ROS map and an episodic one on a Moving AI map; each policy is evaluated
    on its own map in its own mode, the first also episodic on the same room as a PNG, and a baseline runs
    lifelong on the PNG."""
    write_maps(tmp_path)
    runs = {}
    for name, mode in (("office.yaml", "lifelong"), ("arena.map", "episodic")):
        run = runs[name] = tmp_path / f"run-{mode}"
        proc = inproc("train.py", "--map", str(tmp_path / name), "--agents", "3", "--robot-radius", "0.4", "--fleet",
                      mode, "--horizon", "150", *FAST, "--out", str(run), cwd=str(tmp_path))
        assert proc.returncode == 0, proc.stderr[-3000:]
        head, *rows = open(run / "metrics.csv").read().splitlines()
        assert "greedy_collision" in head and len(rows) == 2  # 8 envs x 3 robots x 50 iterations a chunk
        assert int(rows[-1].split(",")[2]) == 2400  # robot steps
    for name, mode, controller, trained in (("office.yaml", "lifelong", "policy", "office.yaml"),
                                            ("hall.png", "episodic", "policy", "office.yaml"),
                                            ("arena.map", "episodic", "policy", "arena.map"),
                                            ("hall.png", "lifelong", "follow", "arena.map")):
        run = runs[trained]
        stem = os.path.splitext(name)[0] + ("" if controller == "policy" else f"-{controller}")
        gif, out = tmp_path / f"{stem}-{mode}.gif", tmp_path / f"ev-{mode}-{trained}"
        period = ["--robot-control-period", "0.1"] if name == "arena.map" else []  # times in seconds too
        proc = inproc("eval.py", "--checkpoint", str(run), "--map", str(tmp_path / name), "--fleet", mode,
                      "--controller", controller, "--horizon", "60", "--episodes", "9", "--max-steps", "60",
                      "--gif", str(gif), "--out", str(out), *period, cwd=str(tmp_path))
        assert proc.returncode == 0, proc.stderr[-3000:]
        res = json.load(open(out / f"{stem}.json"))
        assert res["agents"] == 3 and res["fleet"] == mode and res["fleets"] == 3
        row = res["per_seed"][0]
        assert row["robots"] == 9 and 0 <= row["success"] <= 1 and 0 <= row["collision"] <= 1
        assert ("throughput" in row) == (mode == "lifelong") and ("makespan" in row) == (mode == "episodic")
        assert gif.stat().st_size > 1000 and (out / f"{stem}.png").exists()
        if period:
            assert row["makespan_s"] == pytest.approx(0.1 * row["makespan"]) and "makespan_s" in proc.stdout
        else:
            assert "makespan_s" not in row
        assert "fleets of 3 robots" in proc.stdout
        if name == "office.yaml":  # a ROS map: the first fleet's paths in metres, in its frame
            assert res["frame"]["resolution"] == 0.05 and len(res["paths_m"]) == 3
            cells = np.array(res["paths_m"][0]) / 0.05  # origin (0, 0): x is the column, y counts rows up
            assert cells.shape[1] == 2 and (cells >= 0).all() and (cells <= 30).all()
        else:
            assert "paths_m" not in res


def test_fleet_baselines_need_no_checkpoint_and_bad_fleet_flags_are_one_line(tmp_path):
    write_maps(tmp_path)
    hall = str(tmp_path / "hall.png")
    proc = inproc("eval.py", "--controller", "replan", "--map", hall, "--agents", "4", "--robot-radius", "0.4",
                  "--episodes", "8", "--max-steps", "80", "--min-clearance", "1.5", "--out", str(tmp_path / "ev"),
                  cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(tmp_path / "ev" / "hall-replan.json"))
    assert res["checkpoint"] is None and res["per_seed"][0]["robots"] == 8
    proc = inproc("eval.py", "--controller", "follow", "--map", hall, "--agents", "4", "--robot-radius", "0.4",
                  "--episodes", "8", "--max-steps", "80", "--min-clearance", "1.5", "--shield", "--shield-prioritized",
                  "--out", str(tmp_path / "evs"), cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.load(open(tmp_path / "evs" / "hall-follow-shield.json"))
    assert res["controller"] == "follow + shield, prioritized" and 0 <= res["per_seed"][0]["shield"] <= 1
    base = ["--controller", "follow", "--map", hall, "--min-clearance", "1.5"]
    for flags, needle in ((["--agents", "4"], "--robot-radius"), (["--fleet", "lifelong"], "--fleet: only with --agents"),
                          (["--agents", "0"], "--agents must be in"),
                          (["--agents", "4", "--robot-radius", "0.4", "--horizon", "0"], "--horizon must be in"),
                          (["--agents", "400", "--robot-radius", "0.4"], "too few for --agents 400"),
                          (["--controller", "prioritized"], "pass --agents > 1")):
        assert_clean_error(inproc("eval.py", *base, *flags, cwd=str(tmp_path)), needle)
    for flags, needle in ((["--agents", "3"], "--robot-radius"), (["--agents", "3", "--robot-radius", "0.4",
                                                                   "--disc-count", "2"], "--disc-count"),
                          (["--agents", "3", "--robot-radius", "0.4", "--fleet", "crowd"], "--fleet must be")):
        assert_clean_error(inproc("train.py", "--map", hall, *FAST, *flags, "--out", str(tmp_path / "r"),
                                  cwd=str(tmp_path)), needle)
    assert not os.path.exists(tmp_path / "r")
