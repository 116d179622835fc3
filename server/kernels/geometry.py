r"""The eye's geometry as the IK sees it: retina depth, lens level, the tool's points.

The retina is a sphere (centre c, radius R): a point's depth is :math:`R - |p - c|`. The
lens keep-out is an ellipsoid, read through its metric M (``EyeGeometry.lens_metric``):
a point's level :math:`\ell = |(p - c_L) M|` is ≥ 1 outside it. ``EyeBoundaryLimit``
documents the rows built from these.
"""

from __future__ import annotations

import math

from server.kernels.jit import kernel


@kernel("void(f8[:, :], f8[:, :], i8[:], i8, f8[:, :])")
def gather_points(xpos, site_xpos, body_ids, site_id, out):
    """The bodies' origins, then (``site_id`` ≥ 0) the site, into ``out``."""
    n = body_ids.shape[0]
    for i in range(n):
        for a in range(3):
            out[i, a] = xpos[body_ids[i], a]
    if site_id >= 0:
        for a in range(3):
            out[n, a] = site_xpos[site_id, a]


@kernel(
    "UniTuple(f8, 3)(f8[:, :], f8[:], f8[:], f8[:], f8, f8[:], f8, f8[:], f8[:, :], f8[:, :],"
    " f8[:, :], f8[:], f8[:], f8[:], f8[:, :], f8[:])"
)
def boundary_scan(
    pts, x, xmat, center, retina_radius, port, exempt, lens_center, M, Q,
    rel, radius, depth, levels, u, shaft,
):  # fmt: skip
    r"""Depth and lens level of every point, and of the shaft's point nearest the lens.

    ``x``/``xmat``: the shaft body's pose (the shaft points along its -z). Writes, per
    point, ``rel`` = p - c, ``radius``, ``depth`` (inf for a point not past the port by
    ``exempt``: it is in the wall) and ``levels``/``u`` (lens coordinates); ``levels``
    and ``u`` hold one more row, the shaft point's, which goes to ``shaft``. Returns the
    least depth, the least level (shaft point included) and ρ, the farthest of them all
    from x.
    """
    n = pts.shape[0]
    z0, z1, z2 = xmat[2], xmat[5], xmat[8]
    # (p - port)·z = (p - c)·z + (c - port)·z: a point is in the wall when it is ≥ wall.
    o0, o1, o2 = center[0] - port[0], center[1] - port[1], center[2] - port[2]
    wall = -exempt - (o0 * z0 + o1 * z1 + o2 * z2)
    c0, c1, c2 = lens_center[0], lens_center[1], lens_center[2]
    min_depth, min_level, rho2 = math.inf, math.inf, 0.0
    for i in range(n):
        a, b, c = pts[i, 0] - center[0], pts[i, 1] - center[1], pts[i, 2] - center[2]
        rel[i, 0], rel[i, 1], rel[i, 2] = a, b, c
        r = math.sqrt(a * a + b * b + c * c)
        radius[i] = r
        d = retina_radius - r
        if a * z0 + b * z1 + c * z2 >= wall:
            d = math.inf
        depth[i] = d
        min_depth = min(min_depth, d)
        d0, d1, d2 = pts[i, 0] - c0, pts[i, 1] - c1, pts[i, 2] - c2
        for j in range(3):
            u[i, j] = d0 * M[0, j] + d1 * M[1, j] + d2 * M[2, j]
        level = math.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
        levels[i] = level
        min_level = min(min_level, level)
        e0, e1, e2 = pts[i, 0] - x[0], pts[i, 1] - x[1], pts[i, 2] - x[2]
        rho2 = max(rho2, e0 * e0 + e1 * e1 + e2 * e2)
    # The shaft point nearest the lens: p0 + s z, s in [0, length to the port], minimising
    # |(p0 + s z - c_L) M|; a·b and b·b go through Q = M Mᵀ.
    p0, p1, p2 = x[0], x[1], x[2]
    w0 = Q[0, 0] * z0 + Q[0, 1] * z1 + Q[0, 2] * z2
    w1 = Q[1, 0] * z0 + Q[1, 1] * z1 + Q[1, 2] * z2
    w2 = Q[2, 0] * z0 + Q[2, 1] * z1 + Q[2, 2] * z2
    bb = z0 * w0 + z1 * w1 + z2 * w2
    length = max(0.0, z0 * (port[0] - p0) + z1 * (port[1] - p1) + z2 * (port[2] - p2))
    ab = (p0 - c0) * w0 + (p1 - c1) * w1 + (p2 - c2) * w2
    s = min(max(-ab / bb, 0.0), length) if bb > 1e-18 else 0.0
    shaft[0], shaft[1], shaft[2] = p0 + s * z0, p1 + s * z1, p2 + s * z2
    d0, d1, d2 = shaft[0] - c0, shaft[1] - c1, shaft[2] - c2
    for j in range(3):
        u[n, j] = d0 * M[0, j] + d1 * M[1, j] + d2 * M[2, j]
    level = math.sqrt(u[n, 0] * u[n, 0] + u[n, 1] * u[n, 1] + u[n, 2] * u[n, 2])
    levels[n] = level
    min_level = min(min_level, level)
    e0, e1, e2 = shaft[0] - p0, shaft[1] - p1, shaft[2] - p2
    rho2 = max(rho2, e0 * e0 + e1 * e1 + e2 * e2)
    return min_depth, min_level, math.sqrt(rho2)


@kernel(
    "Tuple((i8, i8, b1))(f8[:, :], f8[:], f8[:], f8[:], f8[:, :], f8[:, :], f8, f8, f8,"
    " f8[:, :], f8[:], i8[:])"
)
def boundary_select(
    rel, radius, depth, levels, u, M, margin, retina_max, lens_max, grads, h, index
):
    r"""The boundary rows some allowed step could violate, as gradients and bounds.

    Retina (depth ≤ ``retina_max``): the outward normal n = (p - c)/|p - c| and
    :math:`h = d - m`. Lens (level ≤ ``lens_max``): :math:`-\nabla\ell = -M u/\ell` and
    :math:`h = \ell - 1`, the points' then the shaft point's (the last row of ``levels``
    and ``u``). ``index`` gets the point of each row but the shaft's. Returns (rows,
    point rows, whether the shaft point has the last row).
    """
    n = rel.shape[0]
    k = 0
    for i in range(n):
        if depth[i] <= retina_max:
            r = radius[i]
            grads[k, 0], grads[k, 1], grads[k, 2] = rel[i, 0] / r, rel[i, 1] / r, rel[i, 2] / r
            h[k] = depth[i] - margin
            index[k] = i
            k += 1
    for i in range(n + 1):
        level = levels[i]
        if level <= lens_max:
            q = -level
            a, b, c = u[i, 0] / q, u[i, 1] / q, u[i, 2] / q
            for j in range(3):
                grads[k, j] = a * M[j, 0] + b * M[j, 1] + c * M[j, 2]
            h[k] = level - 1.0
            if i < n:
                index[k] = i
            k += 1
    lens_shaft = levels[n] <= lens_max
    return k, k - 1 if lens_shaft else k, lens_shaft
