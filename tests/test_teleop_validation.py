"""Pose validation: every kind of bad payload is refused and counted."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from server.protocol import PayloadFault, encode_pose
from server.teleop.teleop_config import ValidationConfig, WorkspaceConfig
from server.teleop.validation import (
    PoseValidator,
    RejectedSample,
    RejectionCounter,
    RejectReason,
    parse_pose_payload,
)

WS = WorkspaceConfig()


def good(**overrides: Any) -> dict[str, Any]:
    obj: dict[str, Any] = {
        "v": 1,
        "seq": 10,
        "t_ns": 123,
        "p_m": [0.01, -0.02, 0.005],
        "q_wxyz": [1.0, 0.0, 0.0, 0.0],
        "buttons": {"clutch": False, "grip": True},
    }
    obj.update(overrides)
    return obj


def parse(payload: bytes | str, *, last_seq: int | None = 9, last_p_m: Any = (0.01, -0.02, 0.005)):
    return parse_pose_payload(
        payload,
        last_seq=last_seq,
        last_p_m=last_p_m,
        workspace=WS,
        max_jump_m=0.010,
        max_seq_gap=1000,
    )


def test_good_payload_accepted() -> None:
    s = parse(
        encode_pose(
            seq=10,
            t_ns=5,
            p_m=[0.0, 0.01, 0.0],
            q_wxyz=[0.0, 0.0, 0.0, 2.0 / 2],
            clutch=True,
            grip=False,
        ),
        last_p_m=None,
    )
    assert s.seq == 10 and s.t_ns == 5 and s.clutch and not s.grip
    np.testing.assert_allclose(s.p_m, [0.0, 0.01, 0.0])
    np.testing.assert_allclose(s.q_wxyz, [0, 0, 0, 1])


def test_quaternion_within_tolerance_is_normalized() -> None:
    s = parse(json.dumps(good(q_wxyz=[1.0005, 0.0, 0.0, 0.0])))
    assert np.linalg.norm(s.q_wxyz) == pytest.approx(1.0, abs=1e-12)


BAD_PAYLOADS: list[tuple[str, bytes | str, RejectReason]] = [
    ("not json", b"{not json", RejectReason.MALFORMED),
    ("not utf-8", b"\xff\xfe\x00", RejectReason.MALFORMED),
    ("json array", b"[1, 2, 3]", RejectReason.MALFORMED),
    ("too large", json.dumps(good(pad="x" * 2000)), RejectReason.MALFORMED),
    ("empty", b"", RejectReason.MALFORMED),
    (
        "no version",
        json.dumps({k: v for k, v in good().items() if k != "v"}),
        RejectReason.BAD_VERSION,
    ),
    ("version 4", json.dumps(good(v=4)), RejectReason.BAD_VERSION),
    ("v2 without force_seq", json.dumps(good(v=2)), RejectReason.MISSING_FIELD),
    ("v1 with force_seq", json.dumps(good(force_seq=3)), RejectReason.UNEXPECTED_FIELD),
    ("v2 force_seq negative", json.dumps(good(v=2, force_seq=-1)), RejectReason.WRONG_TYPE),
    ("v2 force_seq float", json.dumps(good(v=2, force_seq=1.5)), RejectReason.WRONG_TYPE),
    ("v2 force_seq 400 digits", json.dumps(good(v=2, force_seq=10**400)), RejectReason.WRONG_TYPE),
    ("version as string", json.dumps(good(v="1")), RejectReason.BAD_VERSION),
    ("version as bool", json.dumps(good(v=True)), RejectReason.BAD_VERSION),
    (
        "missing seq",
        json.dumps({k: v for k, v in good().items() if k != "seq"}),
        RejectReason.MISSING_FIELD,
    ),
    ("missing grip", json.dumps(good(buttons={"clutch": False})), RejectReason.MISSING_FIELD),
    ("extra field", json.dumps(good(extra=1)), RejectReason.UNEXPECTED_FIELD),
    (
        "extra button",
        json.dumps(good(buttons={"clutch": False, "grip": False, "x": 1})),
        RejectReason.UNEXPECTED_FIELD,
    ),
    ("seq as string", json.dumps(good(seq="10")), RejectReason.WRONG_TYPE),
    ("seq as bool", json.dumps(good(seq=True)), RejectReason.WRONG_TYPE),
    ("seq as float", json.dumps(good(seq=10.0)), RejectReason.WRONG_TYPE),
    ("negative seq", json.dumps(good(seq=-1)), RejectReason.WRONG_TYPE),
    ("t_ns as float", json.dumps(good(t_ns=1.5)), RejectReason.WRONG_TYPE),
    ("p_m too short", json.dumps(good(p_m=[0.0, 0.0])), RejectReason.WRONG_TYPE),
    ("p_m strings", json.dumps(good(p_m=["0", "0", "0"])), RejectReason.WRONG_TYPE),
    ("p_m bools", json.dumps(good(p_m=[True, False, True])), RejectReason.WRONG_TYPE),
    ("q_wxyz object", json.dumps(good(q_wxyz={"w": 1})), RejectReason.WRONG_TYPE),
    ("buttons list", json.dumps(good(buttons=[True, False])), RejectReason.WRONG_TYPE),
    (
        "clutch as int",
        json.dumps(good(buttons={"clutch": 1, "grip": False})),
        RejectReason.WRONG_TYPE,
    ),
    ("NaN position", json.dumps(good(p_m=[float("nan"), 0.0, 0.0])), RejectReason.NON_FINITE),
    ("inf quaternion", json.dumps(good(q_wxyz=[float("inf"), 0, 0, 0])), RejectReason.NON_FINITE),
    (
        "overflow to inf",
        '{"v":1,"seq":10,"t_ns":1,"p_m":[1e999,0,0],"q_wxyz":[1,0,0,0],'
        '"buttons":{"clutch":false,"grip":false}}',
        RejectReason.NON_FINITE,
    ),
    (
        "zero quaternion",
        json.dumps(good(q_wxyz=[0.0, 0.0, 0.0, 0.0])),
        RejectReason.NON_UNIT_QUATERNION,
    ),
    (
        "long quaternion",
        json.dumps(good(q_wxyz=[1.0, 0.1, 0.0, 0.0])),
        RejectReason.NON_UNIT_QUATERNION,
    ),
    ("outside x", json.dumps(good(p_m=[0.101, 0.0, 0.0])), RejectReason.OUT_OF_WORKSPACE),
    ("outside z", json.dumps(good(p_m=[0.0, 0.0, -0.056])), RejectReason.OUT_OF_WORKSPACE),
    ("repeated seq", json.dumps(good(seq=9)), RejectReason.SEQ_NOT_INCREASING),
    ("backwards seq", json.dumps(good(seq=3)), RejectReason.SEQ_NOT_INCREASING),
    ("jump 15 mm", json.dumps(good(p_m=[0.025, -0.02, 0.005])), RejectReason.JUMP),
    ("seq 2^62", json.dumps(good(seq=2**62)), RejectReason.SEQ_GAP),
    ("v3 without session", json.dumps(good(v=3, force_seq=None)), RejectReason.MISSING_FIELD),
    (
        "v3 session not hex",
        json.dumps(good(v=3, force_seq=None, session="../x")),
        RejectReason.WRONG_TYPE,
    ),
    (
        "v2 with session",
        json.dumps(good(v=2, force_seq=None, session="0123abcd")),
        RejectReason.UNEXPECTED_FIELD,
    ),
]


@pytest.mark.parametrize(
    ("name", "payload", "reason"), BAD_PAYLOADS, ids=[b[0] for b in BAD_PAYLOADS]
)
def test_bad_payload_refused_with_reason(
    name: str, payload: bytes | str, reason: RejectReason
) -> None:
    with pytest.raises(RejectedSample) as info:
        parse(payload)
    assert info.value.reason is reason, f"{name}: {info.value}"


def test_every_reason_is_exercised_and_payload_faults_map() -> None:
    assert {b[2] for b in BAD_PAYLOADS} == set(RejectReason)
    for fault in PayloadFault:
        assert RejectReason(fault.value).value == fault.value


def test_jump_bound_grows_with_sequence_gap() -> None:
    payload = json.dumps(good(seq=11, p_m=[0.025, -0.02, 0.005]))  # 15 mm in 2 steps: allowed
    assert parse(payload, last_seq=9).seq == 11


def test_validator_counts_rejections_and_raises_alarm() -> None:
    v = PoseValidator(ValidationConfig(alarm_count=5, alarm_window_s=1.0))
    t = 0.0
    for seq in (7, 8, 9):  # the bad payloads carry seq 10 or compare against 9
        v.accept(json.dumps(good(seq=seq)), t)
        t += 0.001
    for _, payload, _ in BAD_PAYLOADS:
        with pytest.raises(RejectedSample):
            v.accept(payload, t)
        t += 0.001
    counts = v.rejections.counts
    assert v.rejections.total == len(BAD_PAYLOADS)
    assert counts[RejectReason.WRONG_TYPE] == sum(
        b[2] is RejectReason.WRONG_TYPE for b in BAD_PAYLOADS
    )
    assert v.input_alarm(t)
    # The alarm clears once the window has passed without refusals.
    assert not v.input_alarm(t + 1.01)
    assert v.rejections.total == len(BAD_PAYLOADS)


def test_counter_window() -> None:
    c = RejectionCounter(window_s=1.0, alarm_count=3)
    for i in range(4):
        c.record(RejectReason.JUMP, 0.1 * i)
    assert c.sustained(0.35) and c.recent(0.35) == 4
    assert c.recent(1.15) == 2 and not c.sustained(1.15)


def test_restarted_bridge_accepted_after_silence() -> None:
    v = PoseValidator()
    v.accept(json.dumps(good(seq=500)), 0.0)
    with pytest.raises(RejectedSample):
        v.accept(json.dumps(good(seq=0)), 0.1)
    assert v.accept(json.dumps(good(seq=0)), 0.5).seq == 0


def test_accepted_sample_state_not_updated_by_rejections() -> None:
    v = PoseValidator()
    v.accept(json.dumps(good(seq=1)), 0.0)
    with pytest.raises(RejectedSample):
        v.accept(json.dumps(good(seq=2, p_m=[0.05, -0.02, 0.005])), 0.001)
    assert v.last_sample is not None and v.last_sample.seq == 1
    assert v.accept(json.dumps(good(seq=3)), 0.002).seq == 3
