"""Scripted sessions: a Python client and the ``sherctl`` command line for a running server.

::

    from server.client import SherClient

    with SherClient("tcp/127.0.0.1:7447") as sher:
        sher.reset()
        sher.trajectory("arc")
        final = sher.wait_reached(tol_mm=0.05, timeout=120)

See :class:`SherClient`, ``python -m server.client --help`` and ``docs/scripting.md``.
"""

from server.client.errors import (
    CommandRefused,
    MotionHalted,
    ServerTimeout,
    SherError,
    WaitTimeout,
)
from server.client.sher_client import (
    COMMAND_METHODS,
    DEFAULT_TIMEOUT_S,
    Mode,
    Point,
    SherClient,
    StateStream,
    Subscription,
    tip_error_mm,
)
from server.protocol import CommandError, State

__all__ = [
    "COMMAND_METHODS",
    "DEFAULT_TIMEOUT_S",
    "CommandError",
    "CommandRefused",
    "Mode",
    "MotionHalted",
    "Point",
    "ServerTimeout",
    "SherClient",
    "SherError",
    "State",
    "StateStream",
    "Subscription",
    "WaitTimeout",
    "tip_error_mm",
]
