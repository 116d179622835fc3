"""The bus's diagnostics: its counters (``<prefix>/bus/stats``), the JSON its replies are
written in, and the stats reply's payload."""

from __future__ import annotations

import json
import math
import threading
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

from server.loop.stats import HIST_BIN_MS

if TYPE_CHECKING:
    from server.app.bus import ZenohBus


@dataclass
class BusStats:
    """Counters of one bus (``<prefix>/bus/stats`` replies with these)."""

    poses_received: int = 0
    poses_accepted: int = 0
    liveliness_events: int = 0
    forces_sent: int = 0
    states_sent: int = 0
    events_recorded: int = 0
    commands: int = 0
    commands_failed: int = 0
    commands_repeated: int = 0
    """Queries with the request id of one already run (a client sent it again after a query
    that ended with no reply): answered with the first answer, not run again."""
    args_dropped: int = 0
    """Fail-safe commands (the E-STOP) applied with arguments dropped because they did not
    fit (each reply names them in ``dropped``)."""
    callback_errors: int = 0
    poses_shed: int = 0
    """Poses drained but not validated: older than the newest ``POSES_PER_TICK`` of their
    tick (also ``input.shed`` in the state; of the locked stream, also in ``input.missed``)."""
    poses_drained_max: int = 0
    """The most poses one tick drained."""
    pose_drain_capped: int = 0
    """Ticks that drained their ``POSES_DRAINED_PER_TICK`` and left poses in the ring. A run
    of them (more than 1024 poses waiting) lets Zenoh shed the ring's oldest; how many,
    zenoh-python's ring does not say: of the locked stream they are counted by their ``seq``
    (``input.missed``), of any other stream not at all."""


def dumps(obj: Any) -> bytes:
    """Compact JSON; NaN/inf (not JSON) become ``null`` instead of invalid tokens."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_finite_only(obj), separators=(",", ":"), allow_nan=False).encode()
    except TypeError:
        return json.dumps(obj, separators=(",", ":"), default=str).encode()


def _finite_only(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_only(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_only(v) for v in obj]
    return obj


def event_json(e: Any) -> dict[str, Any]:
    return {
        "seq": e.seq,
        "t": e.t,
        "from": e.from_state.name,
        "to": e.to_state.name,
        "cause": e.cause,
        "values": dict(e.values),
    }


def stats_payload(bus: ZenohBus) -> dict[str, Any]:
    """Counters; the loop's stage medians; run-long histograms (bins of ``hist_bin_ms``)
    of whole-tick time, lag and, with timing on, pose -> tick latency."""
    loop = bus.loop
    out: dict[str, Any] = {"v": 1, **asdict(bus.stats)}
    # With the counters: the cut a client compares its own count of sent poses with (the
    # ring keeps each sender's order, so every pose up to it was drained, shed or missed).
    newest = loop.arm.teleop_input.newest()
    out["pose_seq"] = None if newest is None else newest.seq
    out["tick"] = loop.tick_count
    # The bus's workers are there from the start (idle ones wait in a queue, no GIL).
    out["python_threads"] = sorted(t.name for t in threading.enumerate())
    out["t"] = loop.t
    out["stages_us_p50"] = loop.times.stage_p50_us()
    out["hist_bin_ms"] = HIST_BIN_MS
    out["tick_ms_hist"] = loop.times.tick_hist.sparse()
    if bus.driver is not None:
        out["lag_ms_hist"] = bus.driver.lag_hist.sparse()
        out["deadline_misses"] = bus.driver.misses
        out["dropped_ticks"] = bus.driver.dropped
        out["driver_ticks"] = bus.driver.ticks
    if bus.pose_to_tick_ms is not None:
        out["pose_to_tick_ms_hist"] = bus.pose_to_tick_ms.sparse()
    out["poll_ms_hist"] = bus.poll_ms.sparse()
    out["poll_cpu_ms_hist"] = bus.poll_cpu_ms.sparse()
    out["tick_cpu_ms_hist"] = loop.times.tick_cpu_hist.sparse()
    out["tick_wait_ms_hist"] = loop.times.tick_wait_hist.sparse()
    out["slow_ticks"] = list(loop.times.slow)
    out["gc_ms_hist"] = bus.gc_ms.sparse()
    return out


__all__ = ["BusStats", "dumps", "event_json", "stats_payload"]
