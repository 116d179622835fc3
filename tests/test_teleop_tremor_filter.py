"""Tremor filter: attenuation measured on sinusoids, delay, reset, design cross-check."""

from __future__ import annotations

import numpy as np
import pytest

from server.teleop.teleop_config import TremorFilterConfig
from server.teleop.tremor_filter import TremorFilter, cheby2_lowpass_sos

FS_HZ = 1000.0
SETTLE_S = 2.0
MEASURE_S = 2.0  # whole periods of every test frequency


def measure_gain_and_lag(f_hz: float) -> tuple[float, float]:
    """Feed a 3-axis sinusoid; return (attenuation dB, phase lag s) after the transient."""
    flt = TremorFilter(TremorFilterConfig(sample_rate_hz=FS_HZ))
    amplitude_m = 1e-3
    phases = np.array([0.0, 1.0, 2.0])
    n_settle, n_measure = int(SETTLE_S * FS_HZ), int(MEASURE_S * FS_HZ)
    t = np.arange(n_settle + n_measure) / FS_HZ
    x = amplitude_m * np.sin(2 * np.pi * f_hz * t[:, None] + phases)
    y = np.array([flt.step(xi) for xi in x])[n_settle:]
    tm = t[n_settle:]
    # Least-squares fit y = a sin(wt + phi) + b cos(wt + phi) per axis.
    basis = np.stack(
        [
            np.sin(2 * np.pi * f_hz * tm[:, None] + phases),
            np.cos(2 * np.pi * f_hz * tm[:, None] + phases),
        ]
    )
    a = np.sum(basis[0] * y, axis=0) / np.sum(basis[0] ** 2, axis=0)
    b = np.sum(basis[1] * y, axis=0) / np.sum(basis[1] ** 2, axis=0)
    gain = np.hypot(a, b) / amplitude_m
    lag_s = -np.arctan2(b, a) / (2 * np.pi * f_hz)
    return float(-20 * np.log10(gain.mean())), float(lag_s.mean())


@pytest.mark.parametrize("f_hz", [6.0, 8.0, 10.0, 12.0, 16.0])
def test_tremor_band_attenuated_at_least_15_dB(f_hz: float) -> None:
    attenuation_dB, _ = measure_gain_and_lag(f_hz)
    print(f"{f_hz:4.0f} Hz: {attenuation_dB:.1f} dB")
    assert attenuation_dB >= 15.0


def test_voluntary_motion_passes_within_1_dB() -> None:
    attenuation_dB, lag_s = measure_gain_and_lag(1.0)
    flt = TremorFilter()
    print(
        f"1 Hz: {attenuation_dB:.3f} dB, lag {lag_s * 1e3:.1f} ms, "
        f"group delay {flt.group_delay_ms(1.0):.1f} ms"
    )
    assert abs(attenuation_dB) <= 1.0
    # Measured phase lag agrees with the reported group delay at this low frequency.
    assert lag_s * 1e3 == pytest.approx(flt.group_delay_ms(1.0), rel=0.1)
    assert flt.group_delay_ms(1.0) < 100.0  # inside the "felt as good" latency budget


def test_design_response_over_the_whole_band() -> None:
    flt = TremorFilter()
    assert np.min(flt.attenuation_dB(np.linspace(6.0, 16.0, 201))) >= 15.0
    assert np.min(flt.attenuation_dB(np.linspace(6.0, 499.0, 2000))) >= 19.9
    assert np.max(np.abs(flt.attenuation_dB(np.linspace(0.0, 2.0, 41)))) <= 0.1


def test_reset_settles_on_a_value_without_transient() -> None:
    flt = TremorFilter()
    x0 = np.array([0.01, -0.02, 0.03])
    flt.reset(x0)
    for _ in range(50):
        np.testing.assert_allclose(flt.step(x0), x0, atol=1e-15)
    # An unprimed filter primes on its first sample.
    flt.reset()
    x1 = np.array([-0.05, 0.0, 0.01])
    np.testing.assert_allclose(flt.step(x1), x1, atol=1e-15)


def test_disabled_filter_passes_through() -> None:
    flt = TremorFilter(TremorFilterConfig(enabled=False))
    x = np.array([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(flt.step(x), x)
    assert flt.group_delay_ms(1.0) == 0.0


def test_odd_order_refused() -> None:
    with pytest.raises(ValueError, match="even"):
        TremorFilterConfig(order=3)
    with pytest.raises(ValueError, match="even"):
        cheby2_lowpass_sos(3, 6.0, 20.0, 1000.0)


def test_design_matches_scipy() -> None:
    from scipy import signal

    for order, edge_hz, att_dB in [(2, 6.0, 20.0), (4, 6.0, 20.0), (6, 5.0, 30.0)]:
        ours = cheby2_lowpass_sos(order, edge_hz, att_dB, FS_HZ)
        ref = signal.cheby2(order, att_dB, edge_hz, fs=FS_HZ, output="sos")
        f = np.array([0.5, 1.0, 3.0, 6.0, 10.0, 100.0])
        _, h_ref = signal.sosfreqz(ref, worN=f, fs=FS_HZ)
        flt = TremorFilter(
            TremorFilterConfig(
                order=order, stopband_edge_hz=edge_hz, stopband_attenuation_dB=att_dB
            )
        )
        np.testing.assert_allclose(flt.frequency_response(f), h_ref, atol=1e-9)
        assert ours.shape == (order // 2, 6)
