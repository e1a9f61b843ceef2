"""Map loaders: MovingAI .map/.scen, map_server YAML + PGM/PNG, .npy, dispatch, save."""

import math
import os

import numpy as np
import pytest
from bounded_call import call_within

from illm_planner.core.errors import MapError
from illm_planner.core.grid import Grid
from illm_planner.core.maps import (
    MAX_MAP_CELLS,
    Scenario,
    check_scenarios,
    load_map,
    load_map_server_yaml,
    load_movingai_map,
    load_npy,
    load_scenarios,
    read_pgm,
    save_map_server_yaml,
)

# -- MovingAI .map ------------------------------------------------------------

def write_map(path, rows, height=None, width=None, header=None):
    h = len(rows) if height is None else height
    w = len(rows[0]) if width is None else width
    head = header if header is not None else f"type octile\nheight {h}\nwidth {w}\nmap\n"
    path.write_text(head + "".join(r + "\n" for r in rows))
    return path


def test_movingai_every_terrain_char_and_row_order(tmp_path):
    rows = [".GS@",
            "OTW.",
            "...."]
    g = load_movingai_map(write_map(tmp_path / "t.map", rows))
    assert isinstance(g, Grid)
    assert (g.width, g.height) == (4, 3)
    # Row order kept: grid row y is text line y, so (x, y) from the file is a cell.
    expected = np.array([[0, 0, 0, 100],
                         [100, 100, 100, 0],
                         [0, 0, 0, 0]], dtype=np.int8)
    np.testing.assert_array_equal(g.values, expected)
    assert g.blocked[0, 3] and not g.blocked[2, 0]
    assert g.is_free(1, 0) and not g.is_free(0, 1)


def test_movingai_crlf_and_grid_kwargs(tmp_path):
    p = tmp_path / "crlf.map"
    p.write_bytes(b"type octile\r\nheight 2\r\nwidth 3\r\nmap\r\n.@.\r\n...\r\n")
    g = load_map(p, inflation_radius=1)
    assert g.inflation_radius == 1
    assert g.values[0, 1] == 100
    assert g.blocked[1, 1] and g.blocked[0, 0]  # inflated by one cell


@pytest.mark.parametrize("rows,problem", [
    ([".x.", "..."], "line 5, column 2"),
    (["...", "..", "..."], "line 6"),
])
def test_movingai_bad_chars_and_width(tmp_path, rows, problem):
    p = write_map(tmp_path / "bad.map", rows, height=len(rows), width=3)
    with pytest.raises(MapError) as ei:
        load_movingai_map(p)
    msg = str(ei.value)
    assert str(p) in msg and problem in msg


def test_movingai_truncated(tmp_path):
    p = write_map(tmp_path / "short.map", ["...", "..."], height=3, width=3)
    with pytest.raises(MapError, match=r"height 3 but the map has 2 row"):
        load_movingai_map(p)


@pytest.mark.parametrize("header,problem", [
    ("type octile\nheight 2\nwidth 2\n", "line 4: expected a header line .* or 'map', got '..'"),
    ("type octile\nwidth 2\nmap\n", "no 'height'"),
    ("type octile\nheight two\nwidth 2\nmap\n", "line 2: 'height' needs an integer"),
    ("type hex\nheight 2\nwidth 2\nmap\n", "type 'hex' is not supported"),
    ("", "line 1: expected a header line"),
])
def test_movingai_header_errors(tmp_path, header, problem):
    p = write_map(tmp_path / "h.map", ["..", ".."], header=header)
    with pytest.raises(MapError, match=problem) as ei:
        load_movingai_map(p)
    assert str(p) in str(ei.value)


def test_movingai_header_only(tmp_path):
    p = tmp_path / "h.map"
    p.write_text("type octile\nheight 2\nwidth 2\n")
    with pytest.raises(MapError, match="no 'map' line") as ei:
        load_movingai_map(p)
    assert str(p) in str(ei.value)


def test_missing_files_are_map_errors(tmp_path):
    for fn in (load_movingai_map, load_scenarios, load_map_server_yaml, load_npy, load_map):
        missing = tmp_path / "nope.map"
        if fn is load_map_server_yaml:
            missing = tmp_path / "nope.yaml"
        if fn is load_npy:
            missing = tmp_path / "nope.npy"
        with pytest.raises(MapError, match="does not exist") as ei:
            fn(missing)
        assert str(missing) in str(ei.value)


# -- MovingAI .scen -----------------------------------------------------------

def test_scenarios_parse(tmp_path):
    p = tmp_path / "t.scen"
    p.write_text("version 1.0\n"
                 "0\tt.map\t4\t3\t0\t0\t3\t2\t3.82842712\n"
                 "\n"
                 "1\tmy map.map\t4\t3\t1\t2\t2\t0\t2.41421356\n")
    sc = load_scenarios(p)
    assert sc == [Scenario(0, "t.map", 4, 3, (0, 0), (3, 2), 3.82842712),
                  Scenario(1, "my map.map", 4, 3, (1, 2), (2, 0), 2.41421356)]
    with pytest.raises(AttributeError):
        sc[0].bucket = 5  # frozen


@pytest.mark.parametrize("text,problem", [
    ("0\tt.map\t4\t3\t0\t0\t3\t2\t1.0\n", "line 1: expected 'version 1'"),
    ("version 2\n", "line 1: expected 'version 1'"),
    ("version 1\n0\tt.map\t4\t3\t0\t0\t3\n", "line 2: expected 9 fields"),
    ("version 1\n0\tt.map\t4\t3\t0\t0\t3\t2\t1\nx\tt.map\t4\t3\t0\t0\t3\t2\t1\n",
     "line 3: bucket must be an integer"),
    ("version 1\n0\tt.map\t4\t3\t0\t0\t3\t2\tlong\n", "line 2: optimal length must be a number"),
    ("version 1\n0\tt.map\t4\t3\t0\t0\t4\t2\t1\n", r"line 2: goal \(4, 2\) lies outside"),
])
def test_scenarios_bad_lines(tmp_path, text, problem):
    p = tmp_path / "bad.scen"
    p.write_text(text)
    with pytest.raises(MapError, match=problem) as ei:
        load_scenarios(p)
    assert str(p) in str(ei.value)


# -- map_server YAML + images ------------------------------------------------

def write_pgm(path, pixels, plain=False, maxval=255):
    pixels = np.asarray(pixels)
    h, w = pixels.shape
    if plain:
        body = "\n".join(" ".join(str(int(v)) for v in row) for row in pixels)
        path.write_text(f"P2\n# plain\n{w} {h}\n{maxval}\n{body}\n")
    else:
        path.write_bytes(b"P5\n# binary\n%d %d\n%d\n" % (w, h, maxval)
                         + pixels.astype(np.uint8).tobytes())
    return path


def write_yaml(path, image, **over):
    meta = {"image": image, "resolution": 0.05, "origin": "[0.0, 0.0, 0.0]", "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196}
    meta.update(over)
    path.write_text("".join(f"{k}: {v}\n" for k, v in meta.items() if v is not None))
    return path


# Image rows top first; 0 black (occupied), 254 white (free), 205 grey (unknown).
ASYM = np.array([[0, 254, 254],
                 [254, 205, 254]], dtype=np.uint8)


@pytest.mark.parametrize("plain", [False, True])
def test_yaml_trinary_pgm_flips_rows(tmp_path, plain):
    write_pgm(tmp_path / "m.pgm", ASYM, plain=plain)
    g = load_map_server_yaml(write_yaml(tmp_path / "m.yaml", "m.pgm"))
    # Bottom image row is grid row 0.
    np.testing.assert_array_equal(g.values, [[0, -1, 0], [100, 0, 0]])
    assert g.frame.resolution == 0.05 and g.frame.frame_id == "map"


def test_yaml_negate_origin_yaw(tmp_path):
    write_pgm(tmp_path / "m.pgm", ASYM)
    p = write_yaml(tmp_path / "m.yaml", "m.pgm", negate=1, origin="[1.5, -2.0, 0.5]",
                   resolution=0.1)
    g = load_map(p)
    # Negated: shade itself is the occupancy, so black = free, white = occupied;
    # 205 -> p = 0.804 > 0.65 -> occupied.
    np.testing.assert_array_equal(g.values, [[100, 100, 100], [0, 100, 100]])
    f = g.frame
    assert (f.resolution, f.origin_x, f.origin_y, f.origin_yaw) == (0.1, 1.5, -2.0, 0.5)
    # Cell (0, 0) centre, rotated by the yaw about the origin.
    wx, wy = g.cell_to_world(0, 0)
    assert wx == pytest.approx(1.5 + 0.05 * math.cos(0.5) - 0.05 * math.sin(0.5))
    assert wy == pytest.approx(-2.0 + 0.05 * math.sin(0.5) + 0.05 * math.cos(0.5))


def test_yaml_negate_as_bool(tmp_path):
    write_pgm(tmp_path / "m.pgm", ASYM)
    g = load_map_server_yaml(write_yaml(tmp_path / "m.yaml", "m.pgm", negate="true"))
    assert g.values[1, 0] == 0  # black pixel is free when negated


def test_yaml_scale_mode(tmp_path):
    # p = (255 - v) / 255 with free 0.2, occ 0.8: v=255 -> p=0 -> 0; v=0 -> 100;
    # v=128 -> p=0.498 -> rint((0.498-0.2)/0.6*100) = 50; v=51 -> p=0.8 -> not > 0.8 -> 100.
    img = np.array([[255, 0, 128, 51]], dtype=np.uint8)
    write_pgm(tmp_path / "s.pgm", img)
    p = write_yaml(tmp_path / "s.yaml", "s.pgm", mode="scale", free_thresh=0.2, occupied_thresh=0.8)
    g = load_map_server_yaml(p)
    np.testing.assert_array_equal(g.values, [[0, 100, 50, 100]])
    # Trinary on the same image: the in-between pixels are unknown.
    p = write_yaml(tmp_path / "t.yaml", "s.pgm", free_thresh=0.2, occupied_thresh=0.8)
    np.testing.assert_array_equal(load_map_server_yaml(p).values, [[0, 100, -1, -1]])


def test_yaml_raw_mode(tmp_path):
    img = np.array([[0, 42, 100, 101, 255]], dtype=np.uint8)
    write_pgm(tmp_path / "r.pgm", img)
    p = write_yaml(tmp_path / "r.yaml", "r.pgm", mode="raw", negate=1)
    # Raw: the grey level is the value, negate ignored, > 100 is unknown.
    np.testing.assert_array_equal(load_map_server_yaml(p).values, [[0, 42, 100, -1, -1]])


def test_yaml_png_with_alpha(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    # RGBA, 1 row: opaque white, opaque black, transparent white.
    rgba = np.array([[[255, 255, 255, 255], [0, 0, 0, 255], [255, 255, 255, 0]]], dtype=np.uint8)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    scale = load_map_server_yaml(write_yaml(tmp_path / "a.yaml", "a.png", mode="scale"))
    np.testing.assert_array_equal(scale.values, [[0, 100, -1]])
    # Trinary averages alpha in as a 4th channel: (255*3 + 0)/4 -> p = 0.25 -> unknown.
    tri = load_map_server_yaml(write_yaml(tmp_path / "b.yaml", "a.png"))
    np.testing.assert_array_equal(tri.values, [[0, 100, -1]])
    # Greyscale PNG, two rows: the flip applies to PNGs too.
    Image.fromarray(ASYM, "L").save(tmp_path / "g.png")
    g = load_map_server_yaml(write_yaml(tmp_path / "g.yaml", "g.png"))
    np.testing.assert_array_equal(g.values, [[0, -1, 0], [100, 0, 0]])


def test_yaml_png_without_pillow(tmp_path, monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_pil(name, *a, **k):
        if name == "PIL" or name.startswith("PIL."):
            raise ImportError("no PIL here")
        return real_import(name, *a, **k)

    (tmp_path / "a.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 16)
    p = write_yaml(tmp_path / "a.yaml", "a.png")
    monkeypatch.setattr(builtins, "__import__", no_pil)
    with pytest.raises(MapError, match="needs Pillow") as ei:
        load_map_server_yaml(p)
    assert "a.png" in str(ei.value)


def test_yaml_image_absolute_path(tmp_path):
    sub = tmp_path / "imgs"
    sub.mkdir()
    write_pgm(sub / "m.pgm", ASYM)
    g = load_map_server_yaml(write_yaml(tmp_path / "m.yaml", str(sub / "m.pgm")))
    assert g.shape == (2, 3)


@pytest.mark.parametrize("over,problem", [
    ({"image": "missing.pgm"}, "missing.pgm' does not exist"),
    ({"resolution": None}, "'resolution' is missing"),
    ({"resolution": -1}, "'resolution' must be > 0"),
    ({"origin": "[1, 2]"}, r"'origin' must be a list \[x, y, yaw\]"),
    ({"origin": "[a, 2, 0]"}, "'origin' entries must be numbers"),
    ({"mode": "fancy"}, "'mode' must be one of"),
    ({"occupied_thresh": 1.5}, "'occupied_thresh' must lie in 0..1"),
    ({"free_thresh": 0.9}, "free_thresh 0.9 is above occupied_thresh"),
    ({"negate": 2}, "'negate' must be 0 or 1"),
    ({"image": "''"}, "'image' must name"),
])
def test_yaml_errors(tmp_path, over, problem):
    write_pgm(tmp_path / "m.pgm", ASYM)
    over = dict(over)
    p = write_yaml(tmp_path / "m.yaml", over.pop("image", "m.pgm"), **over)
    with pytest.raises(MapError, match=problem) as ei:
        load_map_server_yaml(p)
    assert str(p) in str(ei.value)


def test_yaml_not_yaml(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("image: [unclosed\n")
    with pytest.raises(MapError, match="invalid YAML"):
        load_map_server_yaml(p)


@pytest.mark.parametrize("content,problem", [
    (b"P5\n3 2\n255\n\x00\x00", "raster is truncated"),
    (b"P2\n3 2\n255\n0 0 0 0\n", "has 4 of 6 samples"),
    (b"P2\n2 1\n100\n0 200\n", "exceeds maxval 100"),
    (b"P5\n3", "header is truncated"),
])
def test_pgm_errors(tmp_path, content, problem):
    (tmp_path / "m.pgm").write_bytes(content)
    p = write_yaml(tmp_path / "m.yaml", "m.pgm")
    with pytest.raises(MapError, match=problem):
        load_map_server_yaml(p)


def test_non_pgm_image_goes_to_pillow(tmp_path):
    pytest.importorskip("PIL")
    # A colour PPM is no PGM: Pillow reads it and the colour channels are averaged.
    (tmp_path / "c.ppm").write_bytes(b"P6\n2 1\n255\n" + bytes([0, 0, 0, 255, 255, 255]))
    g = load_map_server_yaml(write_yaml(tmp_path / "c.yaml", "c.ppm"))
    assert g.values.tolist() == [[100, 0]]
    (tmp_path / "junk.png").write_bytes(b"this is not an image")
    with pytest.raises(MapError, match="cannot read image .*junk.png"):
        load_map_server_yaml(write_yaml(tmp_path / "j.yaml", "junk.png"))
    with pytest.raises(MapError, match="not a greyscale PGM"):
        read_pgm(tmp_path / "c.ppm")


def test_read_pgm_low_maxval(tmp_path):
    p = tmp_path / "m.pgm"
    p.write_text("P2\n2 1\n15\n0 15\n")
    pixels, maxval = read_pgm(p)
    assert maxval == 15 and pixels.tolist() == [[0, 15]]
    g = load_map_server_yaml(write_yaml(tmp_path / "m.yaml", "m.pgm"))
    assert g.values.tolist() == [[100, 0]]  # shade scales by maxval


def test_save_round_trip(tmp_path):
    from illm_planner.core.grid import Frame
    vals = np.array([[0, 100, -1, 0],
                     [30, 70, 0, 100],
                     [0, 0, 0, 0]], dtype=np.int8)
    g = Grid(vals, frame=Frame(0.25, -3.0, 4.5, 1.25, "map"))
    img = save_map_server_yaml(g, tmp_path / "saved.yaml")
    assert img == tmp_path / "saved.pgm"
    back = load_map(tmp_path / "saved.yaml")
    # 30 is below the grid's threshold (65) -> free; 70 above -> occupied.
    expected = np.array([[0, 100, -1, 0], [0, 100, 0, 100], [0, 0, 0, 0]])
    np.testing.assert_array_equal(back.values, expected)
    np.testing.assert_array_equal(back.blocked, g.blocked)
    assert back.frame == g.frame
    # The image on disk is stored top row first: its first row is grid row 2.
    pixels, _ = read_pgm(img)
    assert pixels[0].tolist() == [254, 254, 254, 254]


def test_save_missing_directory(tmp_path):
    g = Grid(np.zeros((2, 2), dtype=np.int8))
    with pytest.raises(MapError, match="does not exist"):
        save_map_server_yaml(g, tmp_path / "no" / "dir.yaml")


# -- npy and dispatch ----------------------------------------------------------

def test_npy_int8_and_bool(tmp_path):
    vals = np.array([[-1, 0], [50, 100]], dtype=np.int8)
    np.save(tmp_path / "a.npy", vals)
    g = load_map(tmp_path / "a.npy", allow_unknown=True, occupied_threshold=50)
    np.testing.assert_array_equal(g.values, vals)
    assert g.blocked.tolist() == [[False, False], [True, True]]
    np.save(tmp_path / "b.npy", np.array([[True, False]]))
    assert load_npy(tmp_path / "b.npy").values.tolist() == [[100, 0]]


@pytest.mark.parametrize("arr,problem", [
    (np.array([[0, 101]], dtype=np.int16), r"values must lie in -1..100, got 0..101"),
    (np.zeros((2, 2), dtype=np.float32), "dtype float32 not supported"),
    (np.zeros(3, dtype=np.int8), "must be a non-empty 2-D array"),
    (np.array([[{"a": 1}]], dtype=object), "cannot be read without pickle"),
])
def test_npy_errors(tmp_path, arr, problem):
    p = tmp_path / "bad.npy"
    np.save(p, arr, allow_pickle=True)
    with pytest.raises(MapError, match=problem) as ei:
        load_npy(p)
    assert str(p) in str(ei.value)


def test_unknown_extension_and_kwargs(tmp_path):
    p = tmp_path / "m.png"
    p.write_bytes(b"")
    with pytest.raises(MapError, match=r"unknown extension '.png'") as ei:
        load_map(p)
    assert str(p) in str(ei.value)
    with pytest.raises(TypeError, match="unexpected map loader argument"):
        load_map(tmp_path / "x.map", inflation=2)


# -- the shared benchmarks -----------------------------------------------------

def test_movingai_benchmark_maze(movingai_dir):
    g = load_map(movingai_dir / "maze" / "maze-128-128-10.map")
    assert (g.width, g.height) == (128, 128)
    sc = load_scenarios(movingai_dir / "maze" / "maze-128-128-10-random-1.scen")
    assert len(sc) > 0
    assert all(s.map_name == "maze-128-128-10.map" and (s.width, s.height) == (128, 128) for s in sc)
    # Row order: every scenario's start and goal are free cells as (x, y).
    assert all(g.is_free(*s.start) and g.is_free(*s.goal) for s in sc)


# -- unbounded reads (issue 12, item 7) -----------------------------------------------



@pytest.mark.parametrize("device", ["/dev/zero", "/dev/full"])
def test_yaml_image_that_is_a_device_is_refused(tmp_path, device):
    if not os.path.exists(device):
        pytest.skip(f"{device} does not exist here")
    p = write_yaml(tmp_path / "m.yaml", device)
    with pytest.raises(MapError, match="not a regular file .a character device"):
        call_within(lambda: load_map_server_yaml(p))


@pytest.mark.parametrize("name", ["m.pgm", "m.yaml", "m.map", "m.npy", "m.scen"])
def test_a_fifo_is_refused_without_blocking(tmp_path, name):
    fifo = tmp_path / name
    os.mkfifo(fifo)
    if name == "m.pgm":
        target = write_yaml(tmp_path / "x.yaml", "m.pgm")
    else:
        target = fifo
    loader = load_scenarios if name.endswith(".scen") else load_map
    with pytest.raises(MapError, match="not a regular file .a FIFO"):
        call_within(lambda: loader(target))


def _npy_header(path, shape, descr="|i1", data=b""):
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": descr, "fortran_order": False, "shape": shape})
        f.write(data)
    return path


def test_npy_header_claiming_a_huge_shape_is_refused_before_allocating(tmp_path):
    p = _npy_header(tmp_path / "huge.npy", (10 ** 10, 10 ** 10), data=b"\0" * 100)
    with pytest.raises(MapError, match="more than the .* a map may have"):
        load_npy(p)


def test_npy_header_larger_than_its_data_is_truncated(tmp_path):
    p = _npy_header(tmp_path / "t.npy", (1000, 1000), data=b"\0" * 100)
    with pytest.raises(MapError, match="truncated"):
        load_npy(p)


def test_npy_malformed_header(tmp_path):
    p = tmp_path / "bad.npy"
    p.write_bytes(np.lib.format.MAGIC_PREFIX + b"\x01\x00\x10\x00{'descr': nonsense}\n")
    with pytest.raises(MapError, match="malformed .npy header"):
        load_npy(p)


@pytest.mark.parametrize("content", [b"PK\x03\x04not really a zip", None], ids=["broken-zip", "npz"])
def test_zip_named_npy_is_a_map_error(tmp_path, content):
    p = tmp_path / "z.npy"
    if content is None:
        np.savez(tmp_path / "real.npz", a=np.zeros((3, 3), np.int8))
        os.rename(tmp_path / "real.npz", p)
    else:
        p.write_bytes(content)
    with pytest.raises(MapError, match="zip archive"):
        load_npy(p)


def test_map_header_claiming_too_many_cells_is_refused(tmp_path):
    p = tmp_path / "big.map"
    p.write_text("type octile\nheight 100000\nwidth 100000\nmap\n....\n")
    with pytest.raises(MapError, match="more than the .* a map may have"):
        load_movingai_map(p)


def test_pgm_header_claiming_too_many_cells_is_refused(tmp_path):
    (tmp_path / "m.pgm").write_bytes(b"P5\n100000 100000\n255\n\x00\x00")
    with pytest.raises(MapError, match="more than the .* a map may have"):
        load_map_server_yaml(write_yaml(tmp_path / "m.yaml", "m.pgm"))
    assert MAX_MAP_CELLS < 100000 * 100000


# -- smaller map issues (issue 12, item 11) --------------------------------------------

@pytest.mark.parametrize("spelling, value", [("5e-2", 0.05), ("5E-2", 0.05), ("1e0", 1.0), ("'0.1'", 0.1)])
def test_yaml_resolution_in_exponent_form_is_read_like_nav2(tmp_path, spelling, value):
    write_pgm(tmp_path / "m.pgm", ASYM)
    g = load_map_server_yaml(write_yaml(tmp_path / "m.yaml", "m.pgm", resolution=spelling,
                                        origin="[-1e1, 2.5e0, 0]", free_thresh="1.96e-1"))
    assert g.frame.resolution == pytest.approx(value)
    assert (g.frame.origin_x, g.frame.origin_y) == (-10.0, 2.5)


@pytest.mark.parametrize("spelling", ["'fast'", "'1,5'", "'nan'", "'1e999'"])
def test_yaml_resolution_strings_that_are_no_finite_number_are_refused(tmp_path, spelling):
    write_pgm(tmp_path / "m.pgm", ASYM)
    with pytest.raises(MapError, match="'resolution' must be"):
        load_map_server_yaml(write_yaml(tmp_path / "m.yaml", "m.pgm", resolution=spelling))


@pytest.mark.parametrize("origin", ["[1e308, 0, 0]", "[0, -1e12, 0]"])
def test_yaml_absurd_origin_is_refused(tmp_path, origin):
    write_pgm(tmp_path / "m.pgm", ASYM)
    p = write_yaml(tmp_path / "m.yaml", "m.pgm", origin=origin)
    with pytest.raises(MapError, match="origin") as ei:
        load_map_server_yaml(p)
    assert str(p) in str(ei.value)


def test_scenarios_for_another_map_size_are_refused(tmp_path):
    p = tmp_path / "m.scen"
    p.write_text("version 1\n0\tm.map\t64\t64\t0\t0\t1\t1\t1.41421356\n"
                 "0\tm.map\t10\t8\t0\t0\t1\t1\t1.41421356\n")
    grid = Grid(np.zeros((8, 10), np.int8))
    scens = load_scenarios(p)
    with pytest.raises(MapError, match=r"problem 1 is for a 64 x 64 map .* but the map is 10 x 8"):
        check_scenarios(scens, grid, p)
    check_scenarios(scens[1:], grid, p)
