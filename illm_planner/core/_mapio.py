"""What every map loader shares: the cell limit, bounded reads, loader keywords.

Private to :mod:`illm_planner.core.maps` and :mod:`illm_planner.core.movingai`.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Union

from .errors import MapError
from .files import FileTooLargeError, NotRegularFileError, open_regular, read_regular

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
MAX_DATA_BYTES = 8 * MAX_MAP_CELLS + (1 << 20)
MAX_YAML_BYTES = 1 << 20
MAX_SCEN_BYTES = 1 << 29
#: Bytes read first to find a header (a .map's four lines, a PGM's fields).
HEAD_BYTES = 1 << 16
#: Bytes a file may hold beyond what its header implies (trailing blank
#: lines, comments, metadata), before it is refused unread.
SLACK_BYTES = 1 << 20


def check_grid_kwargs(grid_kwargs: dict) -> dict:
    bad = sorted(set(grid_kwargs) - set(GRID_KWARGS))
    if bad:
        raise TypeError(f"unexpected map loader argument(s) {', '.join(bad)}; "
                        f"accepted: {', '.join(GRID_KWARGS)}")
    return grid_kwargs


@contextmanager
def _as_map_errors(path: Path, what: str, limit: int):
    """The errors of :mod:`.files` and the OS as :class:`MapError` naming the file."""
    try:
        yield
    except FileNotFoundError:
        raise MapError(f"{what} {str(path)!r} does not exist") from None
    except NotRegularFileError as exc:
        if exc.kind == "a directory":
            raise MapError(f"{what} {str(path)!r} is a directory, not a file") from None
        raise MapError(f"{what} {str(path)!r} is not a regular file ({exc.kind})") from None
    except FileTooLargeError as exc:
        raise MapError(f"{what} {str(path)!r} is {exc.size} bytes, more than the {limit} "
                       "this loader reads") from None
    except OSError as exc:
        raise MapError(f"cannot read {what} {str(path)!r}: {exc.strerror or exc}") from None


def open_map_file(path: Path, what: str, limit: int):
    """:func:`files.open_regular`, its errors as :class:`MapError` naming the file."""
    with _as_map_errors(path, what, limit):
        return open_regular(path, limit)


def read_map_file(path: Path, what: str, limit: int = MAX_DATA_BYTES) -> bytes:
    """:func:`files.read_regular`, its errors as :class:`MapError` naming the file."""
    with _as_map_errors(path, what, limit):
        return read_regular(path, limit)


def check_file_size(path: Path, size: int, allowed: int, what: str) -> None:
    """Refuse a file larger than its header implies, before its data is read.

    A 3 GB sparse file with a small (or a 32768 x 32768) header was read
    whole, at twice its size in memory, only to be refused afterwards.
    """
    if size > allowed:
        raise MapError(f"{str(path)!r} is {size} bytes, but its header ({what}) allows at most "
                       f"{allowed}: refused unread")


def read_rest(f, head: bytes, size: int) -> bytes:
    """``head`` (the bytes already read from ``f``) and the rest of ``f``, at most ``size`` bytes in all."""
    return head + f.read(max(0, size - len(head)))


def check_cells(path: Path, width: int, height: int, what: str) -> None:
    if width * height > MAX_MAP_CELLS:
        raise MapError(f"{path}: {what} {width} x {height} has {width * height} cells, more than "
                       f"the {MAX_MAP_CELLS} a map may have")
