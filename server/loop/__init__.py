"""The control loop, split by concept.

- ``control.py``: ``ControlLoop``, the tick's pipeline over the arms' controllers;
- ``appliers.py``: the command appliers;
- ``outputs.py``: the snapshot and the per-tick record, built from the stages' results;
- ``snapshot.py``: ``Snapshot``, ``TickRecord`` and the wire ``State`` built from them;
- ``loop_io.py``: ``LoopIO``, what connects a loop to the bus;
- ``stats.py``: whole-tick and per-stage timing;
- ``driver.py``: ``RealtimeDriver`` (wall-clock pacing, catch-up, real-time scheduling).
"""

from server.loop.control import ControlLoop
from server.loop.driver import RealtimeDriver, request_realtime, tune_gc
from server.loop.loop_io import LoopIO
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
