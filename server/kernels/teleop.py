r"""Operator input: the tremor filter's step.

The filter is a cascade of second-order sections in direct form II transposed, one state
pair per section and vector component:

.. math:: y = b_0 u + s_1, \qquad s_1 \leftarrow b_1 u - a_1 y + s_2, \qquad
    s_2 \leftarrow b_2 u - a_2 y.
"""

from __future__ import annotations

from server.kernels.jit import kernel


@kernel("void(f8[:, :], f8[:, :, :], f8[:])")
def sos_step(sections, state, y):
    """Filter one sample ``y`` in place; ``sections`` rows ``(b0, b1, b2, a1, a2)``,
    ``state`` (section, component, 2)."""
    for i in range(sections.shape[0]):
        b0, b1, b2 = sections[i, 0], sections[i, 1], sections[i, 2]
        a1, a2 = sections[i, 3], sections[i, 4]
        for k in range(y.shape[0]):
            u = y[k]
            yk = b0 * u + state[i, k, 0]
            state[i, k, 0] = b1 * u - a1 * yk + state[i, k, 1]
            state[i, k, 1] = b2 * u - a2 * yk
            y[k] = yk


@kernel("void(f8[:, :], f8[:, :, :], f8[:])")
def sos_prime(zi, state, x):
    """Steady state on ``x``: each section's state is its unit steady state ``zi`` times x."""
    for i in range(zi.shape[0]):
        for k in range(x.shape[0]):
            state[i, k, 0] = zi[i, 0] * x[k]
            state[i, k, 1] = zi[i, 1] * x[k]
