"""Opening files that may be hostile: only REGULAR files (symlinks followed) of a bounded size.

Every reader of user files (motion takes, pickles, npz archives, weights, calibration YAML, bag metadata) opens
them through :func:`open_regular`: the file is opened non-blocking and checked with ``fstat`` on the open
descriptor (no race with a swapped path), so a FIFO, ``/dev/zero``, ``/dev/urandom`` or a directory is refused at
once instead of hanging or streaming forever, and a file beyond the caller's size limit is refused before it is
read. Each reader turns :class:`FileRefused` into its own documented error type.
"""
from __future__ import annotations

import os
import stat
from typing import BinaryIO

__all__ = ["FileRefused", "open_regular", "read_regular"]


class FileRefused(ValueError):
    """A file refused before reading: ``path`` and the ``problem`` (e.g. "not a regular file (a FIFO)")."""

    def __init__(self, path: str, problem: str):
        super().__init__(f"{path}: {problem}")
        self.path, self.problem = path, problem


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a plain file"


def open_regular(path: str | os.PathLike, *, max_bytes: int, what: str = "file") -> BinaryIO:
    """A binary handle of ``path`` if it is a regular file of at most ``max_bytes`` bytes.

    Raises :class:`FileRefused` (not a regular file, too large) or the ``OSError`` of ``os.open``
    (``FileNotFoundError``, ``PermissionError``, ...) unchanged."""
    p = os.fspath(path)
    fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused(p, f"not a regular file ({_file_kind(st.st_mode)})")
        if st.st_size > max_bytes:
            raise FileRefused(p, f"{what} of {st.st_size} bytes is larger than the limit of {max_bytes} bytes")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_regular(path: str | os.PathLike, *, max_bytes: int, what: str = "file") -> bytes:
    """All bytes of a regular file of at most ``max_bytes`` (:func:`open_regular`; a file that grows past the
    limit while read is refused too)."""
    with open_regular(path, max_bytes=max_bytes, what=what) as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise FileRefused(os.fspath(path), f"{what} grew beyond the limit of {max_bytes} bytes while read")
    return data
