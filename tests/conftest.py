"""Helpers shared by the test modules (free ports and server processes are in
``server.pytest_plugin``, which users' own tests get too)."""

from __future__ import annotations

import os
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
    """``what`` needs something this machine does not give (SCHED_FIFO, network namespaces):
    a skip that says why, except under CI (``.ci/run`` sets ``CI``), which runs as root on a
    machine that has them, so there the test must run and its absence is a failure."""
    if os.environ.get("CI"):
        pytest.fail(f"{what} cannot be tested here: {why}")
    pytest.skip(f"{what} needs it: {why}")
