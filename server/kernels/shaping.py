r"""Goal shaping's geometry (``server.ik.goal_shaping.GoalShaper``), on float triples.

Eye-frame points and unit directions (m). The retina is the sphere of radius R about
``center``; the lens keep-out (grown by the goal margin) has level
:math:`|(p - c_L) M| \ge 1` outside it. What shaping did is written as codes (``MODS``)
into an int buffer, in the order it happened.
"""

from __future__ import annotations

import math

from server.kernels.jit import kernel

MODS = ("retina_margin", "lens", "cone", "reach", "rate_limited", "slow_zone", "lens_path")
"""The modification codes' names (code = index)."""
RETINA_MARGIN, LENS, CONE, REACH, RATE_LIMITED, SLOW_ZONE, LENS_PATH = range(7)

V = "UniTuple(f8, 3)"

# The shaper's configuration in ``params`` (a float array), by index.
P_GOAL_MARGIN, P_CONE_NEAR, P_CONE_FAR, P_CONE_FAR_M, P_REACH_HALF = 0, 1, 2, 3, 4
P_GAIN, P_NEAR_SPEED, P_SLOW_ZONE, P_SLOW_RAMP, P_MAX_TURN, P_SLIDE_SPEED = 5, 6, 7, 8, 9, 10
P_RETINA_RADIUS, N_PARAMS = 11, 12


@kernel(f"f8({V}, {V})")
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel(f"f8({V})")
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@kernel(f"{V}({V})")
def unit(a):
    n = norm(a)
    return (a[0] / n, a[1] / n, a[2] / n)


@kernel(f"{V}({V}, {V})")
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel(f"f8({V}, {V})")
def angle_between(a, b):
    c = dot(a, b)
    return math.acos(1.0 if c > 1.0 else -1.0 if c < -1.0 else c)  # A NaN stays NaN.


@kernel(f"Tuple(({V}, b1))({V}, {V}, f8)")
def project_to_cone(d, axis, half_angle):
    """Nearest unit vector to ``d`` within ``half_angle`` of ``axis``; and whether it moved."""
    c = dot(d, axis)
    c = 1.0 if c > 1.0 else -1.0 if c < -1.0 else c
    if math.acos(c) <= half_angle + 1e-12:
        return d, False
    w = (d[0] - c * axis[0], d[1] - c * axis[1], d[2] - c * axis[2])
    n = norm(w)
    if n < 1e-12:  # Anti-parallel: any perpendicular is as near.
        w = cross(axis, (1.0, 0.0, 0.0))
        if norm(w) < 1e-6:
            w = cross(axis, (0.0, 1.0, 0.0))
        n = norm(w)
    ca, sa = math.cos(half_angle), math.sin(half_angle)
    return (
        ca * axis[0] + sa * (w[0] / n),
        ca * axis[1] + sa * (w[1] / n),
        ca * axis[2] + sa * (w[2] / n),
    ), True


@kernel("f8(f8, f8[:])")
def cone_half_angle(retina_distance, params):
    """The tool's allowed deviation from the retina normal (seed Fig. 14): ``cone_near``
    at the goal margin, widening linearly to ``cone_far`` at ``cone_far_m`` (and beyond,
    or with no retina in front of the tool)."""
    if not math.isfinite(retina_distance):
        return math.radians(params[P_CONE_FAR])
    margin = params[P_GOAL_MARGIN]
    s = (retina_distance - margin) / max(params[P_CONE_FAR_M] - margin, 1e-9)
    s = 1.0 if s > 1.0 else 0.0 if s < 0.0 else s
    near, far = params[P_CONE_NEAR], params[P_CONE_FAR]
    return math.radians(near + (far - near) * s)


@kernel("f8(f8, f8, f8[:])")
def speed_cap(retina_distance, max_speed, params):
    """The goal's speed cap (mm/s): ``near_speed`` in the slow zone, ramping to the max."""
    near = min(params[P_NEAR_SPEED], max_speed)
    s = (retina_distance - params[P_SLOW_ZONE]) / max(params[P_SLOW_RAMP], 1e-9)
    return near + (max_speed - near) * min(1.0, max(0.0, s))


@kernel(f"f8({V}, {V}, f8)")
def retina_distance(p, center, retina_radius):
    """Distance to the retina in front of the tool; inf when the nearest wall is behind it
    (near the port the nearest wall is the one the tool came through)."""
    rel = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
    if dot(rel, p) <= 0.0:
        return math.inf
    return retina_radius - norm(rel)


@kernel(f"{V}({V}, {V}, f8[:, :])")
def lens_coords(p, lens_center, M):
    """u = (p - c_L) M: the lens keep-out's coordinates, |u| its level."""
    c = lens_center
    q0, q1, q2 = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    return (
        q0 * M[0, 0] + q1 * M[1, 0] + q2 * M[2, 0],
        q0 * M[0, 1] + q1 * M[1, 1] + q2 * M[2, 1],
        q0 * M[0, 2] + q1 * M[1, 2] + q2 * M[2, 2],
    )


@kernel(f"f8({V}, {V}, f8[:, :])")
def lens_level(p, lens_center, M):
    return norm(lens_coords(p, lens_center, M))


@kernel(f"{V}({V}, {V}, f8[:, :])")
def lens_normal(p, lens_center, M):
    """Outward unit normal of the lens level set at ``p``: ∇|(p - c)M| ∝ M Mᵀ (p - c)."""
    u0, u1, u2 = lens_coords(p, lens_center, M)
    g = (
        M[0, 0] * u0 + M[0, 1] * u1 + M[0, 2] * u2,
        M[1, 0] * u0 + M[1, 1] * u1 + M[1, 2] * u2,
        M[2, 0] * u0 + M[2, 1] * u1 + M[2, 2] * u2,
    )
    n = norm(g)
    return (g[0] / n, g[1] / n, g[2] / n) if n > 0.0 else (0.0, 0.0, 1.0)


@kernel(f"{V}({V}, {V}, f8[:, :], f8)")
def shaft_axis(p, d, bend_table, bend_step):
    """Shaft direction (port → "1_2") that puts a tip pointing ``d`` at ``p``.

    A fixed point: the snake's bend is the angle between shaft and tip, and its tip offset
    (a planar bend: ``bend_table`` rows (axial, lateral) every ``bend_step`` rad) moves the
    shaft.
    """
    px, py, pz = p
    dx, dy, dz = d
    n = math.sqrt(px * px + py * py + pz * pz)
    ux, uy, uz = (px / n, py / n, pz / n) if n > 1e-9 else (dx, dy, dz)
    last = bend_table.shape[0] - 2
    for _ in range(3):
        c = max(-1.0, min(1.0, ux * dx + uy * dy + uz * dz))
        theta = math.acos(c)
        i = min(int(theta / bend_step), last)
        f = theta / bend_step - i
        axial0, lateral0 = bend_table[i, 0], bend_table[i, 1]
        axial1, lateral1 = bend_table[i + 1, 0], bend_table[i + 1, 1]
        axial = axial0 * (1 - f) + axial1 * f
        lateral = abs(lateral0 * (1 - f) + lateral1 * f)
        sx, sy, sz = dx - c * ux, dy - c * uy, dz - c * uz
        sn = math.sqrt(sx * sx + sy * sy + sz * sz)
        k = lateral / sn if sn > 1e-12 else 0.0
        # Tool points along -z: axial < 0 moves the tip along u; lateral bends toward d.
        tx, ty, tz = (px + axial * ux - k * sx, py + axial * uy - k * sy, pz + axial * uz - k * sz)
        if tx * ux + ty * uy + tz * uz <= 0.0:
            # The snake base would be outside the port: the tool is straight through it.
            return (px / n, py / n, pz / n) if n > 1e-9 else (dx, dy, dz)
        tn = math.sqrt(tx * tx + ty * ty + tz * tz)
        ux, uy, uz = tx / tn, ty / tn, tz / tn
    return (ux, uy, uz)


@kernel(f"Tuple(({V}, {V}, b1))({V}, {V}, f8, f8[:, :], f8)")
def reach(p, direction, half, bend_table, bend_step):
    """(shaft axis, nearest direction the ±``half`` snake reaches at ``p``, moved)."""
    u = shaft_axis(p, direction, bend_table, bend_step)
    if angle_between(u, direction) <= half + 1e-9:
        return u, direction, False
    # Bend to the limit, re-solving the shaft for that bend, a few times.
    d = direction
    for _ in range(3):
        d, _moved = project_to_cone(direction, u, half)
        u = shaft_axis(p, d, bend_table, bend_step)
    d, _moved = project_to_cone(direction, u, half * 0.98)
    return u, d, True


@kernel("i8(i8[:], i8, i8)")
def add_mod(mods, n, code):
    """Append ``code`` to the first ``n`` of ``mods`` unless it is there; the new count."""
    for i in range(n):
        if mods[i] == code:
            return n
    mods[n] = code
    return n + 1


@kernel(f"Tuple(({V}, {V}, i8))({V}, {V}, {V}, {V}, f8[:, :], f8[:, :], f8, f8[:], i8[:], i8)")
def constrain(p, direction, center, lens_center, M, bend_table, bend_step, params, mods, n):
    """Clamp a goal into the retina margin and out of the lens, its direction into the
    retina cone and the snake's reach; the modifications' count after ``n``."""
    r_max = params[P_RETINA_RADIUS] - params[P_GOAL_MARGIN]
    lens_c = lens_center
    for _ in range(3):  # The sphere and the lens alternate until both hold.
        rel = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
        r = norm(rel)
        if r > r_max:
            k = r_max / r
            p = (center[0] + rel[0] * k, center[1] + rel[1] * k, center[2] + rel[2] * k)
            n = add_mod(mods, n, RETINA_MARGIN)
        level = lens_level(p, lens_c, M)
        if level < 1.0:
            k = max(level, 1e-9)
            p = (
                lens_c[0] + (p[0] - lens_c[0]) / k * (1.0 + 1e-9),
                lens_c[1] + (p[1] - lens_c[1]) / k * (1.0 + 1e-9),
                lens_c[2] + (p[2] - lens_c[2]) / k * (1.0 + 1e-9),
            )
            n = add_mod(mods, n, LENS)
        else:
            break
    d = unit(direction)
    rel = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
    outward = unit(rel) if norm(rel) > 1e-9 else (-d[0], -d[1], -d[2])
    # The cone applies where the retina is in front of the tool (seed Fig. 14).
    dist = retina_distance(p, center, params[P_RETINA_RADIUS])
    facing = math.isfinite(dist)
    d1 = d
    if facing:
        d1, moved = project_to_cone(d, outward, cone_half_angle(dist, params))
        if moved:
            mods[n] = CONE
            n += 1
    half = params[P_REACH_HALF]
    reach_axis, d2, moved = reach(p, d1, half, bend_table, bend_step)
    if moved:
        mods[n] = REACH
        n += 1
        if facing and angle_between(d2, outward) > cone_half_angle(dist, params) + 1e-9:
            d2, moved = project_to_cone(outward, reach_axis, half)
    return p, d2, n


@kernel(f"b1({V}, {V}, {V}, f8[:, :], f8, f8)")
def _inside(q, center, lens_center, M, level_min, r_bound):
    rel = (q[0] - center[0], q[1] - center[1], q[2] - center[2])
    return lens_level(q, lens_center, M) >= level_min and norm(rel) <= r_bound * (1 + 1e-12)


@kernel(f"Tuple(({V}, i8))({V}, {V}, {V}, {V}, f8[:, :], f8, f8, i8[:], i8)")
def safe_step(p, m, center, lens_center, M, r_max, max_slide, mods, n):
    """``p + m``, or the step slid along the boundary it would cross, so that the active
    goal never enters the lens keep-out nor leaves the retina margin (``GoalShaper``
    says how); ``p`` when no slide will do (a corner)."""
    level_min = min(1.0, lens_level(p, lens_center, M))
    r_bound = max(r_max, norm((p[0] - center[0], p[1] - center[1], p[2] - center[2])))
    q = (p[0] + m[0], p[1] + m[1], p[2] + m[2])
    if _inside(q, center, lens_center, M, level_min, r_bound):
        return q, n
    for _ in range(2):  # The lens, then the sphere (or the other way), each slid along.
        if lens_level(q, lens_center, M) < level_min:
            nrm = lens_normal(p, lens_center, M)
            inward = min(0.0, dot(m, nrm))
            m = (m[0] - inward * nrm[0], m[1] - inward * nrm[1], m[2] - inward * nrm[2])
            k = norm(m)
            if k > max_slide:
                m = (m[0] * max_slide / k, m[1] * max_slide / k, m[2] * max_slide / k)
            q = (p[0] + m[0], p[1] + m[1], p[2] + m[2])
            level = lens_level(q, lens_center, M)
            if 0.0 < level < level_min:
                c = lens_center
                k = level_min / level * (1.0 + 1e-12)
                q = (c[0] + (q[0] - c[0]) * k, c[1] + (q[1] - c[1]) * k, c[2] + (q[2] - c[2]) * k)
            n = add_mod(mods, n, LENS_PATH)
        rel = (q[0] - center[0], q[1] - center[1], q[2] - center[2])
        r = norm(rel)
        if r > r_bound:
            k = r_bound / r
            q = (center[0] + rel[0] * k, center[1] + rel[1] * k, center[2] + rel[2] * k)
            m = (q[0] - p[0], q[1] - p[1], q[2] - p[2])
        if _inside(q, center, lens_center, M, level_min, r_bound):
            return q, n
    return p, n


@kernel(f"{V}({V}, {V}, f8)")
def slerp(a, b, t):
    omega = angle_between(a, b)
    if omega < 1e-9:
        return b
    if abs(math.pi - omega) < 1e-6:
        w = cross(a, (1.0, 0.0, 0.0))
        if norm(w) < 1e-6:
            w = cross(a, (0.0, 1.0, 0.0))
        w = unit(w)
        ca, sa = math.cos(omega * t), math.sin(omega * t)
        return unit((ca * a[0] + sa * w[0], ca * a[1] + sa * w[1], ca * a[2] + sa * w[2]))
    s = math.sin(omega)
    ka, kb = math.sin((1 - t) * omega), math.sin(t * omega)
    return unit(
        ((ka * a[0] + kb * b[0]) / s, (ka * a[1] + kb * b[1]) / s, (ka * a[2] + kb * b[2]) / s)
    )


@kernel(
    f"Tuple(({V}, {V}, f8, i8))({V}, {V}, {V}, {V}, {V}, {V}, f8[:, :], f8, f8, f8[:], i8[:], i8)"
)
def step(p, d, target_p, target_d, center, lens_center, M, max_speed, dt, params, mods, n):
    """One tick of the active goal (p, d) toward the target: a P step capped at the speed
    cap (slower near the retina), slid along the boundaries, and a capped turn.
    Returns (p, d, the cap in mm/s, the modifications' count)."""
    r_max = params[P_RETINA_RADIUS] - params[P_GOAL_MARGIN]
    cap = speed_cap(retina_distance(p, center, params[P_RETINA_RADIUS]), max_speed, params)
    gain = min(1.0, params[P_GAIN] * dt)
    m0, m1, m2 = (
        (target_p[0] - p[0]) * gain,
        (target_p[1] - p[1]) * gain,
        (target_p[2] - p[2]) * gain,
    )
    length = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
    if length > cap * 1e-3 * dt:
        k = cap * 1e-3 * dt / length
        m0, m1, m2 = m0 * k, m1 * k, m2 * k
        mods[n] = RATE_LIMITED
        n += 1
        if cap < max_speed - 1e-9:
            mods[n] = SLOW_ZONE
            n += 1
    slide = min(cap, params[P_SLIDE_SPEED]) * 1e-3 * dt
    p_new, n = safe_step(p, (m0, m1, m2), center, lens_center, M, r_max, slide, mods, n)
    angle = angle_between(d, target_d)
    d_new = d
    if angle > 1e-12:
        turn = min(angle * gain, math.radians(params[P_MAX_TURN]) * dt)
        d_new = slerp(d, target_d, turn / angle)
    return p_new, d_new, cap, n
