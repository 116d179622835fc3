"""The compiled real-time core: the per-tick maths as numba kernels.

Organised by concept (``geometry``, ``qp``, ``shaping``, ``teleop``). This package imports
numpy, numba and the standard library's maths only (``tests/test_layering.py`` checks it).
A kernel takes arrays (views of ``MjData`` fields and buffers its caller owns) and floats,
never MuJoCo objects; the concept modules that call them (``server/ik/``,
``server/teleop/`` so far) keep the orchestration. ``server.kernels.jit`` says how they
are compiled.
"""

from server.kernels import geometry, qp, shaping, teleop
from server.kernels.jit import KERNELS, cache_misses, load_seconds, summary

__all__ = [
    "KERNELS",
    "cache_misses",
    "geometry",
    "load_seconds",
    "qp",
    "shaping",
    "summary",
    "teleop",
]
