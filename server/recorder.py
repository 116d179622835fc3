"""Recording to MCAP (readable by Foxglove): the Omni pose stream, state and safety events.

Writes happen on a background thread; the control loop only enqueues. Each channel carries
its payload's JSON Schema (:mod:`server.protocol.recording`), so Foxglove shows typed fields.
"""

from __future__ import annotations

import json
import os
import queue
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


class RecorderError(OSError):
    """The recording file cannot be created (exists, a symlink, no such directory...)."""


def _create(path: Path) -> Any:
    """A new file at ``path``: never overwrites, never follows a symlink, never blocks."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_NONBLOCK
    try:
        fd = os.open(path, flags, 0o644)
    except FileExistsError:
        raise RecorderError(f"{path}: already exists (recordings are never overwritten)") from None
    except OSError as e:
        raise RecorderError(f"{path}: cannot create ({e.strerror})") from None
    return os.fdopen(fd, "wb")


__all__ = ["TOPIC_EVENTS", "TOPIC_POSE", "TOPIC_STATE", "Recorder", "RecorderError"]


class Recorder:
    def __init__(self, path: Path):
        self.path = path
        self._file = _create(path)
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="sher-teleop")
        self._channels: dict[str, int] = {}
        for topic, (name, schema) in channel_schemas().items():
            schema_id = self._writer.register_schema(
                name=name, encoding="jsonschema", data=schema_bytes(schema)
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_id
            )
        self._queue: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        self.count = 0

    @classmethod
    def open(cls, path: str | Path | None) -> Recorder:
        if path is None:
            try:
                Path("recordings").mkdir(exist_ok=True)
            except OSError as e:
                raise RecorderError(f"recordings/: cannot create ({e.strerror})") from None
            path = Path("recordings") / time.strftime("sher-%Y%m%d-%H%M%S.mcap")
        return cls(Path(path).absolute())  # Shown to clients, which do not share our cwd.

    def write(self, topic: str, payload: bytes | str | dict[str, Any], t_ns: int) -> None:
        if isinstance(payload, dict):
            payload = json.dumps(payload)
        if isinstance(payload, str):
            payload = payload.encode()
        self._queue.put((topic, payload, t_ns))

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            topic, data, t_ns = item
            self._writer.add_message(
                channel_id=self._channels[topic],
                log_time=t_ns,
                publish_time=t_ns,
                data=recorded_json(data),
            )
            self.count += 1

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=5.0)
        self._writer.finish()
        self._file.close()
