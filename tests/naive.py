"""Slow, obviously-correct twins of the kernels, for tests on tiny inputs (style.md).

Each section belongs to one kernel module; append new sections below, each under its own heading.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import nnls as scipy_nnls

# =============================================================================================
# Stage 1: kernels/deposition.py (random fall, statics, Hertz)
# =============================================================================================

FLOOR, LEFT_WALL, RIGHT_WALL = -2, -3, -4


def naive_hertz_overlap(force_N, r_i_mm, r_j_mm, modulus_MPa):
    """Eq. 1 written out: a = (3 F R* / (4 E*))^(1/3), delta = a^2 / R*."""
    r_star = 1.0 / (1.0 / r_i_mm + 1.0 / r_j_mm)
    a = np.cbrt(3.0 * force_N * r_star / (4.0 * modulus_MPa))
    return a**2 / r_star


def naive_contacts(px, py, rp, x, y, r, width, tol=1e-6, skip=-1):
    """All disks, floor and walls touching disk (px, py, rp), by brute force: (ids, normals)."""
    ids, normals = [], []
    if py - rp <= tol:
        ids.append(FLOOR)
        normals.append((0.0, 1.0))
    if px - rp <= tol:
        ids.append(LEFT_WALL)
        normals.append((1.0, 0.0))
    if width - px - rp <= tol:
        ids.append(RIGHT_WALL)
        normals.append((-1.0, 0.0))
    for j in range(len(x)):
        if j == skip:
            continue
        d = math.hypot(px - x[j], py - y[j])
        if 0 < d and d - rp - r[j] <= tol:
            ids.append(j)
            normals.append(((px - x[j]) / d, (py - y[j]) / d))
    return ids, np.array(normals, dtype=float).reshape(-1, 2)


def naive_statics(normals, weight=1.0):
    """Dense NNLS (scipy) of sum_k f_k n_k = (0, weight): (reactions, relative residual)."""
    if len(normals) == 0:
        return np.zeros(0), 1.0
    f, res = scipy_nnls(np.asarray(normals, float).T, np.array([0.0, weight]))
    return f, res / weight


def naive_fall(px, py, rp, x, y, r):
    """First contact of a vertical fall from (px, py), checking every disk: (event, y_rest)."""
    best, best_y = FLOOR, rp
    for j in range(len(x)):
        d = rp + r[j]
        dx = px - x[j]
        if abs(dx) < d:
            yc = y[j] + math.sqrt(d * d - dx * dx)
            if best_y < yc < py - 1e-12:
                best, best_y = j, yc
    return best, best_y


def naive_roll(px, py, rp, k, x, y, r, width, samples=200_001):
    """Roll about pivot k by sampling the arc finely; the first sample that touches or crosses
    something, or the equator. Returns (event, x, y) at the sample before the crossing, accurate to
    the sampling step (pi / samples * (rp + r[k]))."""
    big_l = rp + r[k]
    th0 = math.atan2(py - y[k], px - x[k])
    if px >= x[k]:
        ths = np.linspace(th0, 0.0, samples)
    else:
        ths = np.linspace(th0, math.pi, samples)
    cx = x[k] + big_l * np.cos(ths)
    cy = y[k] + big_l * np.sin(ths)
    first = samples - 1
    event = -1
    hit = np.flatnonzero(cy - rp < 0)
    if len(hit) and hit[0] < first:
        first, event = hit[0], FLOOR
    hit = np.flatnonzero(cx - rp < 0)
    if len(hit) and hit[0] < first:
        first, event = hit[0], LEFT_WALL
    hit = np.flatnonzero(width - cx - rp < 0)
    if len(hit) and hit[0] < first:
        first, event = hit[0], RIGHT_WALL
    for m in range(len(x)):
        if m == k:
            continue
        gap = np.hypot(cx - x[m], cy - y[m]) - rp - r[m]
        hit = np.flatnonzero(gap[1:] < 0) + 1  # the start may be touching m already
        if len(hit) and hit[0] < first:
            first, event = hit[0], m
    i = max(first - 1, 0) if event != -1 else first
    return event, float(cx[i]), float(cy[i])


def naive_stable(i, x, y, r, width, alive=None, tol=1e-6):
    """Disk i rests on the floor, a wall or contacts whose compressive reactions bear its weight."""
    alive = np.ones(len(x), bool) if alive is None else alive
    xs, ys, rs = x.copy(), y.copy(), r.copy()
    xs[~alive] = 1e300  # dead disks touch nothing
    ids, normals = naive_contacts(x[i], y[i], r[i], xs, ys, rs, width, tol=tol, skip=i)
    if len(ids) == 0:
        return False
    _, res = naive_statics(normals)
    return res <= 1e-6


def naive_core_overlap(x, y, r_core):
    """Largest overlap of two cores over all pairs (0 if none)."""
    worst = 0.0
    for i in range(len(x)):
        d = np.hypot(x[i + 1 :] - x[i], y[i + 1 :] - y[i])
        ov = r_core[i] + r_core[i + 1 :] - d
        if len(ov):
            worst = max(worst, float(ov.max()))
    return worst


def naive_overlaps(x, y, r):
    """All pairwise total-radius overlaps > 0: list of (i, j, overlap_mm)."""
    out = []
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            ov = r[i] + r[j] - math.hypot(x[i] - x[j], y[i] - y[j])
            if ov > 0:
                out.append((i, j, ov))
    return out


# =============================================================================================
# Stage 2: kernels/contact.py and kernels/laws.py (contact geometry of Fig. 10, bar laws)
# Plain trigonometry and numerical integration, no cancellation-aware algebra: these twins are
# checked against the kernels on ordinary inputs; tiny overlaps are checked against asymptotics.
# =============================================================================================

from scipy import integrate as _integrate  # noqa: E402
from scipy import optimize as _optimize  # noqa: E402


def naive_lens_area(d, r1, r2):
    """Overlap area of two disks by quad over y of the horizontal overlap width."""
    ymax = min(r1, r2)

    def width(y):
        c1 = math.sqrt(max(r1 * r1 - y * y, 0.0))
        c2 = math.sqrt(max(r2 * r2 - y * y, 0.0))
        lo = max(-c1, d - c2)
        hi = min(c1, d + c2)
        return max(hi - lo, 0.0)

    pts = None
    if abs(r1 - r2) < d < r1 + r2:
        a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
        pts = [math.sqrt(r1 * r1 - a * a)]
    val, _ = _integrate.quad(width, 0.0, ymax, points=pts, epsabs=0.0, epsrel=1e-12, limit=200)
    return 2.0 * val


def naive_points(d, r1, r2, w):
    """Lens tip T and the cusp points P2 (on circle i), P3 (on circle j) by plain trigonometry."""
    a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    h = math.sqrt(r1 * r1 - a * a)
    th1 = math.atan2(h, a)
    th2 = math.atan2(h, d - a)
    t = np.array([a, h])
    p2 = np.array([r1 * math.cos(th1 + w), r1 * math.sin(th1 + w)])
    p3 = np.array([d - r2 * math.cos(th2 + w), r2 * math.sin(th2 + w)])
    return t, p2, p3


def naive_cusp_area(d, r1, r2, w):
    """Area of the part of triangle (T, P2, P3) that lies outside both disks.

    Integrated over rays from T: along the ray T + s (Q - T), Q on the segment P2P3, each disk
    (whose circle passes through T) is entered at s = 0 and left at s_k = -2 (T - C_k).v / |v|^2,
    so the part outside both is s in [max(s_i, s_j, 0), 1]; the area element of a fan from T is
    (1 - s0^2) |(Q - T) x (P3 - P2)| / 2 du. This equals the kernel's G(w) while the construction
    is valid and departs from it beyond the cap.
    """
    t, p2, p3 = naive_points(d, r1, r2, w)
    ci = np.array([0.0, 0.0])
    cj = np.array([d, 0.0])
    e = p3 - p2

    def integrand(u):
        q = p2 + u * e
        v = q - t
        vv = float(v @ v)
        if vv == 0.0:
            return 0.0
        s0 = max(0.0, -2.0 * float((t - ci) @ v) / vv, -2.0 * float((t - cj) @ v) / vv)
        s0 = min(s0, 1.0)
        return 0.5 * (1.0 - s0 * s0) * abs(v[0] * e[1] - v[1] * e[0])

    # the integrand has kinks where a ray is tangent to a circle at T ((T - C).v = 0, linear in u)
    cuts = [0.0, 1.0]
    for cc in (ci, cj):
        den = float((t - cc) @ e)
        if den != 0.0:
            uc = -float((t - cc) @ (p2 - t)) / den
            if 0.0 < uc < 1.0:
                cuts.append(uc)
    cuts.sort()
    val = 0.0
    for u0, u1 in zip(cuts[:-1], cuts[1:], strict=True):
        part, _ = _integrate.quad(integrand, u0, u1, epsabs=0.0, epsrel=1e-12, limit=400)
        val += part
    return val


def naive_cap(d, r1, r2, n=2000):
    """First w at which the segment P2P3 stops leaving the circles outwards (Fig. 10 validity).

    With u_i the parameter of the point of the line P2P3 nearest to centre i (0 at P2, 1 at P3),
    the segment stays outside disk i iff u_i <= 0 (P2 is its nearest point); likewise from P3 for
    disk j. Scanned on a grid, refined by brentq; plain vectors, independent of the kernel's
    half-angle margins.
    """
    a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    h = math.sqrt(r1 * r1 - a * a)
    w_hi = math.pi - max(math.atan2(h, a), math.atan2(h, d - a))
    ci = np.array([0.0, 0.0])
    cj = np.array([d, 0.0])

    def excess(w):
        _, p2, p3 = naive_points(d, r1, r2, w)
        e = p3 - p2
        ee = float(e @ e)
        return max(float((ci - p2) @ e) / ee, float((cj - p3) @ (-e)) / ee)

    ws = np.linspace(0.0, w_hi, n + 1)[1:]
    vals = np.array([excess(w) for w in ws])
    k = int(np.argmax(vals > 0.0))
    lo = ws[k - 1] if k > 0 else ws[0] * 1e-6
    return _optimize.brentq(excess, lo, ws[k], xtol=1e-15, rtol=1e-14)


def naive_redistribution_angle(d, r1, r2):
    """(w, capped): solve naive_cusp_area(w) = A1/2 by brentq below the naive cap."""
    target = 0.5 * naive_lens_area(d, r1, r2)
    w_cap = naive_cap(d, r1, r2)
    if naive_cusp_area(d, r1, r2, w_cap) < target:
        return w_cap, True
    w = _optimize.brentq(lambda w: naive_cusp_area(d, r1, r2, w) - target, 1e-300, w_cap,
                         xtol=1e-15, rtol=1e-13)
    return w, False


def naive_raw_contact_length(d, r1, r2):
    """lc = y_P2 + y_P3 of the naive construction (Fig. 10), before any envelope."""
    w, _ = naive_redistribution_angle(d, r1, r2)
    _, p2, p3 = naive_points(d, r1, r2, w)
    return p2[1] + p3[1]


def naive_bar_force(d, d_start, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, lc=None):
    """The bar law written out directly (Fig. 8, Eq. 8-13, section 3.3) with the naive geometry.

    ``lc`` may be passed in (e.g. the envelope value) to test the law apart from the geometry.
    Every bar carries the virtual spring; a tensile contact leaves only it. Returns (N, type).
    """
    n_virtual = kv * (d_start - d)
    rs = rp_i + rp_j
    rc = rc_i + rc_j
    if rc > 0 and d <= rc:
        kind = 2
    elif d < rs:
        kind = 1
    else:
        return n_virtual, 0
    n = 0.0
    if rs > rc:
        if lc is None:
            lc = naive_raw_contact_length(d, rp_i, rp_j)
        eps = (rs - d) / rs
        eps_dot = (d_start - d) / (dt * rs)
        sigma = E * eps + eta * eps_dot
        n += sigma * math.pi * (lc / 2) ** 2
    if kind == 2:
        rbar = (rc_i**2 + rc_j**2) / (rc_i + rc_j)
        n += ks * math.pi * rbar**2 * (rc - d)
    if n < 0:
        return n_virtual, 0
    return n + n_virtual, kind



# =============================================================================================
# Contact geometry: test-only views of kernels/contact.py
# Thin Python over the kernels the bar laws run (no second implementation): the lens, cusp,
# margins and cap of the envelope search, the raw construction of the angle solve, the contact
# length with a cold start and no envelope table, and an array wrapper. Tests compare them with
# the naive twins above and with the kernels started differently.
# =============================================================================================

from kernels import contact as _contact  # noqa: E402


def lens_area(d, r1, r2):
    """Area A1 of the overlap lens [mm^2] (Fig. 10); 0 without overlap, the smaller disk's area
    ``pi min(r1, r2)^2`` when one circle lies inside the other."""
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        rm = min(r1, r2)
        return math.pi * rm * rm
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    return _contact._lens_area(th1, th2, r1, r2)


def cusp_area(w, d, r1, r2):
    """G(w), the area of one binder-filled cusp at extra angle ``w`` (``kernels.contact._cusp``)."""
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    return _contact._cusp(w, th1 + th2, r1, r2)


def tangency_margins(w, d, r1, r2):
    """(m_i, m_j): ``m >= 0`` iff the segment P2P3 stays outside that disk (``_margin``)."""
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    s = th1 + th2
    return _contact._margin(w, th1, s, d, r2), _contact._margin(w, th2, s, d, r1)


def redistribution_cap(d, r1, r2):
    """The cap ``w_max`` [rad], first root of either tangency margin (``_cap_angle``)."""
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    w, _ = _contact._cap_angle(d, r1, r2, th1, th2, th1 + th2)
    return w


def redistribution_angle(d, r1, r2):
    """(w, capped) of the angle solve from a cold start; (0, False) without overlap and the
    sentinel (0, True) when one circle lies inside the other (no lens tip)."""
    if d >= r1 + r2:
        return 0.0, False
    if d <= abs(r1 - r2):
        return 0.0, True
    _, _, capped, w, _ = _contact._raw_contact(d, r1, r2, -1.0)
    return w, capped


def raw_contact_length(d, r1, r2):
    """(lc, dlc/dd, capped) of the equal-angle construction before the envelope, cold start."""
    lc, dlc, capped, _, _ = _contact._raw_contact(d, r1, r2, -1.0)
    return lc, dlc, capped


def binder_contact_cached(d, r1, r2, d_peak, lc_peak):
    """(lc, dlc/dd, capped) after the envelope, cold start, with the pair's envelope peak given."""
    lc, dlc, capped, _, _ = _contact.binder_contact_warm(d, r1, r2, d_peak, lc_peak, -1.0)
    return lc, dlc, capped


def binder_contact(d, r1, r2):
    """(lc, dlc/dd, capped) after the envelope, cold start, the peak searched for as needed."""
    return binder_contact_cached(d, r1, r2, -1.0, 0.0)


def binder_contact_length(d, r1, r2):
    """The contact length ``lc`` [mm] of ``binder_contact``."""
    return binder_contact(d, r1, r2)[0]


def contact_lengths(d_mm, r1_mm, r2_mm):
    """``binder_contact`` over arrays (broadcast): (lc, capped), a Python loop.

    Radii must be positive and finite, distances finite and non-negative (ValueError otherwise).
    """
    d, r1, r2 = np.broadcast_arrays(
        np.asarray(d_mm, dtype=np.float64),
        np.asarray(r1_mm, dtype=np.float64),
        np.asarray(r2_mm, dtype=np.float64),
    )
    if np.any(~(r1 > 0.0)) or np.any(~(r2 > 0.0)):
        raise ValueError("contact_lengths: radii must be positive and finite")
    if np.any(~(d >= 0.0)) or not np.all(np.isfinite(d)):
        raise ValueError("contact_lengths: distances must be finite and non-negative")
    lc = np.empty(d.shape)
    capped = np.empty(d.shape, dtype=np.bool_)
    for k in np.ndindex(d.shape):
        lc[k], _, capped[k] = binder_contact(float(d[k]), float(r1[k]), float(r2[k]))
    return lc, capped
