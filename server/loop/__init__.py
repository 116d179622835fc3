"""The control loop, split by concept.

- ``control.py``: ``ControlLoop``, the tick and the command appliers;
- ``trajectory.py``: the path-following input source;
- ``snapshot.py``: ``Snapshot``, ``TickRecord`` and the wire ``State`` built from them;
- ``stats.py``: whole-tick and per-stage timing;
- ``driver.py``: ``RealtimeDriver`` (wall-clock pacing, catch-up, real-time scheduling).
"""

from server.loop.control import ControlLoop, LoopIO
from server.loop.driver import RealtimeDriver, request_realtime, tune_gc
from server.loop.snapshot import Snapshot, TickRecord, to_state
from server.loop.stats import STAGES, TickTimes

__all__ = [
    "STAGES",
    "ControlLoop",
    "LoopIO",
    "RealtimeDriver",
    "Snapshot",
    "TickRecord",
    "TickTimes",
    "request_realtime",
    "to_state",
    "tune_gc",
]
