"""The configuration tree: overrides from TOML and ``--set`` are type-checked field by field."""

from __future__ import annotations

import subprocess
import sys

import pytest

from server.config import ConfigError, ServerConfig, load_config


def test_overrides_are_converted_to_the_field_types() -> None:
    c = load_config(None, ["loop.rate_hz=500", "patient.drift_axis=[1, 0, 0]", "ui.port=9000"])
    assert c.loop.rate_hz == 500.0 and type(c.loop.rate_hz) is float
    assert c.patient.drift_axis == (1.0, 0.0, 0.0) and type(c.patient.drift_axis) is tuple
    assert c.ui.port == 9000
    assert ServerConfig().loop.rate_hz != 500.0  # The defaults are untouched.


@pytest.mark.parametrize(
    ("sets", "fragment"),
    [
        (["loop.rate_hz=true"], "loop.rate_hz: Expected `float`, got `bool`"),
        (["loop.rate_hz='fast'"], "loop.rate_hz: Expected `float`, got `str`"),
        (["ui.port=80.5"], "ui.port: Expected `int`, got `float`"),
        (["patient.drift_axis=[1, 0]"], "patient.drift_axis: Expected `array` of length 3"),
        (["zenoh.listen=[1]"], "zenoh.listen: Expected `str`, got `int`"),
        (["loop.nope=1"], "unknown configuration key 'loop.nope'"),
        (["loop=3"], "loop must be a table"),
    ],
)
def test_bad_overrides_are_refused_with_where_and_why(sets: list[str], fragment: str) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(None, sets)
    assert fragment in str(e.value)


def test_the_server_exits_2_on_a_bad_override() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "server", "--no-ui", "--set", "loop.rate_hz=true"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "loop.rate_hz" in r.stderr + r.stdout
