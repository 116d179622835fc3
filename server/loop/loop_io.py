"""What connects a loop to the outside: the Zenoh bus adapter (``server/app/bus.py``) or a
test's recorder."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from server.loop.snapshot import Snapshot


class LoopIO(Protocol):
    """What connects a loop to the outside (the Zenoh bus); every call is in the tick."""

    def poll(self) -> None:
        """Start of the tick: hand in new poses, liveliness changes and commands."""
        ...

    def feedback(self, f_N: np.ndarray, active: bool) -> None:
        """Each omni tick: the force for the haptic device."""
        ...

    def publish(self, snapshot: Snapshot) -> None:
        """Each snapshot tick: the state for everyone else."""
        ...


__all__ = ["LoopIO"]
