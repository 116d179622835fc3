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
        # Out of range: refused here, not a ZeroDivisionError or a solver error at start.
        (["loop.rate_hz=0"], "loop: rate_hz must be a finite number > 0, got 0.0"),
        (["loop.rate_hz=inf"], "loop: rate_hz must be a finite number > 0, got inf"),
        (["loop.rate_hz=nan"], "loop.rate_hz: NaN is not a value"),
        (["patient.drift_axis=[nan, 0, 0]"], "patient.drift_axis: NaN is not a value"),
        (["loop.sense_every=0"], "loop: sense_every must be an integer >= 1, got 0"),
        (["loop.rt_priority=100"], "loop: rt_priority must be 0 (none) to 99, got 100"),
        (["ui.port=99999"], "ui: port must be 1 to 65535, got 99999"),
        (["zenoh.lease_ms=0"], "zenoh: lease_ms must be an integer >= 1, got 0"),
        (["zenoh.prefix='sher/*'"], "zenoh: prefix must be a plain key expression"),
        (["ik.solver='nope'"], "ik: solver 'nope' is not installed: one of daqp"),
        (["ik.rcm_gain=2"], "ik: rcm_gain must be in (0, 1], got 2.0"),
        (["ik.shaping.max_speed_mm_s=-1"], "ik.shaping: max_speed_mm_s must be a finite number"),
        (["sim.substeps=-1"], "sim: substeps must be a finite number >= 0, got -1"),
        (["sim.tissue.retina_stiffness_N_m=-3"], "sim.tissue: retina_stiffness_N_m must be"),
        # The physics must advance by the tick: 1 ms steps cannot make a 3.33 ms period.
        (["loop.rate_hz=300"], "sim.timestep_s × sim.substeps (0.001 s × 3) must be the"),
        (["loop.rate_hz=500", "sim.substeps=1"], "would run at 0.5× the loop's time"),
    ],
)
def test_bad_overrides_are_refused_with_where_and_why(sets: list[str], fragment: str) -> None:
    with pytest.raises(ConfigError) as e:
        load_config(None, sets)
    assert fragment in str(e.value)


@pytest.mark.parametrize("setting", ["loop.rate_hz=true", "loop.rate_hz=0", "ik.solver='nope'"])
def test_the_server_exits_2_on_a_bad_override(setting: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "server", "--no-ui", "--set", setting],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "configuration error: " + setting.split(".")[0] in r.stderr
    assert "Traceback" not in r.stderr


def test_the_server_refuses_a_duration_that_is_not_seconds() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "server", "--no-ui", "--no-zenoh", "--duration", "nan"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "'nan' is not a number of seconds > 0" in r.stderr
