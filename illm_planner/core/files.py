"""Reading a file a user named: regular files only, never more than a cap.

A path in a map YAML or a parameter can name anything: a FIFO (whose open
blocks until a writer appears), a device (``/dev/zero`` never ends), a
directory. :func:`open_regular` opens without blocking and checks with
``fstat`` before the first byte is read, so such a path is refused at once.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO

__all__ = ["NotRegularFileError", "FileTooLargeError", "open_regular", "read_regular", "file_kind",
           "write_atomic"]


class NotRegularFileError(OSError):
    """The path names a FIFO, a device, a socket or a directory; ``kind`` says which."""

    def __init__(self, kind: str):
        super().__init__(f"not a regular file ({kind})")
        self.kind = kind


class FileTooLargeError(OSError):
    """The file holds more than the reader's cap of bytes."""

    def __init__(self, size: int, limit: int):
        super().__init__(f"{size} bytes, more than the {limit} read")
        self.size = size
        self.limit = limit


def file_kind(mode: int) -> str:
    """What an ``st_mode`` names, in words ("a FIFO", "a character device", ...)."""
    for test, name in ((stat.S_ISREG, "a regular file"), (stat.S_ISDIR, "a directory"),
                       (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "an unknown kind of file"


def open_regular(path, limit: int) -> BinaryIO:
    """Open a regular file of at most ``limit`` bytes for binary reading.

    Raises
    ------
    FileNotFoundError, OSError
        As ``os.open`` does.
    NotRegularFileError
        The path is not a regular file (checked on the open descriptor).
    FileTooLargeError
        The file is larger than ``limit``.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFileError(file_kind(st.st_mode))
        if st.st_size > limit:
            raise FileTooLargeError(st.st_size, limit)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (see :func:`open_regular`)."""
    with open_regular(path, limit) as f:
        data = f.read(limit + 1)
    if len(data) > limit:   # it grew while we read
        raise FileTooLargeError(len(data), limit)
    return data


def write_atomic(path, data: bytes) -> None:
    """Write via a temporary file in the same directory so readers never see half a file."""
    path = Path(path)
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
