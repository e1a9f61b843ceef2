"""Map loaders and writers that turn files into :class:`~illm_planner.core.grid.Grid`.

Supported inputs:

* MovingAI ``.map`` files (Sturtevant's grid benchmarks) and their ``.scen``
  scenario lists (implemented in :mod:`illm_planner.core.movingai`, re-exported here);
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
cap or beyond what its header implies (a ``.map``'s height and width, a
PGM's or PNG's size, checked against the file's size before its data is
read), no YAML beyond :data:`MAX_YAML_VALUES` values with its aliases
expanded, and no map beyond :data:`MAX_MAP_CELLS` cells. Values echoed in
an error message are cut short.
"""

from __future__ import annotations

import math
import os
import re
import reprlib
from pathlib import Path
from typing import Tuple

import numpy as np

from ._mapio import (
    FREE,
    GRID_KWARGS,
    HEAD_BYTES,
    MAX_DATA_BYTES,
    MAX_MAP_CELLS,
    MAX_YAML_BYTES,
    OCCUPIED,
    SLACK_BYTES,
    UNKNOWN,
    PathLike,
    check_cells,
    check_file_size,
    check_grid_kwargs,
    open_map_file,
    read_map_file,
    read_rest,
)
from .errors import MapError
from .files import write_atomic
from .grid import Frame, Grid
from .movingai import Scenario, check_scenarios, load_movingai_map, load_scenarios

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

# ---------------------------------------------------------------------------
# Images: PGM (own parser), others via Pillow
# ---------------------------------------------------------------------------

_WS = b" \t\r\n\v\f"


def _pgm_header(data: bytes, path: Path, whole: bool = True):
    """Parse ``magic width height maxval``; returns them and the offset just past maxval.

    ``whole``: ``data`` is the whole file, not just its first bytes.
    """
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
            raise MapError(f"image {str(path)!r}: PGM header is "
                           f"{'truncated' if whole else f'longer than {n} bytes'} "
                           f"(got {len(tokens)} of 4 fields: magic, width, height, maxval)")
        start = pos
        while pos < n and data[pos] not in _WS and data[pos] != ord("#"):
            pos += 1
        if pos >= n and not whole:
            raise MapError(f"image {str(path)!r}: PGM header is longer than {n} bytes")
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
    with open_map_file(p, "map image", MAX_DATA_BYTES) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(HEAD_BYTES)
        if head[:2] not in (b"P5", b"P2"):
            return _parse_pgm(head, p)  # refused for its magic
        data = _read_pgm_data(f, head, size, p)
    return _parse_pgm(data, p)


def _read_pgm_data(f, head: bytes, size: int, p: Path) -> bytes:
    """The whole PGM file open as ``f`` (``head`` read already), its size checked against its header first."""
    magic, w, h, maxval, pos = _pgm_header(head, p, whole=len(head) >= size)
    check_cells(p, w, h, "PGM size")
    if magic == b"P5":
        # One whitespace byte, then the raster of 1 or 2 bytes a sample.
        allowed = pos + 1 + w * h * (2 if maxval > 255 else 1) + SLACK_BYTES
    else:
        # Plain: decimal samples, each with some whitespace around it.
        allowed = pos + w * h * (len(str(maxval)) + 4) + SLACK_BYTES
    check_file_size(p, size, allowed, f"{magic.decode('ascii', 'replace')} {w} x {h}, maxval {maxval}")
    return read_rest(f, head, size)


def _parse_pgm(data: bytes, p: Path) -> Tuple[np.ndarray, int]:
    if data[:2] not in (b"P5", b"P2"):
        raise MapError(f"image {str(p)!r} is not a greyscale PGM (magic {data[:2]!r}, "
                       "expected P5 or P2)")
    magic, w, h, maxval, pos = _pgm_header(data, p)
    if magic not in (b"P5", b"P2"):
        raise MapError(f"image {str(p)!r}: bad PGM magic {magic[:10]!r}")
    check_cells(p, w, h, "PGM size")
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
    with open_map_file(path, "map image", MAX_DATA_BYTES) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(HEAD_BYTES)
        if head[:2] in (b"P5", b"P2"):
            pixels, maxval = _parse_pgm(_read_pgm_data(f, head, size, path), path)
            return pixels.astype(np.float64) / maxval, None
        f.seek(0)
        return _read_pillow_image(f, size, path)


def _read_pillow_image(f, size: int, path: Path):
    """:func:`_read_image` for what Pillow reads, from the open file ``f`` of ``size`` bytes."""
    try:
        from PIL import Image  # optional dependency, only for non-PGM images
    except ImportError:
        raise MapError(f"image {str(path)!r} is not a PGM; reading {path.suffix or 'this'} images "
                       "needs Pillow (pip install pillow), which is not installed") from None
    try:
        with Image.open(f) as img:  # reads the header only
            check_cells(path, img.width, img.height, "image size")
            # A compressed image is smaller than its samples (up to 8 bytes a pixel:
            # 16-bit RGBA) but for chunk overhead; metadata fits in the slack.
            check_file_size(path, size, 2 * img.width * img.height * 8 + SLACK_BYTES,
                            f"{img.format} {img.width} x {img.height}")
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
    except Exception as exc:  # noqa: BLE001 - Pillow raises many types (UnidentifiedImageError, OSError, ...)
        raise MapError(f"cannot read image {str(path)!r}: {exc}") from None


# ---------------------------------------------------------------------------
# map_server YAML
# ---------------------------------------------------------------------------

_MODES = ("trinary", "scale", "raw")


# A number as YAML 1.2 writes it. PyYAML follows YAML 1.1, where a float
# needs a dot, so it reads ``5e-2`` as a string; nav2_map_server (yaml-cpp)
# reads it as 0.05, and so does this loader.
_YAML_FLOAT = re.compile(r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?")


#: Most values a map YAML may hold once its aliases are expanded. A
#: map_server file holds about ten; 600 bytes of nested aliases ("billion
#: laughs") expand to 10^9, which one repr in an error message then wrote out.
MAX_YAML_VALUES = 10_000

_ECHO = reprlib.Repr()
_ECHO.maxlevel, _ECHO.maxlist, _ECHO.maxtuple, _ECHO.maxdict = 2, 4, 4, 4
_ECHO.maxstring, _ECHO.maxother = 60, 60


def _echo(value) -> str:
    """A YAML value for an error message: nesting, lengths and the whole cut short."""
    text = _ECHO.repr(value)
    return text if len(text) <= 120 else text[:120] + "..."


def _load_yaml(raw: bytes, path: Path):
    """``yaml.safe_load(raw)``, refusing a document over :data:`MAX_YAML_VALUES` values with aliases expanded."""
    import yaml

    loader = yaml.SafeLoader(raw)
    try:
        root = loader.get_single_node()
        if root is None:
            return None
        # Values under each node, aliases expanded: memoised per node (an alias is
        # the same node object), so this is linear in the file, not in the expansion.
        sizes = {}
        open_nodes = set()  # on the current path from the root
        stack = [(root, False)]
        while stack:
            node, children_done = stack.pop()
            if id(node) in sizes:
                continue
            kids = ([c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode)
                    else node.value if isinstance(node, yaml.SequenceNode) else [])
            if children_done:
                open_nodes.discard(id(node))
                sizes[id(node)] = 1 + sum(sizes[id(k)] for k in kids)
                continue
            if any(id(k) in open_nodes for k in kids) or id(node) in open_nodes:
                raise MapError(f"{path}: the YAML refers to itself through an alias (a recursive value)")
            open_nodes.add(id(node))
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in sizes)
        total = sizes[id(root)]
        if total > MAX_YAML_VALUES:
            raise MapError(f"{path}: the YAML holds {total} values once its aliases are expanded, "
                           f"more than the {MAX_YAML_VALUES} a map file may have")
        return loader.construct_document(root)
    finally:
        loader.dispose()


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
        raise MapError(f"{path}: '{key}' must be a number, got {_echo(doc[key])}")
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
    raw = read_map_file(p, "map YAML", MAX_YAML_BYTES)
    try:
        doc = _load_yaml(raw, p)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        reason = getattr(exc, "problem", None) or str(exc)
        raise MapError(f"{p}: invalid YAML{where}: {reason}") from None
    if not isinstance(doc, dict):
        raise MapError(f"{p}: expected a YAML mapping with map_server keys, got {type(doc).__name__}")

    image = doc.get("image")
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{p}: 'image' must name the map image file, got {_echo(image)}")
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = p.parent / image_path

    resolution = _yaml_number(p, doc, "resolution")
    if resolution <= 0:
        raise MapError(f"{p}: 'resolution' must be > 0 metres per cell, got {resolution}")

    origin = doc.get("origin")
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(f"{p}: 'origin' must be a list [x, y, yaw], got {_echo(origin)}")
    ox, oy, oyaw = (_as_number(v) for v in origin)
    if None in (ox, oy, oyaw):
        raise MapError(f"{p}: 'origin' entries must be numbers, got {_echo(origin)}")
    if not all(math.isfinite(v) for v in (ox, oy, oyaw)):
        raise MapError(f"{p}: 'origin' entries must be finite, got {_echo(origin)}")

    occ_th = _yaml_number(p, doc, "occupied_thresh")
    free_th = _yaml_number(p, doc, "free_thresh")
    for name, v in (("occupied_thresh", occ_th), ("free_thresh", free_th)):
        if not 0.0 <= v <= 1.0:
            raise MapError(f"{p}: '{name}' must lie in 0..1, got {v}")
    if free_th > occ_th:
        raise MapError(f"{p}: free_thresh {free_th} is above occupied_thresh {occ_th}")

    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.strip().lower() not in _MODES:
        raise MapError(f"{p}: 'mode' must be one of {', '.join(_MODES)}, got {_echo(mode)}")
    mode = mode.strip().lower()
    if mode == "scale" and free_th == occ_th:
        raise MapError(f"{p}: scale mode needs free_thresh < occupied_thresh (both {occ_th})")

    negate = doc.get("negate", 0)
    if isinstance(negate, bool):
        negate = int(negate)
    if negate not in (0, 1):
        raise MapError(f"{p}: 'negate' must be 0 or 1 (or true/false), got {_echo(negate)}")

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
    return Grid(values, frame=frame, **check_grid_kwargs(grid_kwargs))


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
        write_atomic(image_path, pgm)
        write_atomic(yp, text.encode("utf-8"))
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
    with open_map_file(p, "numpy map", MAX_DATA_BYTES) as f:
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
    return Grid(values, **check_grid_kwargs(grid_kwargs))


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
    check_cells(p, shape[1], shape[0], "array shape")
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
    check_grid_kwargs(grid_kwargs)
    loader = _LOADERS.get(p.suffix.lower())
    if loader is None:
        raise MapError(f"map {str(p)!r}: unknown extension {p.suffix or '(none)'!r}; "
                       f"supported: {', '.join(sorted(_LOADERS))}")
    return loader(p, **grid_kwargs)
