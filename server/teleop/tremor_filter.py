"""Tremor filter: a Chebyshev type II (inverse Chebyshev) low-pass, by hand in numpy.

Physiological tremor lies at 8-12 Hz while voluntary motion stays below
2 Hz. A type II Chebyshev low-pass is maximally flat in the passband and
guarantees a floor of attenuation from the stopband edge upward, which is
exactly the shape of the requirement (>= 15 dB over 6-16 Hz, <= 1 dB at 1 Hz).
For the same stopband it has much less low-frequency group delay than a
Butterworth low-pass (about 59 ms vs >= 100 ms at 1 Hz here).

Design (even order n, stopband edge f_s, stopband attenuation A dB, rate F):

* analog prototype: eps = 1 / sqrt(10^(A/10) - 1), mu = asinh(1/eps) / n,
  theta_k = pi (2k - 1) / (2n); poles p_k = w_s / (-sinh(mu) sin theta_k
  + j cosh(mu) cos theta_k), zeros z_k = j w_s / cos theta_k, with the
  edge pre-warped, w_s = 2 F tan(pi f_s / F);
* bilinear transform s -> 2F (1 - z^-1) / (1 + z^-1) of each conjugate
  pole/zero pair into one biquad, scaled to unit gain at DC;
* run as a cascade of direct-form II transposed sections, one state per
  vector component.

Defaults (order 4, 6 Hz, 20 dB at 1 kHz): >= 20 dB from 6 Hz up, < 0.01 dB
at 1 Hz, group delay ~59 ms at 1 Hz.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .config import TremorFilterConfig


def cheby2_lowpass_sos(
    order: int, stopband_edge_hz: float, stopband_attenuation_dB: float, sample_rate_hz: float
) -> np.ndarray:
    """Second-order sections of a digital Chebyshev II low-pass.

    Returns:
        Array (order/2, 6) of rows ``[b0, b1, b2, 1, a1, a2]`` (scipy's layout),
        each section with unit DC gain.

    Raises:
        ValueError: If the order is odd or below 2, or the edge is not below Nyquist.
    """
    if order < 2 or order % 2:
        raise ValueError(f"order must be even and >= 2, got {order}")
    if not 0 < stopband_edge_hz < sample_rate_hz / 2:
        raise ValueError("stopband edge must lie between 0 and the Nyquist frequency")
    fs2 = 2.0 * sample_rate_hz
    w_s = fs2 * math.tan(math.pi * stopband_edge_hz / sample_rate_hz)
    eps = 1.0 / math.sqrt(10.0 ** (stopband_attenuation_dB / 10.0) - 1.0)
    mu = math.asinh(1.0 / eps) / order
    sections = []
    for k in range(1, order // 2 + 1):
        theta = math.pi * (2 * k - 1) / (2 * order)
        pole = w_s / complex(-math.sinh(mu) * math.sin(theta), math.cosh(mu) * math.cos(theta))
        zero = complex(0.0, w_s / math.cos(theta))
        pd = (fs2 + pole) / (fs2 - pole)
        zd = (fs2 + zero) / (fs2 - zero)
        b = np.array([1.0, -2.0 * zd.real, abs(zd) ** 2])
        a = np.array([1.0, -2.0 * pd.real, abs(pd) ** 2])
        sections.append(np.concatenate([b * (a.sum() / b.sum()), a]))
    return np.array(sections)


def _poly_at(c: np.ndarray, zinv: np.ndarray) -> np.ndarray:
    return c[..., 0, None] + c[..., 1, None] * zinv + c[..., 2, None] * zinv**2


class TremorFilter:
    """Vector-valued tremor low-pass stepped once per device sample.

    The first sample after construction or ``reset()`` primes the filter at
    steady state on that sample, so engaging never starts with a transient.

    Args:
        config: Design parameters; ``enabled=False`` passes samples through.
        dim: Length of the filtered vectors.
    """

    def __init__(self, config: TremorFilterConfig | None = None, *, dim: int = 3) -> None:
        self.config = config or TremorFilterConfig()
        self.dim = dim
        c = self.config
        self.sos = (
            cheby2_lowpass_sos(
                c.order, c.stopband_edge_hz, c.stopband_attenuation_dB, c.sample_rate_hz
            )
            if c.enabled
            else np.empty((0, 6))
        )
        self._state = np.zeros((len(self.sos), 2, dim))
        self._primed = False

    def reset(self, x: npt.ArrayLike | None = None) -> None:
        """Clear the state; with ``x``, settle at steady state on ``x`` at once."""
        self._primed = False
        if x is not None:
            self._prime(np.asarray(x, dtype=float))

    def _prime(self, x: np.ndarray) -> None:
        # Unit-DC-gain sections at rest on x: s2 = (b2 - a2) x, s1 = (b1 - a1) x + s2.
        for i, (_, b1, b2, _, a1, a2) in enumerate(self.sos):
            self._state[i, 1] = (b2 - a2) * x
            self._state[i, 0] = (b1 - a1) * x + self._state[i, 1]
        self._primed = True

    def step(self, x: npt.ArrayLike) -> np.ndarray:
        """Filter one sample and return the filtered vector."""
        y = np.array(x, dtype=float).reshape(self.dim)
        if not self._primed:
            self._prime(y)
        for i, (b0, b1, b2, _, a1, a2) in enumerate(self.sos):
            s = self._state[i]
            u = y
            y = b0 * u + s[0]
            s[0] = b1 * u - a1 * y + s[1]
            s[1] = b2 * u - a2 * y
        return y

    def frequency_response(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """Complex gain at frequencies ``f_hz`` (design values, not measured)."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        zinv = np.exp(-2j * np.pi * f / self.config.sample_rate_hz)
        h = np.ones_like(zinv)
        for sec in self.sos:
            h = h * _poly_at(sec[:3], zinv) / _poly_at(sec[3:], zinv)
        return h

    def attenuation_dB(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """Attenuation (positive dB) at frequencies ``f_hz``."""
        return -20.0 * np.log10(np.abs(self.frequency_response(f_hz)))

    def group_delay_s(self, f_hz: float) -> float:
        """Group delay at ``f_hz`` in seconds, -d(phase)/d(omega), from the sections."""
        zinv = np.exp(-2j * np.pi * f_hz / self.config.sample_rate_hz)
        k = np.arange(3)
        delay = 0.0
        for sec in self.sos:
            for c, sign in ((sec[:3], 1.0), (sec[3:], -1.0)):
                terms = c * zinv**k
                delay += sign * float(np.real(np.sum(k * terms) / np.sum(terms)))
        return delay / self.config.sample_rate_hz

    def group_delay_ms(self, f_hz: float = 1.0) -> float:
        """Group delay at ``f_hz`` (default 1 Hz) in milliseconds."""
        return 1e3 * self.group_delay_s(f_hz)
