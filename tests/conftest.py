"""Helpers shared by the test modules (free ports and server processes are in
``server.pytest_plugin``, which users' own tests get too)."""

from __future__ import annotations

from typing import Any

import pytest

from server.loop import ControlLoop
from server.protocol import encode_pose


def offer_device_pose(loop: ControlLoop, device: Any, seq: int, **fields: Any) -> bool:
    """Offer ``device``'s reading at the loop's time as one Omni pose payload, as the bus
    would (``fields``: ``force_seq``, ``version``); True if the loop accepted it."""
    p, q, b = device.read(loop.t)
    payload = encode_pose(
        seq=seq,
        t_ns=int(loop.t * 1e9),
        p_m=p.tolist(),
        q_wxyz=q.tolist(),
        clutch=b.clutch,
        grip=b.grip,
        **fields,
    )
    return loop.offer_pose(payload)


def cannot_test_here(what: str, why: str) -> None:
    """``what`` needs something this machine does not give (SCHED_FIFO, a lower nice value,
    the CPU latency bound, network namespaces): a failure that says what is missing and how
    to get it, never a silent pass or a skip. ``make test`` runs as root, as ``.ci/run``
    does; a missing capability is a clear error, not a reason to test less."""
    pytest.fail(
        f"{what} cannot be tested here: {why} (run the tests as root, or with CAP_SYS_NICE "
        "and CAP_NET_ADMIN)"
    )
