"""Reading a file named by outside data (a command, a config, a CLI flag) without trusting it:
regular files only, opened without blocking (a FIFO or a device would block the reader, or
never end), and at most a given size, every failure one :class:`FileRefused` naming the file."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path


class FileRefused(ValueError):
    """The file is missing, not a regular file, too large, unreadable or not JSON."""


def read_bounded(path: str | Path, max_bytes: int) -> bytes:
    """The whole file, if it is a regular file of at most ``max_bytes``.

    Raises:
        FileRefused: Otherwise (refused unread when its size is over the limit).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise FileRefused(f"{path}: no such file") from None
    except OSError as e:
        raise FileRefused(f"{path}: cannot open ({e.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefused(f"{path}: not a regular file")
        if info.st_size > max_bytes:
            raise FileRefused(f"{path}: {info.st_size} bytes > {max_bytes}")
        with os.fdopen(fd, "rb") as f:
            fd = -1
            raw = f.read(max_bytes + 1)
    except OSError as e:
        raise FileRefused(f"{path}: cannot read ({e.strerror})") from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(raw) > max_bytes:  # It grew since the fstat.
        raise FileRefused(f"{path}: more than {max_bytes} bytes")
    return raw


def read_json_file(path: str | Path, max_bytes: int) -> object:
    """The JSON value of a file read by :func:`read_bounded`.

    Raises:
        FileRefused: If the file is refused, or is not UTF-8 JSON (deep nesting and
            Python's integer digit limit included).
    """
    raw = read_bounded(path, max_bytes)
    try:
        return json.loads(raw.decode("utf-8"))
    except (ValueError, RecursionError) as e:  # Decode errors, digit limits, deep nesting.
        raise FileRefused(f"{path}: not JSON ({str(e)[:100]})") from None


__all__ = ["FileRefused", "read_bounded", "read_json_file"]
