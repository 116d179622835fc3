"""Tremor filter: a Chebyshev type II (inverse Chebyshev) low-pass from ``scipy.signal``.

Physiological tremor lies at 8-12 Hz while voluntary motion stays below
2 Hz. A type II Chebyshev low-pass is maximally flat in the passband and
guarantees a floor of attenuation from the stopband edge upward, which is
exactly the shape of the requirement (>= 15 dB over 6-16 Hz, <= 1 dB at 1 Hz).
For the same stopband it has much less low-frequency group delay than a
Butterworth low-pass (about 59 ms vs >= 100 ms at 1 Hz here).

The design is ``scipy.signal.cheby2(order, A, f_s, fs=F, output="sos")``. Each
device sample runs through the cascade of direct-form II transposed sections,

    y = b0 u + s1,    s1 <- b1 u - a1 y + s2,    s2 <- b2 u - a2 y,

one state pair per section and vector component, in a compiled kernel
(``server.kernels.teleop``): ``scipy.signal.sosfilt`` with its ``zi`` state costs
~33 µs a sample, numpy's per-call overhead at this size.

Defaults (order 4, 6 Hz, 20 dB at 1 kHz): >= 20 dB from 6 Hz up, < 0.01 dB
at 1 Hz, group delay ~59 ms at 1 Hz.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import signal

from server.kernels import teleop

from .teleop_config import TremorFilterConfig


def cheby2_lowpass_sos(
    order: int, stopband_edge_hz: float, stopband_attenuation_dB: float, sample_rate_hz: float
) -> np.ndarray:
    """Second-order sections of a digital Chebyshev II low-pass (``scipy.signal.cheby2``).

    Returns:
        Array (order/2, 6) of rows ``[b0, b1, b2, 1, a1, a2]`` (scipy's layout).

    Raises:
        ValueError: If the order is odd or below 2, or the edge is not below Nyquist.
    """
    if order < 2 or order % 2:
        raise ValueError(f"order must be even and >= 2, got {order}")
    if not 0 < stopband_edge_hz < sample_rate_hz / 2:
        raise ValueError("stopband edge must lie between 0 and the Nyquist frequency")
    sos = signal.cheby2(
        order, stopband_attenuation_dB, stopband_edge_hz, fs=sample_rate_hz, output="sos"
    )
    return np.asarray(sos)


class TremorFilter:
    """Vector-valued tremor low-pass stepped once per device sample.

    The first sample after construction or ``reset()`` primes the filter at
    steady state on that sample, so engaging never starts with a transient.

    Args:
        config: Design parameters; ``enabled=False`` passes samples through.
        dim: Length of the filtered vectors.
    """

    def __init__(self, config: TremorFilterConfig | None = None, *, dim: int = 3) -> None:
        self.config = config = config or TremorFilterConfig()
        self.dim = dim
        self.sos = (
            cheby2_lowpass_sos(
                config.order,
                config.stopband_edge_hz,
                config.stopband_attenuation_dB,
                config.sample_rate_hz,
            )
            if config.enabled
            else np.empty((0, 6))
        )
        self._sections = np.ascontiguousarray(self.sos[:, [0, 1, 2, 4, 5]])
        """Rows (b0, b1, b2, a1, a2)."""
        # Steady state per unit input (scipy.signal.sosfilt_zi): the state at rest on x is
        # zi * x, section by section.
        self._zi = np.asarray(signal.sosfilt_zi(self.sos)) if config.enabled else np.empty((0, 2))
        self._state = np.zeros((len(self._zi), dim, 2))
        self._primed = False

    def reset(self, x: npt.ArrayLike | None = None) -> None:
        """Clear the state; with ``x``, settle at steady state on ``x`` at once."""
        self._primed = False
        if x is not None:
            self._prime(self._sample(x))

    def _sample(self, x: npt.ArrayLike) -> np.ndarray:
        return np.array(x, dtype=float).reshape(self.dim)

    def _prime(self, x: np.ndarray) -> None:
        teleop.sos_prime(self._zi, self._state, x)
        self._primed = True

    def step(self, x: npt.ArrayLike) -> np.ndarray:
        """Filter one sample and return the filtered vector (``kernels.teleop.sos_step``)."""
        y = self._sample(x)
        if not self._primed:
            self._prime(y)
        teleop.sos_step(self._sections, self._state, y)
        return y

    def frequency_response(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """Complex gain at frequencies ``f_hz`` (design values, not measured)."""
        f = np.atleast_1d(np.asarray(f_hz, dtype=float))
        if not len(self.sos):
            return np.ones(f.shape, dtype=complex)
        _, h = signal.sosfreqz(self.sos, worN=f, fs=self.config.sample_rate_hz)
        return np.asarray(h)

    def attenuation_dB(self, f_hz: npt.ArrayLike) -> np.ndarray:
        """Attenuation (positive dB) at frequencies ``f_hz``."""
        return -20.0 * np.log10(np.abs(self.frequency_response(f_hz)))

    def group_delay_s(self, f_hz: float) -> float:
        """Group delay at ``f_hz`` in seconds, -d(phase)/d(omega), from the sections: for a
        polynomial c(z⁻¹) = Σ c_k z⁻ᵏ its delay is Re(Σ k c_k z⁻ᵏ / Σ c_k z⁻ᵏ) samples."""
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
