"""The CLI refuses a map file larger than its header implies, unread (issue 18, item 9).

A 3 GB sparse ``.map`` was read whole (21.8 s, 6.4 GB RSS) before it was
refused; a YAML naming a 3 GB ``.pgm`` went on to build a 32768² grid (46 s,
19 GB). The CLI runs in its own process with its address space capped, so
an implementation that reads the file fails here instead of swapping the machine.
"""

import re
import resource
import subprocess
import sys

import pytest

CAP = 1 << 30  # bytes of address space for the CLI: far less than the files


def _capped():
    resource.setrlimit(resource.RLIMIT_AS, (CAP, CAP))


def _sparse(path, head: bytes, size: int = 3 << 30):
    with open(path, "wb") as f:
        f.write(head)
        f.truncate(size)  # a hole: no disk used
    return path


def _plan(map_path):
    return subprocess.run([sys.executable, "-m", "illm_planner.cli", "plan", "--map", str(map_path),
                           "--start", "0", "0", "--goal", "1", "1", "--waypoints", "none"],
                          capture_output=True, text=True, timeout=60, preexec_fn=_capped)


@pytest.mark.parametrize("header, size_words", [
    (b"type octile\nheight 32768\nwidth 32768\nmap\n", "height 32768, width 32768"),
    (b"type octile\nheight 4\nwidth 4\nmap\n....\n....\n....\n....\n", "height 4, width 4"),
])
def test_a_3gb_sparse_movingai_map_exits_2_unread(tmp_path, header, size_words):
    path = _sparse(tmp_path / "huge.map", header)
    out = _plan(path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert f"is {3 << 30} bytes, but its header ({size_words}) allows at most" in out.stderr
    assert len(out.stderr) < 1000


@pytest.mark.parametrize("image, header, size_words", [
    ("huge.pgm", b"P5\n32768 32768\n255\n", "P5 32768 x 32768, maxval 255"),
    ("small.pgm", b"P2\n# a comment\n4 4\n255\n" + b"0 " * 16, "P2 4 x 4, maxval 255"),
])
def test_a_yaml_naming_a_3gb_pgm_exits_2_unread(tmp_path, image, header, size_words):
    _sparse(tmp_path / image, header)
    yaml_path = tmp_path / "m.yaml"
    yaml_path.write_text(f"image: {image}\nresolution: 0.05\norigin: [0, 0, 0]\n"
                         "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    out = _plan(yaml_path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert f"is {3 << 30} bytes, but its header ({size_words}) allows at most" in out.stderr


def test_a_3gb_png_exits_2_unread(tmp_path):
    pil = pytest.importorskip("PIL.Image")
    png = tmp_path / "small.png"
    pil.new("L", (4, 4), 255).save(png)
    with open(png, "r+b") as f:
        f.truncate(3 << 30)
    yaml_path = tmp_path / "m.yaml"
    yaml_path.write_text("image: small.png\nresolution: 0.05\norigin: [0, 0, 0]\n"
                         "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    out = _plan(yaml_path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "but its header (PNG 4 x 4) allows at most" in out.stderr


def _laughs(levels: int) -> str:
    """A map YAML whose ``image`` is 9**levels strings through nested aliases (a "billion laughs")."""
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    lines.append(f"image: *l{levels - 1}")
    return "\n".join(lines) + "\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def test_a_billion_laughs_map_yaml_exits_2_with_a_short_reason(tmp_path):
    """Issue 18 item 11: 600 bytes took 6-11 s and 0.8 GB, and printed a 226 MB error line."""
    path = tmp_path / "laughs.yaml"
    path.write_text(_laughs(8))
    assert path.stat().st_size < 700
    out = _plan(path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert re.search(r"the YAML holds \d{9} values once its aliases are expanded, more than the 10000",
                     out.stderr), out.stderr[:2000]
    assert len(out.stderr) < 500


def test_a_nested_yaml_value_is_echoed_short(tmp_path):
    """Under the alias cap, a value still reaches an error message: cut to a readable size."""
    path = tmp_path / "nested.yaml"
    path.write_text(_laughs(3))          # 819 values: accepted, but "image" is no file name
    out = _plan(path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert "'image' must name the map image file, got [[[...], [...]" in out.stderr
    assert len(out.stderr) < 400
