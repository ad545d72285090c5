"""planner.grid: loading, transforms, clearance, inflation, coarsening, bad maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from planner import ConfigError, Grid, load_map
from planner.grid import save_ros_map


def write_ros(tmp_path, pixels, image="m.pgm", fmt=None, **meta):
    Image.fromarray(np.asarray(pixels, dtype=np.uint8), mode="L").save(tmp_path / image, format=fmt)
    keys = {"image": meta.pop("yaml_image", image), "resolution": 0.5, "origin": [-2.0, 3.0, 0.0], "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}
    keys.update(meta)
    lines = [f"{k}: {v}" for k, v in keys.items() if v is not None]
    (tmp_path / "m.yaml").write_text("\n".join(lines) + "\n")
    return tmp_path / "m.yaml"


# --- transforms ----------------------------------------------------------------------------------
def test_world_cell_on_non_square_offset_map():
    g = Grid.from_array(np.zeros((5, 8), bool), resolution=0.5, origin=(-2.0, 3.0))
    # lower-left cell is (col 0, row 4): its centre is half a cell from the origin
    assert g.cell_to_world(0, 4) == pytest.approx((-1.75, 3.25))
    assert g.cell_to_world(7, 0) == pytest.approx((-2.0 + 7.5 * 0.5, 3.0 + 4.5 * 0.5))
    assert g.world_to_cell(-1.99, 3.01) == (0, 4)
    assert g.world_to_cell(1.99, 5.49) == (7, 0)
    assert g.world_to_cell(-2.01, 3.0) == (-1, 4)  # outside, to the left
    assert not g.in_bounds(*g.world_to_cell(0.0, 5.6))  # above the top row
    cols, rows = np.meshgrid(np.arange(8), np.arange(5))
    x, y = g.cell_to_world(cols, rows)
    c2, r2 = g.world_to_cell(x, y)
    assert np.array_equal(c2, cols) and np.array_equal(r2, rows)


def test_world_cell_with_rotated_origin():
    g = Grid.from_array(np.zeros((3, 4), bool), resolution=1.0, origin=(10.0, 0.0, math.pi / 2))
    # rotated a quarter turn: the map's x axis points along world +y
    assert g.cell_to_world(0, 2) == pytest.approx((10.0 - 0.5, 0.5))
    for col in range(4):
        for row in range(3):
            assert g.world_to_cell(*g.cell_to_world(col, row)) == (col, row)


# --- ROS maps ------------------------------------------------------------------------------------
def test_ros_trinary_thresholds_and_unknown(tmp_path):
    pixels = [[254, 0, 205], [255, 100, 250]]  # free, occupied, unknown / free, occupied (p=0.61? no), free
    path = write_ros(tmp_path, pixels)
    g = load_map(path)
    # p = (255 - v) / 255: 100 -> 0.608 (between thresholds -> unknown -> blocked)
    assert g.occ.tolist() == [[False, True, True], [False, True, False]]
    assert g.resolution == 0.5 and g.origin == (-2.0, 3.0, 0.0)
    free_unknown = load_map(path, unknown="free")
    assert free_unknown.occ.tolist() == [[False, True, False], [False, False, False]]


def test_ros_negate_ascii_pgm_and_png(tmp_path):
    (tmp_path / "a.pgm").write_text("P2\n3 2\n255\n0 255 0\n255 255 0\n")
    (tmp_path / "m.yaml").write_text("image: a.pgm\nresolution: 1\norigin: [0, 0, 0]\nnegate: 1\n")
    g = load_map(tmp_path / "m.yaml")
    # negate: p = v / 255, so white is occupied
    assert g.occ.tolist() == [[False, True, False], [True, True, False]]
    png = write_ros(tmp_path, [[0, 254], [254, 254]], image="m.png")
    assert load_map(png).occ.tolist() == [[True, False], [False, False]]


def test_save_and_load_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    g = Grid.from_array(rng.random((7, 11)) < 0.3, resolution=0.05, origin=(1.5, -2.0, 0.0))
    back = load_map(save_ros_map(g, tmp_path / "x.yaml"))
    assert np.array_equal(back.occ, g.occ) and back.resolution == 0.05 and back.origin == (1.5, -2.0, 0.0)
    assert back.digest == g.digest
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize(
    "meta, words",
    [
        ({"resolution": 0}, ["resolution", "> 0"]),
        ({"resolution": "abc"}, ["resolution", "number"]),
        ({"occupied_thresh": 1.5}, ["occupied_thresh", "[0, 1]"]),
        ({"free_thresh": 0.9}, ["free_thresh", "below"]),
        ({"origin": "[1, 2, 3, 4]"}, ["origin"]),
        ({"yaml_image": "missing.pgm"}, ["missing.pgm", "not found"]),
        ({"colour": 3}, ["unknown key", "colour"]),
        ({"mode": "fancy"}, ["mode"]),
    ],
)
def test_bad_ros_maps_name_file_and_problem(tmp_path, meta, words):
    path = write_ros(tmp_path, [[254, 0]], **meta)
    with pytest.raises(ConfigError) as err:
        load_map(path)
    msg = str(err.value)
    assert str(path) in msg
    for w in words:
        assert w in msg


def test_unreadable_image_and_missing_file(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"not an image at all")
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(ConfigError, match="cannot read image"):
        load_map(tmp_path / "m.yaml")
    with pytest.raises(ConfigError, match="map file not found"):
        load_map(tmp_path / "nope.yaml")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(ConfigError, match="unsupported map type"):
        load_map(tmp_path / "x.txt")


# --- MovingAI maps -------------------------------------------------------------------------------
def test_movingai_crlf_map(movingai):
    g = load_map(movingai / "Berlin_0_256.map")
    assert (g.cols, g.rows) == (256, 256)
    text = (movingai / "Berlin_0_256.map").read_bytes()
    assert b"\r\n" in text
    assert int(g.occ.sum()) == text.split(b"map\r\n", 1)[1].count(b"@")


@pytest.mark.parametrize(
    "body, words",
    [
        ("type octile\nheight 2\nwidth 3\nmap\n...\n..\n", ["row 1", "width 3"]),
        ("type octile\nheight 3\nwidth 2\nmap\n..\n..\n", ["height 3", "2 rows"]),
        ("type octile\nheigth 2\nwidth 2\nmap\n..\n..\n", ["bad MovingAI header"]),
        ("type octile\nheight 1\nwidth 2\nmap\n.x\n", ["unknown terrain", "x"]),
        ("type octile\nheight 1\nwidth 2\n", ["no 'map' line"]),
    ],
)
def test_bad_movingai_maps(tmp_path, body, words):
    path = tmp_path / "bad.map"
    path.write_text(body)
    with pytest.raises(ConfigError) as err:
        load_map(path)
    assert str(path) in str(err.value)
    for w in words:
        assert w in str(err.value)


# --- clearance, inflation, coarsening ------------------------------------------------------------
def brute_clearance(occ, res):
    """Distance from each free centre to the nearest blocked centre (map edge counts), minus the
    half diagonal, in metres: the definition, computed the slow way."""
    rows, cols = occ.shape
    padded = np.pad(occ, 1, constant_values=True)
    br, bc = np.nonzero(padded)
    out = np.zeros(occ.shape)
    for r in range(rows):
        for c in range(cols):
            if not occ[r, c]:
                d = np.sqrt((br - (r + 1)) ** 2 + (bc - (c + 1)) ** 2).min()
                out[r, c] = max(d - math.sqrt(0.5), 0.0) * res
    return out


def test_clearance_matches_brute_force():
    rng = np.random.default_rng(7)
    occ = rng.random((13, 17)) < 0.08
    g = Grid.from_array(occ, resolution=0.1)
    assert np.allclose(g.clearance_m, brute_clearance(occ, 0.1))


@pytest.mark.parametrize("shape, density", [((13, 17), 0.08), ((120, 90), 0.02), ((200, 7), 0.4), ((64, 64), 0.0)])
def test_the_distance_transform_is_scipys_bit_for_bit(shape, density, demo_map):
    """The parallel EDT behind the clearance gives scipy's exact distances to the last bit (so
    inflation, and every plan, is what it was), on random grids, an empty one and the demo map."""
    from scipy import ndimage

    from planner.grid import _squared_edt

    occ = np.random.default_rng(3).random(shape) < density
    for grid in (Grid.from_array(occ, resolution=0.05), load_map(demo_map)):
        free = np.pad(~grid.occ, 1, constant_values=False)
        edt = ndimage.distance_transform_edt(free)
        assert np.array_equal(np.sqrt(_squared_edt(~free)), edt)
        scipys = np.maximum(edt[1:-1, 1:-1] - math.sqrt(0.5), 0.0) * grid.resolution
        scipys[grid.occ] = 0.0
        assert np.array_equal(grid.clearance_m, scipys)


def test_inflate_blocks_exactly_cells_within_radius():
    occ = np.zeros((31, 31), bool)
    occ[15, 15] = True
    g = Grid.from_array(occ, resolution=0.1)
    inflated = g.inflate(0.3)
    expected = brute_clearance(occ, 0.1) < 0.3
    expected[15, 15] = True
    assert np.array_equal(inflated.occ, expected)
    assert g.inflate(0.0) is g
    # the original is untouched and immutable
    assert g.occ.sum() == 1
    with pytest.raises(ValueError):
        g.occ[0, 0] = True
    with pytest.raises(ConfigError, match="radius"):
        g.inflate(-1.0)


def test_coarsen_is_conservative():
    rng = np.random.default_rng(11)
    occ = rng.random((23, 37)) < 0.05
    g = Grid.from_array(occ, resolution=0.05, origin=(1.0, 2.0))
    c = g.coarsen(0.2)
    k = 4
    assert c.resolution == pytest.approx(0.2) and c.origin == g.origin
    assert c.occ.shape == (math.ceil(23 / k), math.ceil(37 / k))
    # every fine cell centre lies in a coarse cell; if that coarse cell is free the fine cell is free
    rows, cols = np.nonzero(~occ | occ)
    x, y = g.cell_to_world(cols, rows)
    cc, cr = c.world_to_cell(x, y)
    assert np.all(~c.occ[cr, cc] <= ~occ[rows, cols])
    # and a coarse cell with no blocked fine cell under it stays free
    for r in range(c.rows):
        for col in range(c.cols):
            under = (cr == r) & (cc == col)
            full = under.sum() == k * k
            if full and not occ[rows[under], cols[under]].any():
                assert not c.occ[r, col]
    with pytest.raises(ConfigError, match="integer multiple"):
        g.coarsen(0.12)
