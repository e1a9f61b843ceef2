"""Map loaders and writers that turn files into :class:`~illm_planner.core.grid.Grid`.

Supported inputs:

* MovingAI ``.map`` files (Sturtevant's grid benchmarks) and their ``.scen``
  scenario lists;
* ROS ``map_server`` YAML files with a PGM (own parser) or PNG (Pillow,
  optional) image, interpreted like ``nav2_map_server``'s ``map_io``;
* ``.npy`` arrays of occupancy values (-1..100) or booleans.

Row order differs between the formats, and each loader documents what it
does. MovingAI files keep their text order (grid row ``y`` is text line
``y``) so the benchmark's ``(x, y)`` coordinates are grid cells as they
stand. ``map_server`` images are flipped (the bottom image row becomes grid
row 0), as ``nav_msgs/OccupancyGrid`` requires.

Every failure raises :class:`~illm_planner.core.errors.MapError` naming the file
and the problem (for text formats, also the line). Only regular files are
read (a FIFO or a device such as ``/dev/zero`` is refused before the first
byte, never waited on or read forever), no file beyond its format's size
cap, and no map beyond :data:`MAX_MAP_CELLS` cells.
"""

from __future__ import annotations

import io
import math
import os
import re
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import List, Tuple, Union

import numpy as np

from .errors import MapError
from .grid import Frame, Grid

__all__ = [
    "Scenario",
    "load_movingai_map",
    "load_scenarios",
    "load_map_server_yaml",
    "load_npy",
    "load_map",
    "save_map_server_yaml",
    "read_pgm",
    "check_scenarios",
    "GRID_KWARGS",
    "MAX_MAP_CELLS",
]

PathLike = Union[str, os.PathLike]

#: Keyword arguments the loaders forward to :class:`Grid`.
GRID_KWARGS = ("occupied_threshold", "allow_unknown", "inflation_radius")

OCCUPIED = 100
FREE = 0
UNKNOWN = -1

#: Largest map a loader builds: 2**30 cells (32768 x 32768). A grid keeps
#: about three bytes per cell, a plain search eleven more.
MAX_MAP_CELLS = 1 << 30
# Largest file read, per kind: map data (an image, a .map, an .npy of
# int64 at the cell limit), and the small text files around it.
_MAX_DATA_BYTES = 8 * MAX_MAP_CELLS + (1 << 20)
_MAX_YAML_BYTES = 1 << 20
_MAX_SCEN_BYTES = 1 << 29


def _check_grid_kwargs(grid_kwargs: dict) -> dict:
    bad = sorted(set(grid_kwargs) - set(GRID_KWARGS))
    if bad:
        raise TypeError(f"unexpected map loader argument(s) {', '.join(bad)}; "
                        f"accepted: {', '.join(GRID_KWARGS)}")
    return grid_kwargs


def _open_regular(path: Path, what: str, limit: int):
    """An open binary file object of a regular file no larger than ``limit`` bytes.

    Opened non-blocking and checked with ``fstat`` before anything is read,
    so a FIFO (which would block the open), a device (``/dev/zero`` never
    ends) or a directory is refused with :class:`MapError`.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise MapError(f"{what} {str(path)!r} does not exist") from None
    except OSError as exc:
        raise MapError(f"cannot read {what} {str(path)!r}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise MapError(f"{what} {str(path)!r} is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise MapError(f"{what} {str(path)!r} is not a regular file ({_file_kind(st.st_mode)})")
        if st.st_size > limit:
            raise MapError(f"{what} {str(path)!r} is {st.st_size} bytes, more than the "
                           f"{limit} this loader reads")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _read_bytes(path: Path, what: str, limit: int = _MAX_DATA_BYTES) -> bytes:
    """Read a whole regular file, turning OS errors into :class:`MapError` naming the file."""
    with _open_regular(path, what, limit) as f:
        try:
            data = f.read(limit + 1)
        except OSError as exc:
            raise MapError(f"cannot read {what} {str(path)!r}: {exc.strerror or exc}") from None
    if len(data) > limit:   # grew while we read
        raise MapError(f"{what} {str(path)!r} is more than the {limit} bytes this loader reads")
    return data


def _check_cells(path: Path, width: int, height: int, what: str) -> None:
    if width * height > MAX_MAP_CELLS:
        raise MapError(f"{path}: {what} {width} x {height} has {width * height} cells, more than "
                       f"the {MAX_MAP_CELLS} a map may have")


# ---------------------------------------------------------------------------
# MovingAI .map
# ---------------------------------------------------------------------------

# Byte -> 0 passable, 1 blocked, 2 not a terrain character.
_TERRAIN = np.full(256, 2, dtype=np.uint8)
for _c in b".GS":
    _TERRAIN[_c] = 0
for _c in b"@OTW":
    _TERRAIN[_c] = 1
del _c


def _split_lines(data: bytes) -> List[bytes]:
    """Lines without their terminators; tolerates CRLF files."""
    lines = data.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    return [ln[:-1] if ln.endswith(b"\r") else ln for ln in lines]


def _header_int(path: Path, lineno: int, key: str, value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise MapError(f"{path}: line {lineno}: '{key}' needs an integer, got {value!r}") from None
    if n <= 0:
        raise MapError(f"{path}: line {lineno}: '{key}' must be > 0, got {n}")
    return n


def load_movingai_map(path: PathLike, **grid_kwargs) -> Grid:
    """Load a MovingAI ``.map`` benchmark map.

    Parameters
    ----------
    path : str or os.PathLike
        The ``.map`` file: a header ``type octile``, ``height H``,
        ``width W``, ``map``, then ``H`` lines of ``W`` characters.
    **grid_kwargs
        ``occupied_threshold``, ``allow_unknown``, ``inflation_radius``,
        forwarded to :class:`Grid`.

    Returns
    -------
    Grid
        ``.``, ``G``, ``S`` are free (value 0); ``@``, ``O``, ``T``, ``W``
        are blocked (value 100). Grid row ``y`` is text line ``y`` of the
        map body (not flipped), so a scenario's ``(x, y)`` is a grid cell.
        The frame is the default one (1 m cells, origin 0).

    Raises
    ------
    MapError
        Missing file, missing or malformed header, wrong number of rows,
        a row of the wrong width, or a character that is no terrain; the
        message names the file and the line.
    """
    p = Path(path)
    data = _read_bytes(p, "MovingAI map")
    lines = _split_lines(data)
    header = {}
    body_start = None
    for i, raw in enumerate(lines):
        lineno = i + 1
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise MapError(f"{p}: line {lineno}: header is not ASCII text") from None
        if text == "map":
            body_start = i + 1
            break
        parts = text.split()
        if len(parts) != 2 or parts[0] not in ("type", "height", "width"):
            raise MapError(f"{p}: line {lineno}: expected a header line 'type octile', 'height H', "
                           f"'width W' or 'map', got {text[:60]!r}")
        key, value = parts
        if key in header:
            raise MapError(f"{p}: line {lineno}: header '{key}' given twice")
        if key == "type":
            if value != "octile":
                raise MapError(f"{p}: line {lineno}: map type {value!r} is not supported "
                               "(only 'octile')")
            header[key] = value
        else:
            header[key] = _header_int(p, lineno, key, value)
    if body_start is None:
        raise MapError(f"{p}: no 'map' line: header incomplete (is this a MovingAI .map file?)")
    for key in ("type", "height", "width"):
        if key not in header:
            raise MapError(f"{p}: header has no '{key}' line before 'map' (line {body_start})")
    h, w = header["height"], header["width"]
    _check_cells(p, w, h, "map size")
    rows = lines[body_start:]
    # Blank lines after the last row are harmless; anything else must match.
    while len(rows) > h and rows[-1].strip() == b"":
        rows.pop()
    if len(rows) != h:
        raise MapError(f"{p}: header says height {h} but the map has {len(rows)} row(s) "
                       f"(lines {body_start + 1}..{body_start + len(rows)})")
    for i, row in enumerate(rows):
        if len(row) != w:
            raise MapError(f"{p}: line {body_start + i + 1}: row {i} has {len(row)} characters, "
                           f"header says width {w}")
    chars = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(h, w)
    kind = _TERRAIN[chars]
    bad = np.flatnonzero(kind == 2)
    if bad.size:
        y, x = divmod(int(bad[0]), w)
        ch = bytes([chars[y, x]])
        raise MapError(f"{p}: line {body_start + y + 1}, column {x + 1}: {ch!r} is not a terrain "
                       f"character (passable: . G S; blocked: @ O T W); {bad.size} such cell(s)")
    values = np.where(kind == 1, OCCUPIED, FREE).astype(np.int8)
    return Grid(values, **_check_grid_kwargs(grid_kwargs))


# ---------------------------------------------------------------------------
# MovingAI .scen
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Scenario:
    """One problem of a MovingAI ``.scen`` file.

    Attributes
    ----------
    bucket : int
        Difficulty bucket (optimal length // 4 in the standard sets).
    map_name : str
        The map file name as written in the scenario file.
    width, height : int
        Map size the scenario was made for.
    start, goal : tuple of int
        ``(x, y)`` cells; use them on the grid from :func:`load_movingai_map`.
    optimal : float
        Optimal 8-connected no-corner-cutting length (1 and sqrt(2) moves).
    """

    bucket: int
    map_name: str
    width: int
    height: int
    start: Tuple[int, int]
    goal: Tuple[int, int]
    optimal: float


_VERSION_RE = re.compile(r"^version\s+1(\.0+)?$")


def load_scenarios(path: PathLike) -> List[Scenario]:
    """Parse a MovingAI ``.scen`` file.

    Parameters
    ----------
    path : str or os.PathLike
        A file whose first line is ``version 1`` (``version 1.0`` accepted)
        followed by one problem per line:
        ``bucket map width height start_x start_y goal_x goal_y optimal``.
        Fields are tab separated; a map name containing spaces is kept when
        the line is tab separated, or rebuilt from the middle fields otherwise.

    Returns
    -------
    list of Scenario
        In file order. Blank lines are skipped.

    Raises
    ------
    MapError
        Missing file, missing version line, or a malformed line (the message
        gives the file, line number and the offending field).
    """
    p = Path(path)
    data = _read_bytes(p, "scenario file", _MAX_SCEN_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MapError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    lines = text.splitlines()
    if not lines or not _VERSION_RE.match(lines[0].strip()):
        first = lines[0].strip()[:60] if lines else "<empty file>"
        raise MapError(f"{p}: line 1: expected 'version 1', got {first!r}")
    out: List[Scenario] = []
    for i, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.rstrip("\r\n").split("\t")
        if len(fields) != 9:
            parts = line.split()
            if len(parts) < 9:
                raise MapError(f"{p}: line {i}: expected 9 fields (bucket map width height "
                               f"start_x start_y goal_x goal_y optimal), got {len(parts)}")
            fields = [parts[0], " ".join(parts[1:-7])] + parts[-7:]
        fields = [f.strip() for f in fields]
        names = ("bucket", "width", "height", "start_x", "start_y", "goal_x", "goal_y")
        ints = []
        for name, value in zip(names, [fields[0]] + fields[2:8]):
            try:
                ints.append(int(value))
            except ValueError:
                raise MapError(f"{p}: line {i}: {name} must be an integer, got {value!r}") from None
        try:
            optimal = float(fields[8])
        except ValueError:
            raise MapError(f"{p}: line {i}: optimal length must be a number, "
                           f"got {fields[8]!r}") from None
        bucket, width, height, sx, sy, gx, gy = ints
        if width <= 0 or height <= 0:
            raise MapError(f"{p}: line {i}: map size {width} x {height} must be positive")
        for what, (x, y) in (("start", (sx, sy)), ("goal", (gx, gy))):
            if not (0 <= x < width and 0 <= y < height):
                raise MapError(f"{p}: line {i}: {what} ({x}, {y}) lies outside the "
                               f"{width} x {height} map")
        if not (math.isfinite(optimal) and optimal >= 0):
            raise MapError(f"{p}: line {i}: optimal length must be finite and >= 0, got {optimal}")
        out.append(Scenario(bucket, fields[1], width, height, (sx, sy), (gx, gy), optimal))
    return out


def check_scenarios(scenarios, grid: Grid, path: PathLike = "scenario file") -> None:
    """Refuse scenarios made for another map size than ``grid``'s.

    A MovingAI scenario names the width and height of its map; one of a
    different size would plan on cells that mean something else.

    Raises
    ------
    MapError
        Naming the first mismatching problem (1-based), its size and the map's.
    """
    for i, sc in enumerate(scenarios):
        if (sc.width, sc.height) != (grid.width, grid.height):
            raise MapError(f"{path}: problem {i + 1} is for a {sc.width} x {sc.height} map "
                           f"({sc.map_name!r}), but the map is {grid.width} x {grid.height}")


# ---------------------------------------------------------------------------
# Images: PGM (own parser), others via Pillow
# ---------------------------------------------------------------------------

_WS = b" \t\r\n\v\f"


def _pgm_header(data: bytes, path: Path):
    """Parse ``magic width height maxval``; returns them and the offset just past maxval."""
    pos = 0
    tokens = []
    n = len(data)
    while len(tokens) < 4:
        while pos < n and data[pos] in _WS:
            pos += 1
        if pos < n and data[pos] == ord("#"):  # comment runs to the end of the line
            while pos < n and data[pos] not in b"\r\n":
                pos += 1
            continue
        if pos >= n:
            raise MapError(f"image {str(path)!r}: PGM header is truncated "
                           f"(got {len(tokens)} of 4 fields: magic, width, height, maxval)")
        start = pos
        while pos < n and data[pos] not in _WS and data[pos] != ord("#"):
            pos += 1
        tokens.append(data[start:pos])
    magic = tokens[0]
    vals = []
    for name, tok in zip(("width", "height", "maxval"), tokens[1:]):
        try:
            v = int(tok)
        except ValueError:
            raise MapError(f"image {str(path)!r}: PGM {name} is not an integer: {tok[:20]!r}") from None
        vals.append(v)
    w, h, maxval = vals
    if w <= 0 or h <= 0:
        raise MapError(f"image {str(path)!r}: PGM size {w} x {h} must be positive")
    if not 1 <= maxval <= 65535:
        raise MapError(f"image {str(path)!r}: PGM maxval {maxval} must be in 1..65535")
    return magic, w, h, maxval, pos


def read_pgm(path: PathLike) -> Tuple[np.ndarray, int]:
    """Read a greyscale PGM image (binary ``P5`` or plain ``P2``).

    Parameters
    ----------
    path : str or os.PathLike
        The image file.

    Returns
    -------
    pixels : ndarray of uint16, shape (height, width)
        Raw sample values, top image row first (file order).
    maxval : int
        The image's maximum sample value (255 for 8-bit images).

    Raises
    ------
    MapError
        Missing file, not a P2/P5 PGM, truncated data or samples above maxval.
    """
    p = Path(path)
    return _parse_pgm(_read_bytes(p, "map image"), p)


def _parse_pgm(data: bytes, p: Path) -> Tuple[np.ndarray, int]:
    if data[:2] not in (b"P5", b"P2"):
        raise MapError(f"image {str(p)!r} is not a greyscale PGM (magic {data[:2]!r}, "
                       "expected P5 or P2)")
    magic, w, h, maxval, pos = _pgm_header(data, p)
    if magic not in (b"P5", b"P2"):
        raise MapError(f"image {str(p)!r}: bad PGM magic {magic[:10]!r}")
    _check_cells(p, w, h, "PGM size")
    count = w * h
    if magic == b"P5":
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = count * dtype.itemsize
        # Exactly one whitespace byte separates maxval from a binary raster.
        raster = data[pos + 1:pos + 1 + need]
        if len(raster) < need:
            raise MapError(f"image {str(p)!r}: PGM raster is truncated: {len(raster)} of "
                           f"{need} bytes for {w} x {h} pixels")
        pixels = np.frombuffer(raster, dtype=dtype).astype(np.uint16)
    else:
        body = re.sub(rb"#[^\r\n]*", b" ", data[pos:])
        toks = body.split()
        if len(toks) < count:
            raise MapError(f"image {str(p)!r}: plain PGM has {len(toks)} of {count} samples "
                           f"for {w} x {h} pixels")
        try:
            pixels = np.array(toks[:count], dtype=np.int64)
        except ValueError:
            raise MapError(f"image {str(p)!r}: plain PGM sample is not an integer") from None
        if pixels.min() < 0:
            raise MapError(f"image {str(p)!r}: negative PGM sample {int(pixels.min())}")
    if int(pixels.max()) > maxval:
        raise MapError(f"image {str(p)!r}: sample {int(pixels.max())} exceeds maxval {maxval}")
    return pixels.reshape(h, w).astype(np.uint16), maxval


def _read_image(path: Path):
    """Load an image as ``(rgb_shade, alpha)`` in 0..1, top row first.

    ``rgb_shade`` is the mean of the colour channels (the grey level for
    greyscale images); ``alpha`` is ``None`` for images without alpha,
    else the opacity in 0..1 (1 = opaque), the convention PNG uses.
    """
    data = _read_bytes(path, "map image")
    if data[:2] in (b"P5", b"P2"):
        pixels, maxval = _parse_pgm(data, path)
        return pixels.astype(np.float64) / maxval, None
    try:
        from PIL import Image  # optional dependency, only for non-PGM images
    except ImportError:
        raise MapError(f"image {str(path)!r} is not a PGM; reading {path.suffix or 'this'} images "
                       "needs Pillow (pip install pillow), which is not installed") from None
    try:
        with Image.open(io.BytesIO(data)) as img:
            _check_cells(path, img.width, img.height, "image size")
            img.load()
            mode = img.mode
            if mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
                mode = img.mode
            if mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(img, dtype=np.float64)
                return arr / (65535.0 if mode.startswith("I;16") else max(1.0, float(arr.max()))), None
            if mode in ("1", "L"):
                return np.asarray(img.convert("L"), dtype=np.float64) / 255.0, None
            if mode in ("LA", "La", "PA"):
                arr = np.asarray(img.convert("LA"), dtype=np.float64) / 255.0
                return arr[..., 0], arr[..., 1]
            if mode in ("RGBA", "RGBa"):
                arr = np.asarray(img.convert("RGBA"), dtype=np.float64) / 255.0
                return arr[..., :3].mean(axis=2), arr[..., 3]
            arr = np.asarray(img.convert("RGB"), dtype=np.float64) / 255.0
            return arr.mean(axis=2), None
    except MapError:
        raise
    except Exception as exc:  # Pillow raises many types (UnidentifiedImageError, OSError, ...)
        raise MapError(f"cannot read image {str(path)!r}: {exc}") from None


# ---------------------------------------------------------------------------
# map_server YAML
# ---------------------------------------------------------------------------

_MODES = ("trinary", "scale", "raw")


# A number as YAML 1.2 writes it. PyYAML follows YAML 1.1, where a float
# needs a dot, so it reads ``5e-2`` as a string; nav2_map_server (yaml-cpp)
# reads it as 0.05, and so does this loader.
_YAML_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")


def _as_number(v):
    """``v`` as a float when it is a number or a string spelling one, else None."""
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, str) and _YAML_FLOAT.fullmatch(v.strip()):
        return float(v)
    return None


def _yaml_number(path: Path, doc: dict, key: str) -> float:
    if key not in doc:
        raise MapError(f"{path}: required key '{key}' is missing")
    v = _as_number(doc[key])
    if v is None:
        raise MapError(f"{path}: '{key}' must be a number, got {doc[key]!r:.80}")
    if not math.isfinite(v):
        raise MapError(f"{path}: '{key}' must be finite, got {v}")
    return v


def _occupancy_from_image(shade: np.ndarray, alpha, *, mode: str, negate: bool,
                          occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """Image intensities (top row first) -> int8 occupancy (image rows still top first).

    Follows nav2_map_server's map_io: in trinary mode an alpha channel is
    averaged in with the colour channels; in scale mode any non-opaque pixel
    is unknown; raw mode takes the grey level as the value (negate ignored).
    """
    if mode == "raw":
        level = np.floor(shade * 255.0 + 0.5)  # std::round: halves away from zero
        return np.where(level <= 100, level, UNKNOWN).astype(np.int8)
    if mode == "trinary" and alpha is not None:
        # mean of R, G, B, A where shade is already the mean of R, G, B
        shade = (3.0 * shade + alpha) / 4.0
    occ = shade if negate else 1.0 - shade
    out = np.full(shade.shape, UNKNOWN, dtype=np.int8)
    if mode == "scale":
        span = occupied_thresh - free_thresh
        mid = np.rint((occ - free_thresh) / span * 100.0)
        out[:] = np.clip(mid, 0, 100).astype(np.int8)
    out[occ > occupied_thresh] = OCCUPIED
    out[occ < free_thresh] = FREE
    if mode == "scale" and alpha is not None:
        out[alpha < 1.0] = UNKNOWN
    return out


def load_map_server_yaml(path: PathLike, **grid_kwargs) -> Grid:
    """Load a ROS ``map_server`` map (YAML metadata plus image).

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file with keys ``image`` (relative to the YAML's directory
        unless absolute), ``resolution``, ``origin`` ``[x, y, yaw]``,
        ``occupied_thresh``, ``free_thresh``, and optionally ``negate``
        (0/1 or bool, default 0) and ``mode`` (``trinary`` default,
        ``scale``, ``raw``).
    **grid_kwargs
        ``occupied_threshold``, ``allow_unknown``, ``inflation_radius``,
        forwarded to :class:`Grid`.

    Returns
    -------
    Grid
        Values as ``nav2_map_server`` computes them. With a pixel's shade
        ``s`` (mean channel value / 255) and ``p = 1 - s`` (``p = s`` when
        negated): trinary gives 100 when ``p > occupied_thresh``, 0 when
        ``p < free_thresh``, else -1 (an alpha channel is averaged in as
        a fourth channel); scale gives the same 100/0 but maps in-between
        ``p`` linearly onto 0..100 and makes non-opaque pixels -1; raw takes
        the grey level 0..100 as the value and anything above as -1. The
        bottom image row becomes grid row 0. The frame is
        ``Frame(resolution, origin x, origin y, yaw, "map")``.

    Raises
    ------
    MapError
        Missing or unreadable YAML or image, a missing or malformed key,
        an unknown mode, thresholds outside 0..1 or in the wrong order, or
        a PNG when Pillow is not installed. Messages name the file.
    """
    import yaml  # pyyaml is a declared dependency; imported here to keep module import light

    p = Path(path)
    raw = _read_bytes(p, "map YAML", _MAX_YAML_BYTES)
    try:
        doc = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        reason = getattr(exc, "problem", None) or str(exc)
        raise MapError(f"{p}: invalid YAML{where}: {reason}") from None
    if not isinstance(doc, dict):
        raise MapError(f"{p}: expected a YAML mapping with map_server keys, got {type(doc).__name__}")

    image = doc.get("image")
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{p}: 'image' must name the map image file, got {image!r}")
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = p.parent / image_path

    resolution = _yaml_number(p, doc, "resolution")
    if resolution <= 0:
        raise MapError(f"{p}: 'resolution' must be > 0 metres per cell, got {resolution}")

    origin = doc.get("origin")
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(f"{p}: 'origin' must be a list [x, y, yaw], got {origin!r}")
    ox, oy, oyaw = (_as_number(v) for v in origin)
    if None in (ox, oy, oyaw):
        raise MapError(f"{p}: 'origin' entries must be numbers, got {origin!r:.80}")
    if not all(math.isfinite(v) for v in (ox, oy, oyaw)):
        raise MapError(f"{p}: 'origin' entries must be finite, got {origin!r}")

    occ_th = _yaml_number(p, doc, "occupied_thresh")
    free_th = _yaml_number(p, doc, "free_thresh")
    for name, v in (("occupied_thresh", occ_th), ("free_thresh", free_th)):
        if not 0.0 <= v <= 1.0:
            raise MapError(f"{p}: '{name}' must lie in 0..1, got {v}")
    if free_th > occ_th:
        raise MapError(f"{p}: free_thresh {free_th} is above occupied_thresh {occ_th}")

    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.strip().lower() not in _MODES:
        raise MapError(f"{p}: 'mode' must be one of {', '.join(_MODES)}, got {mode!r}")
    mode = mode.strip().lower()
    if mode == "scale" and free_th == occ_th:
        raise MapError(f"{p}: scale mode needs free_thresh < occupied_thresh (both {occ_th})")

    negate = doc.get("negate", 0)
    if isinstance(negate, bool):
        negate = int(negate)
    if negate not in (0, 1):
        raise MapError(f"{p}: 'negate' must be 0 or 1 (or true/false), got {negate!r}")

    try:
        shade, alpha = _read_image(image_path)
    except MapError as exc:
        raise MapError(f"{p}: {exc}") from None
    values = _occupancy_from_image(shade, alpha, mode=mode, negate=bool(negate),
                                   occupied_thresh=occ_th, free_thresh=free_th)
    values = np.ascontiguousarray(values[::-1])  # bottom image row is grid row 0
    try:
        frame = Frame(resolution, ox, oy, oyaw, "map")
    except MapError as exc:
        raise MapError(f"{p}: {exc}") from None
    return Grid(values, frame=frame, **_check_grid_kwargs(grid_kwargs))


def _atomic_write(path: Path, data: bytes) -> None:
    """Write via a temporary file in the same directory so readers never see half a file."""
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def save_map_server_yaml(grid: Grid, yaml_path: PathLike) -> Path:
    """Write ``grid`` as a ``map_server`` YAML plus a trinary 8-bit PGM.

    Parameters
    ----------
    grid : Grid
        The grid to save. Its own policy decides the pixel of each cell:
        unknown (-1) -> 205, value ``>= grid.occupied_threshold`` -> 0
        (occupied), anything else -> 254 (free). Inflation is not saved.
    yaml_path : str or os.PathLike
        The YAML file to write; the image goes next to it with the same
        stem and a ``.pgm`` suffix, referenced by a relative name.

    Returns
    -------
    pathlib.Path
        The path of the image written.

    Notes
    -----
    The YAML uses ``occupied_thresh: 0.65`` and ``free_thresh: 0.196`` so
    205 loads back as unknown both here and in ``nav2_map_server``;
    :func:`load_map_server_yaml` then reproduces the grid's values exactly
    for grids holding only -1, 0 and 100 (other values map to 0 or 100).

    Raises
    ------
    MapError
        The directory does not exist or a file cannot be written.
    """
    import yaml

    yp = Path(yaml_path)
    if not yp.parent.is_dir():
        raise MapError(f"cannot save map {str(yp)!r}: directory {str(yp.parent)!r} does not exist")
    image_path = yp.with_suffix(".pgm")
    vals = grid.values
    pix = np.full(vals.shape, 254, dtype=np.uint8)
    pix[vals >= grid.occupied_threshold] = 0
    pix[vals == UNKNOWN] = 205
    pix = np.ascontiguousarray(pix[::-1])  # grid row 0 is the bottom image row
    h, w = pix.shape
    pgm = b"P5\n# written by illm_planner\n%d %d\n255\n" % (w, h) + pix.tobytes()
    f = grid.frame
    meta = {
        "image": image_path.name,
        "mode": "trinary",
        "resolution": float(f.resolution),
        "origin": [float(f.origin_x), float(f.origin_y), float(f.origin_yaw)],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    text = yaml.safe_dump(meta, sort_keys=False, default_flow_style=None)
    try:
        _atomic_write(image_path, pgm)
        _atomic_write(yp, text.encode("utf-8"))
    except OSError as exc:
        raise MapError(f"cannot save map {str(yp)!r}: {exc.strerror or exc}") from None
    return image_path


# ---------------------------------------------------------------------------
# .npy and dispatch
# ---------------------------------------------------------------------------

def load_npy(path: PathLike, **grid_kwargs) -> Grid:
    """Load a 2-D ``.npy`` array as a grid.

    Parameters
    ----------
    path : str or os.PathLike
        A NumPy file holding an integer array of occupancy values
        (-1 unknown, 0..100) or a boolean array (True = obstacle), indexed
        ``[y, x]`` with row 0 first (used as is, not flipped).
    **grid_kwargs
        ``occupied_threshold``, ``allow_unknown``, ``inflation_radius``.

    Returns
    -------
    Grid

    Raises
    ------
    MapError
        Missing, unreadable or not a regular file, a zip archive (``.npz``),
        a malformed or truncated header, pickled objects, not 2-D, more than
        :data:`MAX_MAP_CELLS` cells, a float or other non-integer dtype, or
        values outside -1..100. The header is checked before any data is
        allocated.
    """
    p = Path(path)
    with _open_regular(p, "numpy map", _MAX_DATA_BYTES) as f:
        arr = _read_npy(f, p)
    if not isinstance(arr, np.ndarray):
        raise MapError(f"numpy map {str(p)!r} holds {type(arr).__name__}, expected one array")
    if arr.ndim != 2 or 0 in arr.shape:
        raise MapError(f"numpy map {str(p)!r} must be a non-empty 2-D array, got shape {arr.shape}")
    if arr.dtype == np.bool_:
        values = np.where(arr, OCCUPIED, FREE).astype(np.int8)
    elif np.issubdtype(arr.dtype, np.integer):
        lo, hi = int(arr.min()), int(arr.max())
        if lo < -1 or hi > 100:
            raise MapError(f"numpy map {str(p)!r}: values must lie in -1..100, got {lo}..{hi}")
        values = arr.astype(np.int8)
    else:
        raise MapError(f"numpy map {str(p)!r}: dtype {arr.dtype} not supported "
                       "(use int8 occupancy -1..100 or bool)")
    return Grid(values, **_check_grid_kwargs(grid_kwargs))


def _read_npy(f, p: Path) -> np.ndarray:
    """The array of an open ``.npy`` file, its header checked before any data is allocated."""
    fmt = np.lib.format
    head = f.read(6)
    f.seek(0)
    if head.startswith(b"PK"):
        raise MapError(f"numpy map {str(p)!r} is a zip archive (an .npz?), not a single .npy array")
    if head != fmt.MAGIC_PREFIX:
        raise MapError(f"numpy map {str(p)!r} is not a .npy file (no NumPy magic)")
    try:
        version = fmt.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(f)
        else:
            raise ValueError(f"format version {version} is not supported")
    except Exception as exc:  # noqa: BLE001 - numpy's header parser raises ValueError, SyntaxError, TokenError...
        raise MapError(f"numpy map {str(p)!r} has a malformed .npy header: "
                       f"{type(exc).__name__}: {exc}") from None
    if dtype.hasobject:
        raise MapError(f"numpy map {str(p)!r} holds Python objects: it cannot be read without "
                       "pickle (object arrays are refused)")
    if len(shape) != 2 or 0 in shape:
        raise MapError(f"numpy map {str(p)!r} must be a non-empty 2-D array, got shape {shape}")
    _check_cells(p, shape[1], shape[0], "array shape")
    need = shape[0] * shape[1] * dtype.itemsize
    have = os.fstat(f.fileno()).st_size - f.tell()
    if have < need:
        raise MapError(f"numpy map {str(p)!r} is truncated: its header says {shape} of {dtype} "
                       f"({need} bytes), the file holds {have}")
    f.seek(0)
    try:
        return np.load(f, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise MapError(f"numpy map {str(p)!r} is not a valid .npy file: {exc}") from None


_LOADERS = {
    ".map": load_movingai_map,
    ".yaml": load_map_server_yaml,
    ".yml": load_map_server_yaml,
    ".npy": load_npy,
}


def load_map(path: PathLike, **grid_kwargs) -> Grid:
    """Load any supported map, choosing the loader by file extension.

    Parameters
    ----------
    path : str or os.PathLike
        ``.map`` (MovingAI), ``.yaml``/``.yml`` (map_server) or ``.npy``.
    **grid_kwargs
        ``occupied_threshold``, ``allow_unknown``, ``inflation_radius``,
        forwarded to :class:`Grid`.

    Returns
    -------
    Grid

    Raises
    ------
    MapError
        Unknown extension, or whatever the chosen loader raises.
    """
    p = Path(path)
    _check_grid_kwargs(grid_kwargs)
    loader = _LOADERS.get(p.suffix.lower())
    if loader is None:
        raise MapError(f"map {str(p)!r}: unknown extension {p.suffix or '(none)'!r}; "
                       f"supported: {', '.join(sorted(_LOADERS))}")
    return loader(p, **grid_kwargs)
