"""What a :class:`~server.client.SherClient` raises, all under :class:`SherError`."""

from __future__ import annotations

from server.protocol import State


class SherError(Exception):
    """Anything the client reports about the server or the robot."""


class CommandRefused(SherError):
    """The server answered ``{"ok": false}``: the command was not applied.

    Attributes:
        command: The command's wire name (``goal``, ``trajectory/start``...).
        reason: The server's reason, verbatim (``E-STOP is active: reset first``).
    """

    def __init__(self, command: str, reason: str) -> None:
        super().__init__(f"{command} refused: {reason}")
        self.command = command
        self.reason = reason


class ServerTimeout(SherError, TimeoutError):
    """No server answered in time: not reachable, no state stream, or a command unanswered.

    Attributes:
        endpoint: The Zenoh endpoint the client connects to.
    """

    def __init__(self, endpoint: str, message: str) -> None:
        super().__init__(message)
        self.endpoint = endpoint


class WaitTimeout(SherError, TimeoutError):
    """A wait's condition did not hold within its timeout (the server kept answering).

    Attributes:
        state: The newest state when the wait gave up.
    """

    def __init__(self, message: str, state: State) -> None:
        super().__init__(message)
        self.state = state


class MotionHalted(SherError):
    """The safety monitor stopped motion (HALT or E-STOP) while waiting for it to finish.

    Attributes:
        state: The state that showed the stop (``state.safety`` says why).
    """

    def __init__(self, message: str, state: State) -> None:
        super().__init__(message)
        self.state = state


__all__ = ["CommandRefused", "MotionHalted", "ServerTimeout", "SherError", "WaitTimeout"]
