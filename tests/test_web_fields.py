"""The page's typed goal fields: text as typed, numbers once, refusals that name the part."""

from __future__ import annotations

import math

import numpy as np
import pytest

from web_ui.fields import FieldError, format_vector, parse_vector


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("0, 2, -0.5", (0.0, 2.0, -0.5)),
        ("-0.05 1e-1 .5", (-0.05, 0.1, 0.5)),
        ("-0.; +3; -12.34", (-0.0, 3.0, -12.34)),
        ("  1,2 ,  3  ", (1.0, 2.0, 3.0)),
    ],
)
def test_typed_numbers_parse_as_typed(text: str, want: tuple[float, ...]) -> None:
    got = parse_vector(text)
    assert got.tolist() == list(want)
    assert [math.copysign(1.0, x) for x in got] == [math.copysign(1.0, x) for x in want]


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("0, 1, -", "'-' is not a number"),
        ("0, 1", "3 numbers separated by commas, got 2"),
        ("0, 1, 2, 3", "got 4"),
        ("0, 1, nan", "'nan' is not a number"),
        ("0, 1, inf", "'inf' is not a number"),
        ("0, 1, 1_000", "'1_000' is not a number"),
        ("0, 1, 1e999", "'1e999' is out of range"),
        ("", "got 0"),
    ],
)
def test_text_that_is_not_three_numbers_is_refused_by_its_part(text: str, says: str) -> None:
    with pytest.raises(FieldError, match=r"^Position mm: ") as e:
        parse_vector(text, name="Position mm")
    assert says in str(e.value)


def test_a_shown_vector_reads_back_and_never_shows_minus_zero() -> None:
    v = np.array([-0.001, 2.345, -6.0])
    assert format_vector(v) == "0.00, 2.35, -6.00"
    assert parse_vector(format_vector(v)).tolist() == [0.0, 2.35, -6.0]
