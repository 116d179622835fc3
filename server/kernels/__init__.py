"""The compiled real-time core: the per-tick maths as numba kernels.

Organised by concept (``geometry``, ``qp``, ...). This package imports only numpy and
numba (``tests/test_layering.py`` checks it). A kernel takes arrays (views of ``MjData``
fields and buffers its caller owns), never MuJoCo objects; the concept modules
(``server/ik/``, ``server/sensing/``, ``server/safety/``, ``server/plant/``) keep the
orchestration and call them. ``server.kernels.jit`` says how they are compiled.
"""

from server.kernels import geometry, qp, shaping, teleop
from server.kernels.jit import KERNELS, cache_misses, load_seconds, signature_counts, summary

__all__ = [
    "KERNELS",
    "cache_misses",
    "geometry",
    "load_seconds",
    "qp",
    "shaping",
    "signature_counts",
    "summary",
    "teleop",
]
