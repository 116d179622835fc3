"""Property-based tests (hypothesis): every validator that sees outside data is total.

Each one returns its result or raises its own documented error for any input: never
another exception (OverflowError, RecursionError, UnicodeError, TypeError, ...).
"""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from server.control.paths import PathError, load_path_file
from server.protocol import (
    CommandError,
    PayloadError,
    decode_force,
    decode_pose,
    encode_force,
    encode_pose,
    parse_args,
)
from server.protocol.commands import REGISTRY, parse_command, parse_fail_safe
from server.teleop.teleop_config import ValidationConfig
from server.teleop.validation import PoseValidator, RejectedSample

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

huge_ints = st.integers(min_value=10**300, max_value=10**500) | st.integers(max_value=-(10**300))
numbers = (
    st.integers()
    | huge_ints
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([0, 1, -1, 2**63, 2**63 - 1, 2**64, 1e308, -0.0, 5e-324])
)
scalars = st.none() | st.booleans() | numbers | st.text(max_size=20)
json_values = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=20,
)


def _dumps(obj: Any) -> bytes:
    # Python's encoder writes NaN/Infinity tokens (not JSON): exactly what a hostile sender does.
    return json.dumps(obj).encode()


GOOD_POSE = json.loads(
    encode_pose(
        seq=5,
        t_ns=10,
        p_m=[0.0, 0.0, 0.0],
        q_wxyz=[1, 0, 0, 0],
        clutch=False,
        grip=False,
        force_seq=3,
    )
)
GOOD_FORCE = json.loads(encode_force(seq=5, f_N=[0.0, 0.1, 0.0], engaged=True))


def _mutations(good: dict[str, Any]) -> st.SearchStrategy[bytes]:
    keys = [*good.keys(), "buttons.clutch", "buttons.grip", "extra"]

    @st.composite
    def mutate(draw: st.DrawFn) -> bytes:
        obj = json.loads(json.dumps(good))
        for _ in range(draw(st.integers(1, 3))):
            key = draw(st.sampled_from(keys))
            value = draw(json_values)
            if key.startswith("buttons.") and isinstance(obj.get("buttons"), dict):
                obj["buttons"][key.split(".")[1]] = value
            elif draw(st.booleans()) and key in obj:
                del obj[key]
            else:
                obj[key] = value
        return _dumps(obj)

    return mutate()


raw_payloads = (
    st.binary(max_size=300)
    | st.text(max_size=300).map(str.encode)
    | json_values.map(_dumps)
    | st.integers(1, 5000).map(lambda n: b"[" * n)
    | st.integers(1, 5000).map(lambda n: b'{"v":' * n)
)


@SETTINGS
@given(raw_payloads | _mutations(GOOD_POSE))
def test_decode_pose_is_total(payload: bytes) -> None:
    try:
        decode_pose(payload)
    except PayloadError:
        pass


@SETTINGS
@given(raw_payloads | _mutations(GOOD_FORCE))
def test_decode_force_is_total(payload: bytes) -> None:
    try:
        decode_force(payload)
    except PayloadError:
        pass


@SETTINGS
@given(st.lists(raw_payloads | _mutations(GOOD_POSE), min_size=1, max_size=20))
def test_pose_validator_counts_every_refusal(payloads: list[bytes]) -> None:
    v = PoseValidator(ValidationConfig())
    refused = 0
    for k, p in enumerate(payloads):
        try:
            v.accept(p, k * 1e-3)
        except RejectedSample:
            refused += 1
    assert v.rejections.total == refused


command_names = st.sampled_from(sorted(REGISTRY)) | st.text(max_size=20) | json_values


@st.composite
def command_args(draw: st.DrawFn) -> Any:
    name = draw(st.sampled_from(sorted(REGISTRY)))
    keys = [*REGISTRY[name].args, "x"]
    args = {k: draw(json_values) for k in draw(st.lists(st.sampled_from(keys), max_size=4))}
    return name, args


@SETTINGS
@given(raw_payloads)
def test_parse_args_is_total(payload: bytes) -> None:
    try:
        assert isinstance(parse_args(payload), dict)
    except CommandError:
        pass


@SETTINGS
@given(command_args() | st.tuples(command_names, json_values))
def test_parse_command_is_total(case: tuple[Any, Any]) -> None:
    name, args = case
    try:
        parse_command(name, args)
    except CommandError:
        pass


@SETTINGS
@given(json_values | st.dictionaries(st.sampled_from(["reason", "by", "x"]), json_values))
def test_a_fail_safe_command_keeps_what_fits_and_names_what_it_dropped(args: Any) -> None:
    """The E-STOP's arguments: never an exception; what is kept parses on its own; an
    argument is dropped exactly when the full check refuses the arguments."""
    kept, dropped = parse_fail_safe("estop", args)
    assert set(kept) == set(REGISTRY["estop"].args)
    parse_command("estop", kept)  # What is kept fits.
    try:
        parsed = parse_command("estop", args)
    except CommandError:
        assert dropped
    else:
        assert dropped == "" and kept == parsed


@st.composite
def path_files(draw: st.DrawFn) -> bytes:
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return draw(raw_payloads)
    point = st.fixed_dictionaries({"p_eye_mm": json_values, "dir": json_values}) | json_values
    good = st.fixed_dictionaries(
        {
            "p_eye_mm": st.lists(numbers, min_size=3, max_size=3),
            "dir": st.lists(numbers, min_size=3, max_size=3),
        }
    )
    if kind == 1:
        return _dumps({"points": draw(st.lists(point | good, max_size=6))})
    if kind == 2:
        return _dumps(draw(json_values))
    return _dumps({"points": draw(st.lists(good, min_size=1, max_size=6)), "x": 1})


@SETTINGS
@given(path_files())
def test_load_path_file_is_total(content: bytes) -> None:
    fd, name = tempfile.mkstemp(suffix=".json")
    try:
        os.write(fd, content)
        os.close(fd)
        try:
            points = load_path_file(name)
        except PathError:
            return
        assert isinstance(points, tuple) and points
    finally:
        os.unlink(name)
