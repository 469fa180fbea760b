"""ROS map_server maps: the yaml's thresholds, negate and unknown cells, the world frame, bad files."""
import json
import os

import numpy as np
import pytest
from PIL import Image

from jaxnav.maps import rosmap
from jaxnav.maps.errors import MapError
from jaxnav.maps.files import read_blocked

YAML = """image: {image}
resolution: 0.05   # metres per cell
origin: [-1.0, 2.0, 0.0]
negate: {negate}
occupied_thresh: {occ}
free_thresh: {free}
"""


def write(tmp_path, pixels, negate=0, occ=0.65, free=0.196, image="m.pgm", mode="L", **drop):
    Image.fromarray(np.asarray(pixels, np.uint8), mode=mode).save(tmp_path / image)
    text = YAML.format(image=image, negate=negate, occ=occ, free=free)
    for key in drop:
        text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(key))
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return str(path)


# one row each of: black (occupied), map_server's free 254, its unknown grey 205, mid grey 128
ROWS = np.array([[0] * 4, [254] * 4, [205] * 4, [128] * 4])


def test_thresholds_negate_and_unknown_as_map_server_reads_them(tmp_path):
    path = write(tmp_path, ROWS)
    # p = (255 - v) / 255: 1.0 occupied; 0.004 free; 0.196 (just above free_thresh) and 0.498 unknown
    np.testing.assert_array_equal(read_blocked(path)[:, 0], [True, False, True, True])
    np.testing.assert_array_equal(read_blocked(path, unknown_free=True)[:, 0], [True, False, False, False])
    path = write(tmp_path, ROWS, negate=1)  # p = v / 255: 0 free, 0.996 occupied, 0.80 occupied, 0.50 unknown
    np.testing.assert_array_equal(read_blocked(path, unknown_free=True)[:, 0], [False, True, True, False])


def test_colour_and_alpha_are_averaged_like_map_server(tmp_path):
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[0] = [255, 255, 255, 255]  # white, opaque: free
    rgba[1] = [255, 255, 255, 0]  # white, transparent: mean 191.25, p = 0.25 (trinary mode averages alpha in)
    path = write(tmp_path, rgba, image="m.png", mode="RGBA")
    np.testing.assert_array_equal(read_blocked(path)[:, 0], [False, True])  # 0.25 is unknown: blocked


def test_world_frame():
    f = rosmap.Frame(resolution=0.05, origin=(-1.0, 2.0, 0.0), height=4)
    # (row, col): the lower-left corner (row 4, col 0) is the origin; x grows with columns, y upwards
    np.testing.assert_allclose(f.to_world([[4.0, 0.0], [0.0, 10.0]]), [[-1.0, 2.0], [-0.5, 2.2]])
    turned = rosmap.Frame(resolution=1.0, origin=(0.0, 0.0, np.pi / 2), height=0)
    np.testing.assert_allclose(turned.to_world([[0.0, 1.0]]), [[0.0, 1.0]], atol=1e-12)  # yaw 90 deg: x -> y


@pytest.mark.parametrize("case,needle", [
    ("missing-key", "missing key(s) resolution"), ("order", "thresholds out of order"),
    ("no-image", "key 'image': m.pgm was not found"), ("bad-line", "is not 'key: value'"),
    ("origin", "key 'origin' must be"), ("mode", "key 'mode' must be one of trinary, scale, raw"),
    ("no-file", "file not found"), ("negate", "key 'negate' must be 0, 1, true or false, got maybe"),
    ("number", "key 'resolution' must be a number"), ("list", "key 'origin' must be a list of numbers"),
    ("stray-item", "list item under no key"),
])
def test_bad_yaml_is_a_clear_error(tmp_path, case, needle):
    path = write(tmp_path, ROWS, **({"resolution": True} if case == "missing-key" else {}))
    text = open(path).read()
    if case == "order":
        path = write(tmp_path, ROWS, occ=0.2, free=0.5)
    elif case == "no-image":
        os.remove(tmp_path / "m.pgm")
    elif case == "bad-line":
        open(path, "w").write(text + "this line has no colon\n")
    elif case == "origin":
        open(path, "w").write(text.replace("[-1.0, 2.0, 0.0]", "[1, 2]"))
    elif case == "mode":
        open(path, "w").write(text + "mode: fancy\n")
    elif case == "negate":
        open(path, "w").write(text.replace("negate: 0", "negate: maybe"))
    elif case == "number":
        open(path, "w").write(text.replace("resolution: 0.05", "resolution: fine"))
    elif case == "list":
        open(path, "w").write(text.replace("origin: [-1.0, 2.0, 0.0]", "origin:\n  - -1.0\n  - north\n  - 0.0"))
    elif case == "stray-item":
        open(path, "w").write("- 1.0\n" + text)
    elif case == "no-file":
        path = str(tmp_path / "none.yaml")
    with pytest.raises(MapError, match=needle.replace("(", r"\(").replace(")", r"\)")) as e:
        read_blocked(path)
    assert path in str(e.value)  # every error names the file


def test_what_nav2_writes_reads_as_map_server_does(tmp_path):
    """nav2's map_saver writes `negate: false` and may write lists in block style; both read as the flat
    form does."""
    flat = read_blocked(write(tmp_path, ROWS, negate=1))
    text = open(tmp_path / "m.yaml").read().replace("negate: 1", "negate: true")
    block = text.replace("origin: [-1.0, 2.0, 0.0]", "origin:\n  - -1.0\n  - 2.0\n  - 0.0\nmode: trinary")
    (tmp_path / "nav2.yaml").write_text(block)
    np.testing.assert_array_equal(read_blocked(str(tmp_path / "nav2.yaml")), flat)
    assert rosmap.read_ros(str(tmp_path / "nav2.yaml"))[1].origin == (-1.0, 2.0, 0.0)
    for word, want in (("false", False), ("False", False), ("0", False), ("yes", True), ("1", True)):
        assert rosmap._flag(rosmap._value(word, "m.yaml", "negate"), "m.yaml", "negate") is want


def test_scale_and_raw_modes(tmp_path):
    """scale: a transparent pixel is unknown whatever its colour; raw: the pixel is the occupancy in percent."""
    rgba = np.zeros((3, 2, 4), np.uint8)
    rgba[0] = [255, 255, 255, 255]  # white, opaque: free
    rgba[1] = [255, 255, 255, 0]  # white, transparent: unknown in scale mode
    rgba[2] = [0, 0, 0, 255]  # black: occupied
    path = write(tmp_path, rgba, image="m.png", mode="RGBA")
    open(path, "a").write("mode: scale\n")
    np.testing.assert_array_equal(read_blocked(path)[:, 0], [False, True, True])
    np.testing.assert_array_equal(read_blocked(path, unknown_free=True)[:, 0], [False, False, True])
    raw = np.array([[0, 0], [100, 100], [50, 50], [255, 255]])  # free, occupied, between, unknown
    path = write(tmp_path, raw, image="r.png")
    open(path, "a").write("mode: raw\n")
    np.testing.assert_array_equal(read_blocked(path)[:, 0], [False, True, True, True])
    np.testing.assert_array_equal(read_blocked(path, unknown_free=True)[:, 0], [False, True, False, False])


def test_coarsen_blocks_a_cell_if_any_of_its_cells_is():
    from jaxnav.maps.rosmap import Frame, coarsen
    fine = np.zeros((5, 4), bool)
    fine[4, 1] = True  # the lower-left block of the coarse grid
    fine[1, 3] = True
    coarse, frame = coarsen(fine, Frame(0.05, (1.0, 2.0, 0.0), 5), 0.1, "m.yaml")
    # a row of blocked cells pads the top (the lower-left corner, the origin, stays), then 2x2 blocks
    np.testing.assert_array_equal(coarse, [[True, True], [False, True], [True, False]])
    assert frame == Frame(0.1, (1.0, 2.0, 0.0), 3)
    np.testing.assert_allclose(frame.to_world(np.array([3.0, 0.0])), (1.0, 2.0))  # the corner, in both frames
    with pytest.raises(MapError, match="whole multiple"):
        coarsen(fine, Frame(0.05, (0, 0, 0), 5), 0.12, "m.yaml")


def test_resolution_coarsens_an_image_and_a_movingai_map_by_their_cells(tmp_path):
    """--resolution K on an image or a Moving AI map: cells of K pixels (or .map cells), blocked if any
    of theirs is, as on a ROS map; a size that is not a whole number of them is one MapError."""
    from PIL import Image
    fine = np.zeros((6, 6), bool)
    fine[0, 5] = fine[3, 2] = True
    Image.fromarray(np.where(fine, 0, 255).astype(np.uint8)).save(tmp_path / "m.png")
    (tmp_path / "m.map").write_text("type octile\nheight 6\nwidth 6\nmap\n"
                                    + "\n".join("".join("@" if b else "." for b in row) for row in fine) + "\n")
    want = [[False, False, True], [False, True, False], [False, False, False]]
    for name in ("m.png", "m.map"):
        np.testing.assert_array_equal(read_blocked(str(tmp_path / name), resolution=2), want)
        np.testing.assert_array_equal(read_blocked(str(tmp_path / name), resolution=1), fine)
        with pytest.raises(MapError, match="whole multiple of its 1-pixel cells"):
            read_blocked(str(tmp_path / name), resolution=1.5)


@pytest.mark.slow
def test_eval_prints_a_path_in_metres(tmp_path):
    """eval.py on a ROS map (a baseline, no checkpoint): the JSON keeps the frame, every length metric in
    metres too and the episodes' paths in metres, one list each; --resolution resamples the map."""
    from helpers import assert_clean_error, inproc
    room = np.full((24, 24), 254, np.uint8)
    room[10:14, 10:14] = 0
    room[0, :] = 205  # a row of unknown cells at the top: blocked by default
    path = write(tmp_path, room)
    proc = inproc("eval.py", "--controller", "follow", "--map", path, "--episodes", "4", "--max-steps", "40",
                  "--out", str(tmp_path / "ev"), cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    res = json.load(open(tmp_path / "ev" / "m-follow.json"))
    assert res["frame"] == {"resolution": 0.05, "origin": [-1.0, 2.0, 0.0]}
    assert len(res["paths_m"]) == 4
    for ep in res["paths_m"]:
        xy = np.array(ep)
        assert xy.shape[1] == 2 and np.all((xy[:, 0] > -1.0) & (xy[:, 0] < 0.2) & (xy[:, 1] > 2.0) & (xy[:, 1] < 3.2))
    row = res["per_seed"][0]
    assert row["min_clearance_m"]["mean"] == pytest.approx(row["min_clearance"]["mean"] * 0.05)
    assert "in metres: 0.05 m per cell" in proc.stdout and "min_clearance_m" in proc.stdout
    proc = inproc("eval.py", "--controller", "follow", "--map", path, "--episodes", "4", "--max-steps", "40",
                  "--resolution", "0.1", "--min-clearance", "1.5", "--min-goal-dist", "3", "--out", str(tmp_path / "ev2"),
                  cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    res = json.load(open(tmp_path / "ev2" / "m-follow.json"))
    assert res["frame"]["resolution"] == 0.1 and "0.1 m per cell" in proc.stdout
    assert_clean_error(inproc("eval.py", "--controller", "follow", "--map", path, "--resolution", "0.07"),
                       "whole multiple of its 0.05 m cells")
    bad = write(tmp_path, room, occ=0.1, free=0.3)
    assert_clean_error(inproc("train.py", "--map", bad, "--out", str(tmp_path / "o")), "thresholds out of order")
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_turtlebot_trains_and_evaluates_on_a_ros_map_at_its_size(tmp_path):
    """A TurtleBot Waffle (radius 0.22 m, 0.26 m/s) on a 0.05 m map is 4.4 cells, 0.52 cells a step at 10 Hz:
    it trains and is evaluated there, with its clearance in metres and its episode times in seconds in the
    results; on the map resampled to 0.1 m cells it is 2.2 cells, where a baseline drives it."""
    from helpers import TINY, inproc

    from jaxnav.train import checkpoint
    room = np.full((64, 64), 254, np.uint8)
    room[28:36, 20:44] = 0  # a 0.4 m wall across the middle of a 3.2 m room
    path = write(tmp_path, room)
    flags = [f for f in TINY if f not in ("--map", "room16.png", "--min-goal-dist", "4")]
    run = tmp_path / "run"
    proc = inproc("train.py", *flags, "--map", path, "--robot-radius-m", "0.22", "--robot-max-speed-m", "0.26",
                  "--robot-control-period", "0.1", "--min-clearance", "5.1",
                  "--min-goal-dist", "6", "--total-steps", "320", "--warmup-steps", "16", "--eval-episodes", "4",
                  "--out", str(run), cwd=str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-2000:]
    stored = checkpoint.load(str(run)).config
    assert stored.robot_radius == pytest.approx(4.4) and stored.robot_max_speed == pytest.approx(0.52)
    for extra, resolution, cells, period in ((["--checkpoint", str(run)], 0.05, 4.4, 0.1),
                                             (["--controller", "follow", "--resolution", "0.1", "--robot-radius", "2.2",
                                               "--min-clearance", "2.9", "--min-goal-dist", "3",
                                               "--robot-control-period", "0.2"], 0.1, 2.2, 0.2)):
        out = tmp_path / f"ev-{resolution}"
        proc = inproc("eval.py", *extra, "--map", path, "--episodes", "8", "--max-steps", "40", "--out", str(out),
                      cwd=str(tmp_path))
        assert proc.returncode == 0, proc.stderr[-2000:]
        res = json.load(open(next(out.glob("*.json"))))
        assert res["frame"]["resolution"] == resolution and res["robot_radius"] == pytest.approx(cells)
        row = res["per_seed"][0]
        assert row["min_clearance_m"]["mean"] == pytest.approx(row["min_clearance"]["mean"] * resolution)
        assert row["min_clearance_m"]["n"] == row["min_clearance"]["n"]
        steps, secs = row["steps"], row["steps_s"]  # (over the episodes that reach the goal: None if none does)
        assert secs["n"] == steps["n"] and "steps_s" in proc.stdout
        assert secs["mean"] == (None if steps["mean"] is None else pytest.approx(steps["mean"] * period))
