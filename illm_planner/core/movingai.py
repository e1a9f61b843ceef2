"""MovingAI benchmark files (Sturtevant's grid benchmarks): ``.map`` maps and ``.scen`` scenarios.

MovingAI files keep their text order: grid row ``y`` is text line ``y``, so
the benchmark's ``(x, y)`` coordinates are grid cells as they stand.
Re-exported by :mod:`illm_planner.core.maps`, which documents the formats.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from ._mapio import (
    FREE,
    HEAD_BYTES,
    MAX_DATA_BYTES,
    MAX_SCEN_BYTES,
    OCCUPIED,
    SLACK_BYTES,
    PathLike,
    check_cells,
    check_file_size,
    check_grid_kwargs,
    open_map_file,
    read_map_file,
    read_rest,
)
from .errors import MapError, short_repr
from .grid import Grid

__all__ = ["Scenario", "load_movingai_map", "load_scenarios", "check_scenarios"]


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


def _read_header(path: Path, head: bytes, whole: bool) -> Tuple[int, int, int, int]:
    """``height, width``, the body's first line index and byte offset, from the file's first bytes.

    ``whole``: ``head`` is the whole file (else its last line may be cut).
    """
    lines = head.split(b"\n")
    if not whole:
        lines.pop()  # possibly cut off by the read
    header = {}
    body_start = None
    for i, raw in enumerate(lines):
        lineno = i + 1
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise MapError(f"{path}: line {lineno}: header is not ASCII text") from None
        if text == "map":
            body_start = i + 1
            break
        if not text and i == len(lines) - 1:
            continue  # the empty piece after the file's last line end
        parts = text.split()
        if len(parts) != 2 or parts[0] not in ("type", "height", "width"):
            raise MapError(f"{path}: line {lineno}: expected a header line 'type octile', 'height H', "
                           f"'width W' or 'map', got {text[:60]!r}")
        key, value = parts
        if key in header:
            raise MapError(f"{path}: line {lineno}: header '{key}' given twice")
        if key == "type":
            if value != "octile":
                raise MapError(f"{path}: line {lineno}: map type {value!r} is not supported "
                               "(only 'octile')")
            header[key] = value
        else:
            header[key] = _header_int(path, lineno, key, value)
    if body_start is None:
        where = "" if whole else f" in its first {len(head)} bytes"
        raise MapError(f"{path}: no 'map' line{where}: header incomplete (is this a MovingAI .map file?)")
    for key in ("type", "height", "width"):
        if key not in header:
            raise MapError(f"{path}: header has no '{key}' line before 'map' (line {body_start})")
    body_offset = sum(len(raw) + 1 for raw in lines[:body_start])
    return header["height"], header["width"], body_start, body_offset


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
    with open_map_file(p, "MovingAI map", MAX_DATA_BYTES) as f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(HEAD_BYTES)
        h, w, body_start, body_offset = _read_header(p, head, whole=len(head) >= size)
        check_cells(p, w, h, "map size")
        # A row is W characters and a line end (LF or CRLF).
        check_file_size(p, size, body_offset + h * (w + 2) + SLACK_BYTES, f"height {h}, width {w}")
        data = read_rest(f, head, size)
    lines = _split_lines(data)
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
    return Grid(values, **check_grid_kwargs(grid_kwargs))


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
    data = read_map_file(p, "scenario file", MAX_SCEN_BYTES)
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


def check_scenarios(scenarios, grid: Grid, path: PathLike = "scenario file",
                    map_path: Optional[PathLike] = None) -> None:
    """Refuse scenarios made for another map than ``grid``.

    A MovingAI scenario names its map's file and size; one made for another
    map would plan on cells that mean something else, and its optimum would
    be reported against the wrong map. The size must match; with
    ``map_path``, so must the map's name (its file name without directory
    and extension: ``maps/arena.map`` fits ``arena.map`` and ``arena.yaml``).

    Raises
    ------
    MapError
        Naming the first mismatching problem (1-based), its map and the one given.
    """
    given = None if map_path is None else Path(map_path).stem
    for i, sc in enumerate(scenarios):
        if (sc.width, sc.height) != (grid.width, grid.height):
            raise MapError(f"{path}: problem {i + 1} is for a {sc.width} x {sc.height} map "
                           f"({sc.map_name!r}), but the map is {grid.width} x {grid.height}")
        if given is not None and Path(sc.map_name.replace("\\", "/")).stem != given:
            raise MapError(f"{path}: problem {i + 1} is for the map {short_repr(sc.map_name)}, not "
                           f"{short_repr(Path(map_path).name)} (same size, {sc.width} x {sc.height}, but "
                           "other cells): plan it on its own map")
