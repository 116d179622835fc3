"""Recording to MCAP (readable by Foxglove): the Omni pose stream, state and safety events.

Writes happen on a background thread; the control loop only enqueues. Each channel carries
its payload's JSON Schema (:mod:`server.protocol.recording`), so Foxglove shows typed fields.

A recording a client asks for (``record/start``) is created only in the configured recordings
directory (``files.recordings_dir``): its name is a plain file name (no directory part, no
``..``, not absolute, at most 200 characters of letters, digits, ``.``, ``_``, ``-``, ending in
``.mcap``); the file is created exclusively (never overwritten) and never through a symlink
(``O_EXCL | O_NOFOLLOW``, relative to the directory's descriptor).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import re
import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from server.protocol.recording import (
    TOPIC_EVENTS,
    TOPIC_POSE,
    TOPIC_STATE,
    channel_schemas,
    recorded_json,
    schema_bytes,
)

log = logging.getLogger(__name__)


class RecorderError(OSError):
    """The recording file cannot be created (exists, a symlink, no such directory...)."""


RECORDING_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,194}\.mcap")
"""What a client may name a recording: one plain file name in the recordings directory."""


def _create(directory: Path, name: str) -> Any:
    """A new file ``name`` in ``directory``: never overwrites, never follows a symlink (the
    name is opened relative to the directory's descriptor), never blocks."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_NONBLOCK
    try:
        dir_fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as e:
        raise RecorderError(f"{directory}: cannot open the directory ({e.strerror})") from None
    try:
        fd = os.open(name, flags, 0o644, dir_fd=dir_fd)
    except FileExistsError:
        raise RecorderError(f"{name}: already exists (recordings are never overwritten)") from None
    except OSError as e:
        raise RecorderError(f"{name}: cannot create ({e.strerror})") from None
    finally:
        os.close(dir_fd)
    return os.fdopen(fd, "wb")


def check_recording_name(name: str) -> str:
    """``name`` if a client may create it in the recordings directory.

    Raises:
        RecorderError: If it is not a plain ``.mcap`` file name (a directory part, ``..``,
            an absolute path, other characters).
    """
    if RECORDING_NAME.fullmatch(name) is None or ".." in name:
        raise RecorderError(
            f"{name[:60]!r}: a recording is a plain file name in the recordings directory "
            "(letters, digits, '.', '_', '-', ending in .mcap; no '/', no '..')"
        )
    return name


__all__ = [
    "MAX_QUEUED",
    "RECORDING_NAME",
    "TOPIC_EVENTS",
    "TOPIC_POSE",
    "TOPIC_STATE",
    "Recorder",
    "RecorderError",
    "check_recording_name",
]


MAX_QUEUED = 50_000
"""Messages waiting for the writer thread at most (about 40 s of poses and states): past it,
a slow disk drops messages, counted, instead of the server's memory growing."""


class Recorder:
    """An MCAP file being written; ``Recorder(path)`` creates ``path`` (local use: tests, the
    evaluation), ``Recorder.open`` a client's recording in the recordings directory.

    A write that fails (the disk full, the file system gone) stops the recording: ``failed``
    says why, and every later message is dropped, counted in ``dropped`` with those a full
    queue refused. It never raises to the caller, nor does :meth:`close`."""

    def __init__(self, path: Path):
        self.path = path
        self._file = _create(path.parent, path.name)
        self._writer = Writer(self._file)
        self._channels: dict[str, int] = {}
        try:
            self._writer.start(profile="", library="sher-teleop")
            for topic, (name, schema) in channel_schemas().items():
                schema_id = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=schema_bytes(schema)
                )
                self._channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_id
                )
        except OSError as e:  # Its header does not fit (the disk full): refused at once.
            with contextlib.suppress(OSError):
                self._file.close()
            raise RecorderError(f"{path.name}: cannot write ({e.strerror})") from None
        self.count = 0
        """Messages written."""
        self._refused = 0  # By write() (the caller's thread): a full queue, or after a failure.
        self._lost = 0  # By the writer thread: the failed write and those queued after it.
        self.failed: str | None = None
        """Why the recording stopped (the failed write's error), None while it is fine."""
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(MAX_QUEUED)
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, name: str | None, directory: str | Path = "recordings") -> Recorder:
        """A client's recording ``name`` (default ``sher-<date>-<time>.mcap``) in
        ``directory``, which is created if missing.

        Raises:
            RecorderError: If the name is not a plain file name, or the file exists or
                cannot be created.
        """
        if name is not None:
            check_recording_name(name)
        folder = Path(directory).absolute()  # Shown to clients, which do not share our cwd.
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RecorderError(f"{folder}: cannot create ({e.strerror})") from None
        if name is None:
            name = time.strftime("sher-%Y%m%d-%H%M%S.mcap")
            if (folder / name).exists():
                name = time.strftime("sher-%Y%m%d-%H%M%S-") + f"{time.time_ns() % 10**9:09d}.mcap"
        return cls(folder / name)

    def write(self, topic: str, payload: bytes | str | dict[str, Any], t_ns: int) -> None:
        if isinstance(payload, dict):
            payload = json.dumps(payload)
        if isinstance(payload, str):
            payload = payload.encode()
        if self.failed is not None:
            self._refused += 1
            return
        try:
            self._queue.put_nowait((topic, payload, t_ns))
        except queue.Full:
            self._refused += 1

    @property
    def dropped(self) -> int:
        """Messages not written: refused by a full queue, or lost to a failed write."""
        return self._refused + self._lost

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            if self.failed is not None:
                self._lost += 1
                continue
            topic, data, t_ns = item
            try:
                self._writer.add_message(
                    channel_id=self._channels[topic],
                    log_time=t_ns,
                    publish_time=t_ns,
                    data=recorded_json(data),
                )
            except Exception as e:  # ENOSPC, EIO, a file system gone: the recording stops.
                self._fail(e)
                self._lost += 1
                continue
            self.count += 1

    def _fail(self, e: BaseException) -> None:
        if self.failed is None:
            self.failed = f"{type(e).__name__}: {e}"[:300]
            log.warning("recording %s stopped: %s", self.path, self.failed)

    def close(self) -> None:
        """Write what is queued and finish the file (its summary and index); a file whose
        writes failed is closed as it is (readable up to its last whole chunk)."""
        self._queue.put(None)
        self._thread.join(timeout=5.0)
        try:
            if self.failed is None:
                self._writer.finish()
        except Exception as e:
            self._fail(e)
        finally:
            try:
                self._file.close()
            except OSError as e:  # Its last buffered bytes did not fit either.
                self._fail(e)
