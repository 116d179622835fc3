r"""The IK's QP assembly, in reduced (commanded-joint) coordinates.

Each function writes its results into buffers its caller owns (a few small temporaries
aside) or returns a tuple of floats. ``jac`` is a MuJoCo site or body
Jacobian of the full model (nv columns) and ``C`` the coupling ``qpos = C q`` (nv × n):
a row over MuJoCo's dofs maps to the commanded joints as ``row @ C``. The maths is the
one ``server/ik/`` documents per task and limit; ``tests/test_kernels.py`` holds the
objective to mink's own ``compute_qp_objective`` and the rows to its numpy form of them.
"""

from __future__ import annotations

import math

import numpy as np

from server.kernels.jit import kernel


@kernel("void(f8[:, :], f8[:, :], f8[:, :])")
def times_coupling(A, C, out):
    """``out = A @ C`` for a few rows ``A`` (m × nv), skipping C's zeros (it is sparse)."""
    m, nv = A.shape
    n = C.shape[1]
    for i in range(m):
        for j in range(n):
            out[i, j] = 0.0
    for k in range(nv):
        for j in range(n):
            ckj = C[k, j]
            if ckj != 0.0:
                for i in range(m):
                    out[i, j] += A[i, k] * ckj


@kernel(
    "void(f8[:, :], f8[:, :], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8, f8,"
    " f8[:, :], f8[:, :], f8[:, :], f8[:, :], f8[:])"
)
def tip_objective(
    jac, C, xpos, xmat, p_target, d_target, axis, w_p, w_d, gain_p, gain_d, H_fixed, JC, W, H, c
):
    r"""The tip's position and pointing tasks: ``H = WᵀW + H_fixed``, ``c = -eᵀW``.

    ``jac`` is the tip site's stacked ``[J_v; J_ω]`` (6 × nv), ``xpos``/``xmat`` its pose.
    Position (``TipPositionTask``): rows :math:`w_i J_{v,i}`, errors
    :math:`-w_i\,g_p\,(p - p^*)_i`. Pointing (``mink.AxisAlignTask``): with
    :math:`t = R^T d^*`, rows :math:`-w_i ([t]_\times R^T J_\omega)_i`, errors
    :math:`-w_i\,g_d\,(a - t)_i`. ``JC`` (6 × n) and ``W`` (6 × n) are scratch.
    """
    times_coupling(jac, C, JC)
    n = JC.shape[1]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
        xmat[0], xmat[1], xmat[2], xmat[3], xmat[4], xmat[5], xmat[6], xmat[7], xmat[8],
    )  # fmt: skip
    g0, g1, g2 = d_target[0], d_target[1], d_target[2]
    # t = Rᵀ d*: column k of R dotted with d*.
    a = r00 * g0 + r10 * g1 + r20 * g2
    b = r01 * g0 + r11 * g1 + r21 * g2
    cc = r02 * g0 + r12 * g1 + r22 * g2
    # -[t]ₓ Rᵀ, row by row: -[t]ₓ = [[0, c, -b], [-c, 0, a], [b, -a, 0]]; Rᵀ rows = R columns.
    f = np.empty((3, 3))
    f[0, 0], f[0, 1], f[0, 2] = cc * r01 - b * r02, cc * r11 - b * r12, cc * r21 - b * r22
    f[1, 0], f[1, 1], f[1, 2] = a * r02 - cc * r00, a * r12 - cc * r10, a * r22 - cc * r20
    f[2, 0], f[2, 1], f[2, 2] = b * r00 - a * r01, b * r10 - a * r11, b * r20 - a * r21
    e = np.empty(6)
    for i in range(3):
        e[i] = w_p[i] * (-gain_p * (xpos[i] - p_target[i]))
    e[3] = w_d[0] * (-gain_d * (axis[0] - a))
    e[4] = w_d[1] * (-gain_d * (axis[1] - b))
    e[5] = w_d[2] * (-gain_d * (axis[2] - cc))
    for j in range(n):
        for i in range(3):
            W[i, j] = w_p[i] * JC[i, j]
            W[3 + i, j] = w_d[i] * (f[i, 0] * JC[3, j] + f[i, 1] * JC[4, j] + f[i, 2] * JC[5, j])
    for i in range(n):
        s = 0.0
        for k in range(6):
            s += e[k] * W[k, i]
        c[i] = -s
        for j in range(i, n):
            s = 0.0
            for k in range(6):
                s += W[k, i] * W[k, j]
            H[i, j] = s + H_fixed[i, j]
            H[j, i] = s + H_fixed[j, i]


@kernel("UniTuple(f8, 3)(f8[:], f8[:], f8[:])")
def port_in_frame(xmat, xpos, port):
    """r = Rᵀ (port - p): the port in the frame of pose (R, p) (row-major R)."""
    d0, d1, d2 = port[0] - xpos[0], port[1] - xpos[1], port[2] - xpos[2]
    return (
        xmat[0] * d0 + xmat[3] * d1 + xmat[6] * d2,
        xmat[1] * d0 + xmat[4] * d1 + xmat[7] * d2,
        xmat[2] * d0 + xmat[5] * d1 + xmat[8] * d2,
    )


@kernel("UniTuple(f8, 3)(f8[:], f8[:], f8[:], f8[:, :], f8[:, :], f8[:, :], f8[:, :])")
def rcm_rows(xmat, xpos, port, jac, C, scratch, out):
    r"""The port in the shaft frame, r, and its Jacobian ``out`` (3 × n) in C's coordinates.

    ``jac`` is the shaft site's ``[J_ω; J_v]`` (angular rows first, 6 × nv); ``scratch``
    is 3 × nv. :math:`\dot r = [r]_\times R^T J_\omega \dot q - R^T J_v \dot q`
    (``RcmTask``): the factor ``[[r]ₓRᵀ, -Rᵀ]`` times ``jac``, then times C.
    """
    x, y, z = port_in_frame(xmat, xpos, port)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
        xmat[0], xmat[1], xmat[2], xmat[3], xmat[4], xmat[5], xmat[6], xmat[7], xmat[8],
    )  # fmt: skip
    f = np.empty((3, 6))
    # [r]ₓ Rᵀ, row by row: [r]ₓ = [[0, -z, y], [z, 0, -x], [-y, x, 0]]; Rᵀ rows = R columns.
    f[0, 0], f[0, 1], f[0, 2] = -z * r01 + y * r02, -z * r11 + y * r12, -z * r21 + y * r22
    f[1, 0], f[1, 1], f[1, 2] = z * r00 - x * r02, z * r10 - x * r12, z * r20 - x * r22
    f[2, 0], f[2, 1], f[2, 2] = -y * r00 + x * r01, -y * r10 + x * r11, -y * r20 + x * r21
    f[0, 3], f[0, 4], f[0, 5] = -r00, -r10, -r20
    f[1, 3], f[1, 4], f[1, 5] = -r01, -r11, -r21
    f[2, 3], f[2, 4], f[2, 5] = -r02, -r12, -r22
    nv = jac.shape[1]
    for i in range(3):
        for k in range(nv):
            s = 0.0
            for j in range(6):
                s += f[i, j] * jac[j, k]
            scratch[i, k] = s
    times_coupling(scratch, C, out)
    return x, y, z


@kernel("i8(f8, f8[:], f8, f8, f8[:, :], f8, f8, f8, f8[:, :], f8[:])")
def insertion_rows(dist, J_dist, q6, q7, E_signed, k, d_b, tol, rows, h):
    r"""The insertion-depth rows (``InsertionDepthLimit``) into ``rows``/``h``; their count.

    Deep enough (:math:`dist \ge d_b`): :math:`\pm\Delta q_s - k J_{dist}\Delta q \le
    k(dist - d_b) \mp q_s` for s = q6, q7 (``E_signed``: the rows +q6, -q6, +q7, -q7).
    Shallower: each bend only toward straight (within ``tol``), and a bent snake (over
    2 tol) may not retract (:math:`-J_{dist}\Delta q \le 0`).
    """
    q_pm = (q6, -q6, q7, -q7)
    n = E_signed.shape[1]
    if dist >= d_b:
        for i in range(4):
            for j in range(n):
                rows[i, j] = E_signed[i, j] - k * J_dist[j]
            h[i] = k * (dist - d_b) - q_pm[i]
        return 4
    for i in range(4):
        for j in range(n):
            rows[i, j] = E_signed[i, j]
        h[i] = max(tol - q_pm[i], 0.0)
    if abs(q6) > 2.0 * tol or abs(q7) > 2.0 * tol:
        for j in range(n):
            rows[4, j] = -J_dist[j]
        h[4] = 0.0
        return 5
    return 4


@kernel("void(f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], b1, f8[:], f8[:])")
def joint_bounds(q, lower_keep, upper_keep, lower, upper, step, keep, lb, ub):
    r"""Bounds on the step (``CommandedJointLimit``): the range (or its keep-out's edge)
    and the speed box ``±step``. Inside the keep-out a joint may stay or leave, never go
    deeper; past its hard limit it is pushed back."""
    for i in range(q.shape[0]):
        lo, hi = lower_keep[i] - q[i], upper_keep[i] - q[i]
        if keep:
            lo = min(lo, max(lower[i] - q[i], 0.0))
            hi = max(hi, min(upper[i] - q[i], 0.0))
        lb[i] = max(lo, -step[i])
        ub[i] = min(hi, step[i])


@kernel("f8(f8[:, :], f8[:, :], f8[:], f8, f8, f8, f8, f8[:, :])")
def reach_bound(jac, C_body, v, rho, rho_coeff, const, dt, scratch):
    r"""``StepReach.bound``: :math:`dt(\sum_j v_j(|J_{v,j}| + \rho|J_{\omega,j}|) +
    \rho\,\kappa_\rho + \kappa_0)` from the body's ``[J_v; J_ω]`` (6 × nv) and the columns
    ``C_body`` of the joints that move it; ``scratch`` is 6 × len(v)."""
    times_coupling(jac, C_body, scratch)
    rigid = 0.0
    for j in range(v.shape[0]):
        a, b, c = scratch[0, j], scratch[1, j], scratch[2, j]
        e, f, g = scratch[3, j], scratch[4, j], scratch[5, j]
        rigid += v[j] * (math.sqrt(a * a + b * b + c * c) + rho * math.sqrt(e * e + f * f + g * g))
    return dt * (rigid + rho * rho_coeff + const)


@kernel("void(f8[:, :], f8[:, :, :], f8[:, :], f8[:, :], f8[:, :])")
def gradient_rows(grads, J, C, scratch, rows):
    r"""``rows[i] = gradsᵢ · Jᵢ C``: one boundary row per point Jacobian ``Jᵢ`` (3 × nv);
    ``scratch`` is 1 × nv."""
    nv = J.shape[2]
    for i in range(grads.shape[0]):
        g0, g1, g2 = grads[i, 0], grads[i, 1], grads[i, 2]
        for k in range(nv):
            scratch[0, k] = g0 * J[i, 0, k] + g1 * J[i, 1, k] + g2 * J[i, 2, k]
        times_coupling(scratch, C, rows[i : i + 1])
