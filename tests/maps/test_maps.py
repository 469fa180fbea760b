"""Map files: every image mode Pillow reads, the Moving AI format, and each documented error."""
import os

import numpy as np
import pytest
from helpers import ROOT
from PIL import Image

from jaxnav.maps.errors import MapError
from jaxnav.maps.files import read_blocked, resolve_map_path
from jaxnav.maps.grid import build_map, components, load_map, unique_cells
from jaxnav.maps.mapgen import MAPS

# a 16x16 reference: a blocked square in the middle and one blocked cell in a corner
REF = np.zeros((16, 16), dtype=bool)
REF[6:10, 6:10] = True
REF[0, 15] = True
LUM = np.where(REF, 0, 255).astype(np.uint8)


def write(tmp_path, name, img: Image.Image, **kw) -> str:
    path = os.path.join(tmp_path, name)
    img.save(path, **kw)
    return path


@pytest.mark.parametrize("mode", ["1", "L", "P", "RGB", "RGBA", "I;16", "BMP"])
def test_image_modes_read_the_same_grid(tmp_path, mode):
    base = Image.fromarray(LUM)
    if mode == "I;16":
        img, name = Image.fromarray(LUM.astype(np.uint16) * 257), "m.png"
    elif mode == "BMP":
        img, name = base.convert("RGB"), "m.bmp"
    else:
        img, name = base.convert(mode), "m.png"
    got = read_blocked(write(tmp_path, name, img))
    np.testing.assert_array_equal(got, REF)


def test_transparency_composites_onto_white(tmp_path):
    rgba = np.zeros((16, 16, 4), dtype=np.uint8)  # black everywhere ...
    rgba[..., 3] = np.where(REF, 255, 0)  # ... but opaque only on the blocked cells
    got = read_blocked(write(tmp_path, "t.png", Image.fromarray(rgba)))
    np.testing.assert_array_equal(got, REF)
    half = rgba.copy()
    half[..., 3] = 100  # 100/255 black over white: luminance 155 >= 128, traversable
    assert not read_blocked(write(tmp_path, "h.png", Image.fromarray(half))).any()


def test_sixteen_bit_threshold(tmp_path):
    arr = np.full((16, 16), 32767, dtype=np.uint16)  # 127.5 on the 8-bit scale: blocked
    arr[0, 0] = 33000
    got = read_blocked(write(tmp_path, "g.png", Image.fromarray(arr)))
    assert got[1, 1] and not got[0, 0]


def test_movingai_map(tmp_path):
    rows = ["".join("@" if b else "." for b in r) for r in REF]
    rows[3] = "G" + rows[3][1:-1] + "T"  # G passable, T (trees) untraversable
    path = os.path.join(tmp_path, "m.map")
    with open(path, "w") as f:
        f.write("type octile\nheight 16\nwidth 16\nmap\n" + "\n".join(rows) + "\n")
    got = read_blocked(path)
    want = REF.copy()
    want[3, 15] = True
    np.testing.assert_array_equal(got, want)


def test_no_episode_starts_on_its_goal():
    """With no distance asked, a start and its goal still lie in two cells; islands of one cell give none."""
    islands = np.ones((16, 16), bool)
    islands[2:14:3, 2:14:3] = False  # one-cell islands
    with pytest.raises(MapError, match="in two cells"):
        build_map(islands, min_clearance=0.0, min_goal_dist=0.0)
    islands[2, 3] = False  # one island of two cells
    pairs = build_map(islands, min_clearance=0.0, min_goal_dist=0.0).pairs
    assert len(pairs) and np.all(np.abs(pairs[:, :2] - pairs[:, 2:]).sum(1) > 0)


def test_cell_convention_and_components():
    # rows 0-1 free, row 2 a wall with one gap, rows 3-4 free; a diagonal contact does not connect
    blocked = np.array([
        [0, 0, 0, 1, 0],
        [0, 0, 0, 1, 0],
        [1, 1, 0, 1, 1],
        [0, 1, 0, 0, 0],
        [1, 0, 1, 0, 0],
    ], dtype=bool)
    lab = components(blocked)
    assert lab[0, 0] == lab[4, 4] != lab[0, 4]  # through the gap at (2, 2); (0, 4) is walled off
    assert lab[4, 1] != lab[3, 0]  # (3,0) and (4,1) touch only at a corner
    assert lab.max() == 3  # {main}, {(0,4), (1,4)}, {(3,0)}, {(4,1)}
    assert lab[2, 0] == -1


def err(tmp_path, name, data: bytes | None = None, img=None):
    path = os.path.join(tmp_path, name)
    if img is not None:
        img.save(path)
    elif data is not None:
        with open(path, "wb") as f:
            f.write(data)
    with pytest.raises(MapError) as e:
        load_map(path)
    assert path in str(e.value)
    return str(e.value)


def test_unique_cells_is_numpy_unique_of_rows():
    """The fast distinct-cells helper gives np.unique(axis=0)'s rows in its order and dtype: on random
    cells with repeats, on a real map's start/goal table, and on none."""
    rng = np.random.default_rng(0)
    m = load_map(resolve_map_path("train.png"))
    for cells in (rng.integers(0, 40, (5000, 2)).astype(np.int32), m.pairs[:, 2:], m.pairs[:, :2],
                  np.array([[3, 0]], np.int32), np.zeros((0, 2), np.int32)):
        want = np.unique(cells, axis=0).reshape(-1, 2)
        got = unique_cells(cells)
        assert got.dtype == cells.dtype
        np.testing.assert_array_equal(got, want)


def test_errors_name_file_and_reason(tmp_path):
    assert "not found" in err(tmp_path, "missing.png")
    os.mkdir(os.path.join(tmp_path, "d.png"))
    assert "directory" in err(tmp_path, "d.png")
    assert "empty" in err(tmp_path, "empty.png", b"")
    assert "not an image" in err(tmp_path, "text.png", b"hello, I am text\n" * 10)
    whole = os.path.join(tmp_path, "whole.png")
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64), dtype=np.uint8)).save(whole)
    data = open(whole, "rb").read()
    assert "truncated" in err(tmp_path, "trunc.png", data[: len(data) // 2])
    assert "smaller than the 11x11 patch" in err(tmp_path, "one.png", img=Image.new("L", (1, 1), 255))
    assert "smaller than the 11x11 patch" in err(tmp_path, "ten.png", img=Image.new("L", (40, 10), 255))
    assert "no free cell" in err(tmp_path, "black.png", img=Image.new("L", (20, 20), 0))
    assert "over the limit of 16,777,216" in err(tmp_path, "huge.png", img=Image.new("L", (4100, 4100), 255))
    assert "type hexagonal is not supported" in err(tmp_path, "hex.map", b"type hexagonal\nheight 12\nwidth 12\nmap\n"
                                                      + b"." * 12 * 12)
    narrow = np.zeros((20, 20), dtype=np.uint8)
    narrow[8:12, :] = 255  # a corridor 4 wide: clearance at most 2
    assert "clearance" in err(tmp_path, "narrow.png", img=Image.fromarray(narrow))
    rooms = np.zeros((30, 30), dtype=np.uint8)
    for i in range(3):  # 7x7 rooms: clearance 3 only at their centre, so no far-enough pair
        for j in range(3):
            rooms[1 + 10 * i: 8 + 10 * i, 1 + 10 * j: 8 + 10 * j] = 255
    assert "no valid start/goal pair" in err(tmp_path, "rooms.png", img=Image.fromarray(rooms))


def test_committed_maps_match_generator():
    root = os.path.join(ROOT, "maps")
    for name, fn in MAPS.items():
        np.testing.assert_array_equal(read_blocked(os.path.join(root, name)), fn(), err_msg=name)


def test_paper_role_maps_have_their_shape():
    tr, sh, co, mz = (MAPS[n]() for n in ("train.png", "shapes.png", "corridor.png", "maze2.png"))
    assert tr.shape == (75, 75) and 0.08 <= tr.mean() <= 0.12
    assert sh.shape == (100, 100) and sh.mean() < 0.2
    assert co.shape == (75, 75) and 0.55 <= co.mean() <= 0.65
    assert components(co).max() == 0  # one corridor
    assert components(mz).max() == 0  # a perfect maze is connected
    build_map(mz)  # corridors wide enough for the default clearance


def test_the_generator_command_writes_only_where_told(tmp_path, capsys, monkeypatch):
    from jaxnav.maps import mapgen
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        mapgen.cli(["--help"])
    assert e.value.code == 0 and os.listdir(tmp_path) == []  # help, not a folder named --help
    (tmp_path / "taken").write_text("kept")
    assert mapgen.cli(["taken"]) == 2 and "taken: exists and is not a folder" in capsys.readouterr().err
    assert (tmp_path / "taken").read_text() == "kept"


def test_load_map_finds_the_bundled_maps_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # not the checkout: the name is looked up among the package's maps
    assert load_map("maze2.png").blocked.shape == (74, 74) and load_map("heldout/maze.png").name == "heldout/maze.png"
