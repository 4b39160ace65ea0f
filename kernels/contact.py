"""Contact geometry of two binder-coated disks: overlap lens, binder redistribution, contact length.

Paper section 3.2.1 and Fig. 10 (see docs/model-contact.md for the derivations). Circle i sits at
the origin with radius ``r1_mm`` (its total radius Rp_i), circle j at ``(d_mm, 0)`` with radius
``r2_mm``. Where the two overlap, the binder of the lens (area A1) is moved to the rim (A2 = A1),
half into each of the two cusps just outside the lens; with the same extra angle ``w`` on both
particles (the paper's simplification) this fixes the points P2, P3 and the contact length ``lc``.
The effective binder contact area is the disk of diameter ``lc`` (section 3.2.2).

Every kernel here is a jitted scalar (``@njit(cache=True)``) so that the bar laws
(``kernels/laws.py``) can call it for every bar in every Newton iteration without allocating;
``envelope_table`` is the one Python function (a per-packing table of envelope peaks). The views
that only tests use (lens area, cusp area, margins, cap, raw and cold contact length, an array
wrapper) are thin Python over these kernels in ``tests/naive.py``.

The lens has one evaluation, ``_frame`` (``lens_geometry`` returns its first values). The cusp
construction on it is evaluated two ways, on purpose: the angle solve (``_pieces``, ``_solve_angle``,
``_raw_contact``) advances sines and cosines by addition formulas and calls no trigonometric
function per iteration; the envelope search (``_cusp``, ``_margin``, ``_margin_root``,
``_length_and_slope``, ``_capped_branch``), run once per pair of radius classes, is written with
plain trigonometry; the tests hold the two to round-off of each other (docs/model-contact.md).

Regimes (all continuous in ``d_mm``):

* ``d >= r1 + r2``: no overlap, ``lc = 0``.
* lens regime, cap not reached: solve ``G(w) = A1/2`` for ``w`` (``G`` = cusp area, Fig. 10).
* cap reached: the straight edge P2P3 would cut into one of the disks (the construction is no longer
  a region outside both circles), so ``w`` is held at the cap ``w_max`` where P2P3 is tangent to
  one circle; the binder that does not fit is not redistributed further.
* envelope: past the cap, ``lc(w_max(d))`` can shrink as the overlap grows (unequal radii, large
  overlaps). A contact length that shrinks under more overlap is unphysical and would make the
  tangent stiffness negative, so ``lc`` is held at its largest value over all smaller overlaps
  (``lc`` is non-increasing in ``d``; it is found at the stationary point of the raw curve).
* one circle inside the other (``d <= |r1 - r2|``): no lens tip exists; ``lc`` takes the envelope
  value at the internal tangency (a clamp, documented in docs/model-contact.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel

__all__ = [
    "lens_geometry",
    "binder_contact_warm",
    "binder_contact_predicted",
    "predicted_angle",
    "envelope_peak",
    "effective_binder_area",
    "effective_binder_area_warm",
    "envelope_table",
]

# Relative tolerance on the redistribution angle (docs/model-contact.md: 1e-12 relative).
_W_RTOL = 1e-12
# Offset from the internal tangency at which a contained pair is evaluated (keeps h > 0).
_D_INSIDE_RTOL = 1e-9
# Envelope peak. At the kink of the cap onset the error in lc is slope * error in d: solve to
# 1e-13 (r1 + r2). At a smooth maximum it is O(error^2): 1e-8 (r1 + r2) gives ~1e-16.
_D_KINK_RTOL = 1e-13
_D_PEAK_RTOL = 1e-8
# A raw slope dlc/dd below this (relative to lc / (r1 + r2)) counts as flat: equal radii past the
# cap give lc = 2R exactly, whose computed slope is rounding noise of either sign.
_FLAT_SLOPE = 1e-9
_MAX_ITER = 200
# Largest angle step [rad] applied to sin/cos(w/2) by a Taylor-series rotation (_sin_cos_small).
_ROTATE_MAX = 0.25
# Below this relative Newton step the quadratic error estimate f''/(2f') step^2 is trusted.
_NEWTON_ASYMPTOTIC = 1e-6


# 1 / (2k + 3)! with alternating signs, k = 0..7: the series of (x - sin x) / x^3
_XS0 = 1.0 / 6.0
_XS1 = -1.0 / 120.0
_XS2 = 1.0 / 5040.0
_XS3 = -1.0 / 362880.0
_XS4 = 1.0 / 39916800.0
_XS5 = -1.0 / 6227020800.0
_XS6 = 1.0 / 1307674368000.0
_XS7 = -1.0 / 355687428096000.0


@compiled_only
def _x_minus_sin(x):
    """``x - sin(x)`` without cancellation for small ``x`` (Taylor series below |x| = 1).

    Eight terms x^3/3! - x^5/5! + ... - x^17/17!: the first dropped term is below x^2 / 2.0e16
    relative, i.e. below the double precision epsilon for |x| < 1. The polynomial in x^2 is
    summed in Estrin's scheme (pairs, then pairs of pairs): three multiply-add levels instead of
    eight in a row; every partial sum is dominated by its first term, no cancellation.
    """
    if abs(x) >= 1.0:
        return x - math.sin(x)
    z = x * x
    z2 = z * z
    q = (_XS0 + _XS1 * z) + z2 * (_XS2 + _XS3 * z)
    q += z2 * z2 * ((_XS4 + _XS5 * z) + z2 * (_XS6 + _XS7 * z))
    return x * z * q


@kernel
def lens_geometry(d_mm, r1_mm, r2_mm):
    """Half-angles and half-chord of the overlap lens (Fig. 10, lens tip T = (a, h)).

    Parameters
    ----------
    d_mm, r1_mm, r2_mm : float
        Centre distance and the two total radii [mm]; requires ``|r1 - r2| < d < r1 + r2``.

    Returns
    -------
    th1, th2 : float
        Half-angles [rad] of the lens at centre i (from +x) and at centre j (from -x).
    h_mm : float
        Half-chord, the height of the lens tip T.
    a_mm : float
        Abscissa of T from centre i (``d - a`` is its distance from centre j along the axis).

    Notes
    -----
    ``h`` comes from Heron's formula with the factor ``r1 + r2 - d`` taken directly, so a tiny
    overlap does not lose digits in ``r1^2 - a^2``. These are the first values of :func:`_frame`,
    the one evaluation of the lens that the angle solve and the envelope search share.
    """
    th1, th2, h, a = _frame(d_mm, r1_mm, r2_mm)[:4]
    return th1, th2, h, a


@kernel
def _lens_area(th1, th2, r1, r2):
    """Area A1 of the overlap lens (Fig. 10, region A1) [mm^2] from its half-angles.

    ``A1 = r1^2 (th1 - sin th1 cos th1) + r2^2 (th2 - sin th2 cos th2)``, written as
    ``r^2/2 (2 th - sin 2 th)`` with a cancellation-free ``x - sin x``.
    """
    return 0.5 * (r1 * r1 * _x_minus_sin(2.0 * th1) + r2 * r2 * _x_minus_sin(2.0 * th2))


@kernel
def _cusp(w, s, r1, r2):
    """Area G(w) of one binder-filled cusp for the extra angle ``w`` [rad] (Fig. 10, region A2/2),
    for the lens angle sum ``s = th1 + th2``.

    The cusp is bounded by the arc of circle i from T to P2 (angles th1 .. th1 + w), the arc of
    circle j from T to P3 (th2 .. th2 + w, from -x at centre j) and the segment P2 P3:
    ``G = area(T, P2, P3) - r1^2/2 (w - sin w) - r2^2/2 (w - sin w)``, the triangle minus the two
    circular segments cut off by the chords T P2 and T P3 (they lie inside the triangle while the
    construction is valid, see ``_margin``). With half-angle identities the triangle is
    ``2 r1 r2 sin^2(w/2) sin(th1 + th2 + w)``, free of cancellation for small ``w``.
    """
    sw = math.sin(0.5 * w)
    return 2.0 * r1 * r2 * sw * sw * math.sin(s + w) - 0.5 * (r1 * r1 + r2 * r2) * _x_minus_sin(w)


@compiled_only
def _cusp_dw(w, s, r1, r2):
    """dG/dw at fixed lens angles (= (r1 c_i + r2 c_j)/2 sin(w/2), see the docs)."""
    sw = math.sin(0.5 * w)
    return sw * (2.0 * r1 * r2 * math.sin(s + 1.5 * w) - (r1 * r1 + r2 * r2) * sw)


@kernel
def _margin(w, th_own, s, d, r_other):
    """Reduced tangency margin of the disk whose lens half-angle is ``th_own``.

    ``(P_other - P_own) . n_own = 2 sin(w/2) * margin``: the segment P2P3 leaves this disk (stays
    outside it) iff margin >= 0. margin(0) = r_other sin(s) > 0. The construction of ``_cusp`` is
    a region outside both circles iff both margins (m_i: ``th_own = th1``, ``r_other = r2``; m_j:
    swapped) are non-negative; the cap ``w_max`` is the first root of either (``_cap_angle``).
    """
    return 2.0 * r_other * math.sin(s + w) * math.cos(0.5 * w) - d * math.sin(th_own + 0.5 * w)


@compiled_only
def _margin_dw(w, th_own, s, d, r_other):
    return (
        2.0 * r_other * math.cos(s + w) * math.cos(0.5 * w)
        - r_other * math.sin(s + w) * math.sin(0.5 * w)
        - 0.5 * d * math.cos(th_own + 0.5 * w)
    )


@compiled_only
def _margin_root(th_own, s, d, r_other, w_hi):
    """The single root of the margin in (0, w_hi) (margin > 0 at 0, < 0 at w_hi).

    Safeguarded Newton: a Newton step that leaves the bracket is replaced by bisection.
    """
    lo = 0.0
    hi = w_hi
    w = 0.5 * (lo + hi)
    for _ in range(_MAX_ITER):
        m = _margin(w, th_own, s, d, r_other)
        if m > 0.0:
            lo = w
        else:
            hi = w
        dm = _margin_dw(w, th_own, s, d, r_other)
        wn = w - m / dm if dm != 0.0 else 0.5 * (lo + hi)
        if not (lo < wn < hi):
            wn = 0.5 * (lo + hi)
        if abs(wn - w) <= _W_RTOL * wn or hi - lo <= _W_RTOL * hi:
            return wn
        w = wn
    return w


@kernel
def _cap_angle(d, r1, r2, th1, th2, s):
    """The cap ``w_max`` [rad] and the disk that binds it (0: i, 1: j), from the lens angles.

    ``w_max`` is the largest extra angle for which the cusp construction is valid: the first root
    of the two tangency margins ``_margin`` (m_i, m_j). At ``w_max`` the segment P2P3 touches one
    of the circles (for equal radii, P2P3 is then the common external tangent and
    ``th + w_max = pi/2``). Requires ``|r1 - r2| < d < r1 + r2``.
    """
    w_hi = math.pi - max(th1, th2)  # both margins are negative there (docs/model-contact.md)
    wi = _margin_root(th1, s, d, r2, w_hi)
    wj = _margin_root(th2, s, d, r1, w_hi)
    if wi <= wj:
        return wi, 0
    return wj, 1


@compiled_only
def _sin_cos_small(x):
    """``(sin x, cos x)`` by Taylor series for ``|x| <= _ROTATE_MAX / 2`` (no libm call).

    Below ``|x| = 2e-3`` (every step of a warm solve) three and four terms: the first dropped ones
    are below x^6 / 7! = 1.3e-20 (sin, relative) and x^8 / 8! = 7e-27 (cos). Otherwise terms to
    x^13 and x^14: the first dropped ones are below 0.125^15 / 15! = 2e-26 (sin) and
    0.125^16 / 16! = 1e-27 (cos), far below the double precision epsilon of the result.
    """
    x2 = x * x
    if x2 < 4e-6:
        return (
            x * (1.0 - x2 * (1.0 / 6.0) * (1.0 - x2 * (1.0 / 20.0))),
            1.0 - x2 * 0.5 * (1.0 - x2 * (1.0 / 12.0) * (1.0 - x2 * (1.0 / 30.0))),
        )
    s = 1.0 - x2 * (1.0 / 156.0)
    s = 1.0 - x2 * (1.0 / 110.0) * s
    s = 1.0 - x2 * (1.0 / 72.0) * s
    s = 1.0 - x2 * (1.0 / 42.0) * s
    s = 1.0 - x2 * (1.0 / 20.0) * s
    s = 1.0 - x2 * (1.0 / 6.0) * s
    c = 1.0 - x2 * (1.0 / 182.0)
    c = 1.0 - x2 * (1.0 / 132.0) * c
    c = 1.0 - x2 * (1.0 / 90.0) * c
    c = 1.0 - x2 * (1.0 / 56.0) * c
    c = 1.0 - x2 * (1.0 / 30.0) * c
    c = 1.0 - x2 * (1.0 / 12.0) * c
    c = 1.0 - x2 * 0.5 * c
    return x * s, c


@compiled_only
def _half_angle_move(w, sw, cw, wn):
    """``(sin(wn/2), cos(wn/2))`` from those of ``w/2``: a rotation by a small step, else libm."""
    step = wn - w
    if abs(step) <= _ROTATE_MAX:
        sx, cx = _sin_cos_small(0.5 * step)
        return sw * cx + cw * sx, cw * cx - sw * sx
    return math.sin(0.5 * wn), math.cos(0.5 * wn)


@kernel
def _frame(d, r1, r2):
    """Lens tip, angles and their sines and cosines, once per distance (Fig. 10).

    Returns ``th1, th2, h, a, b, s1, c1, s2, c2, sS, cS, inv_d`` with ``s1 = sin th1 ~ h / r1``,
    ``c1 = cos th1 ~ a / r1`` (likewise for th2 at centre j, ``b = d - a``), ``sS, cS`` the sine
    and cosine of ``S = th1 + th2`` and ``inv_d = 1 / d``. Every angle the construction needs is
    then ``th + k w / 2``, whose sine and cosine follow from those of ``w / 2`` by the addition
    formulas: an iteration of the angle solve costs no trigonometric call. One division by ``d``
    and one for both normalisations. ``lens_geometry`` is its first four values.
    """
    inv_d = 1.0 / d
    half = 0.5 * inv_d
    dm = (r1 - r2) * (r1 + r2)
    p = (r1 + r2 + d) * (d + r2 - r1) * (d + r1 - r2) * (r1 + r2 - d)  # Heron
    h = math.sqrt(max(p, 0.0)) * half
    a = (d * d + dm) * half
    b = (d * d - dm) * half  # d - a, computed without cancellation
    # normalised by |(a, h)| rather than r1: where one circle nearly contains the other, Heron's h
    # carries the rounding of d + r2 - r1 (1e-9 relative at the internal tangency clamp), and
    # these must stay the sine and cosine of the angle th1 = atan2(h, a) that the lens area uses;
    # 1/|(a, h)| = sqrt(q2 / (q1 q2)): one division for both
    q1 = h * h + a * a
    q2 = h * h + b * b
    iq = 1.0 / (q1 * q2)
    n1 = math.sqrt(q2 * iq)
    n2 = math.sqrt(q1 * iq)
    s1, c1 = h * n1, a * n1
    s2, c2 = h * n2, b * n2
    th1 = math.atan2(h, a)
    th2 = math.atan2(h, b)
    return th1, th2, h, a, b, s1, c1, s2, c2, s1 * c2 + c1 * s2, c1 * c2 - s1 * s2, inv_d


@compiled_only
def _segment(th, s, c):
    """``2 th - sin 2 th`` (twice a circular segment of the lens over r^2, Fig. 10) with
    ``sin 2 th = 2 s c`` from the frame: the series below 2 th = 1, no libm ``sin`` above."""
    x = 2.0 * th
    if x < 1.0:
        return _x_minus_sin(x)
    return x - 2.0 * s * c


@kernel
def _pieces(w, sw, cw, d, r1, r2, s1, c1, s2, c2, ss, cs):
    """G(w) and the two tangency margins with their first and second w-derivatives, from sin/cos
    of w/2.

    The same expressions as ``_cusp``, ``_cusp_dw``, ``_margin`` and ``_margin_dw`` (Fig. 10,
    docs/model-contact.md) with ``sin(S + w)``, ``sin(S + 3w/2)`` and ``sin(th + w/2)`` expanded by
    the addition formulas. Returns ``G, G', G'', m_i, m_i', m_i'', m_j, m_j', m_j''`` and
    ``sin(S + w)``, ``cos(S + w)``, ``sin w``, ``cos w``.
    """
    sinw = 2.0 * sw * cw
    cosw = 1.0 - 2.0 * sw * sw
    ssw = ss * cosw + cs * sinw  # sin(S + w)
    csw = cs * cosw - ss * sinw  # cos(S + w)
    rr = r1 * r1 + r2 * r2
    xms = _x_minus_sin(w) if w < 1.0 else w - sinw
    g = 2.0 * r1 * r2 * sw * sw * ssw - 0.5 * rr * xms
    big = 2.0 * r1 * r2 * (ssw * cw + csw * sw) - rr * sw
    gw = sw * big
    gww = 0.5 * cw * big + sw * (3.0 * r1 * r2 * (csw * cw - ssw * sw) - 0.5 * rr * cw)
    p1 = s1 * cw + c1 * sw  # sin(th1 + w/2)
    q1 = c1 * cw - s1 * sw  # cos(th1 + w/2)
    p2 = s2 * cw + c2 * sw
    q2 = c2 * cw - s2 * sw
    mi = 2.0 * r2 * ssw * cw - d * p1
    mi_w = 2.0 * r2 * csw * cw - r2 * ssw * sw - 0.5 * d * q1
    mj = 2.0 * r1 * ssw * cw - d * p2
    mj_w = 2.0 * r1 * csw * cw - r1 * ssw * sw - 0.5 * d * q2
    mi_ww = -2.5 * r2 * ssw * cw - 2.0 * r2 * csw * sw + 0.25 * d * p1
    mj_ww = -2.5 * r1 * ssw * cw - 2.0 * r1 * csw * sw + 0.25 * d * p2
    return g, gw, gww, mi, mi_w, mi_ww, mj, mj_w, mj_ww, ssw, csw, sinw, cosw


@compiled_only
def _solve_angle(d, r1, r2, th1, th2, s1, c1, s2, c2, ss, cs, target, w_guess):
    """Redistribution angle: first root of ``min(target - G, m_i, m_j)`` (Fig. 10, A2 = A1).

    ``target - G`` falls through 0 where the cusp holds half the lens; a margin falls through 0 at
    the cap. Below the root all three are positive, above it one is negative, so one safeguarded
    Newton on the piece that predicts the first root solves the uncapped and the capped case
    alike (``binding``: -1 the area, 0 or 1 the margin of disk i or j, the cap).
    Converged when that step is below 1e-12 relative, or is below 1e-6 relative and leaves a
    Newton error ``|f''/(2f')| step^2`` below 1e-13 relative; the step is then applied. Near the
    root the steps are small and the half-angle sine and cosine are moved by a rotation instead
    of a libm call. ``w_guess`` in ``(0, pi - max th)`` starts the iteration there (a warm start:
    the angle of the same pair a little earlier); otherwise it starts from the quadratic estimate
    G ~ r1 r2 sin(S) w^2 / 2. The pieces are compared by products, not quotients: an iteration
    divides once, by the slope of the piece it follows.
    """
    lo = 0.0
    hi = math.pi - max(th1, th2)  # both margins are negative there (docs/model-contact.md)
    if 0.0 < w_guess < hi:
        w = w_guess
    else:
        w = math.sqrt(2.0 * target / (r1 * r2 * max(ss, 1e-300)))
        if not (lo < w < hi):
            w = 0.5 * (lo + hi)
    sw, cw = math.sin(0.5 * w), math.cos(0.5 * w)
    binding = -1
    for _ in range(_MAX_ITER):
        g, gw, gww, mi, mi_w, mi_ww, mj, mj_w, mj_ww, _, _, _, _ = _pieces(
            w, sw, cw, d, r1, r2, s1, c1, s2, c2, ss, cs
        )
        f = target - g
        if f == 0.0 and mi >= 0.0 and mj >= 0.0:
            return w, sw, cw, -1
        if f < 0.0 or mi < 0.0 or mj < 0.0:
            hi = w
        else:
            lo = w
        # first root predicted by the Newton steps of the three pieces (each piece falls through
        # its root, so only a negative slope predicts one): a margin's root w - m/m' comes first
        # iff m < step (-m'), which needs no division; slope, f'' of the piece followed
        step = math.inf
        piece = -2
        slope = 1.0
        second = math.inf
        if gw > 0.0:
            step, piece, slope, second = f / gw, -1, gw, gww
        if mi_w < 0.0 and mi < -step * mi_w:
            step, piece, slope, second = -mi / mi_w, 0, mi_w, mi_ww
        if mj_w < 0.0 and mj < -step * mj_w:
            step, piece, slope, second = -mj / mj_w, 1, mj_w, mj_ww
        wn = w + step
        # converged (tested first: at the root the step can round to 0, wn = w = lo or hi) when
        # the step is below the tolerance or, for a small step, when the Newton error left after
        # it, |f'' / (2 f')| step^2 (+ O(step^3), negligible below 1e-6 relative), is 10x below
        # it: |f''| step^2 <= 0.2 tol wn |f'|, free of division
        size = abs(step)
        if lo <= wn <= hi and (
            size <= _W_RTOL * wn
            or (
                size <= _NEWTON_ASYMPTOTIC * wn
                and abs(second) * size * size <= (0.2 * _W_RTOL) * wn * abs(slope)
            )
        ):
            sw, cw = _half_angle_move(w, sw, cw, wn)
            return wn, sw, cw, piece
        if not (lo < wn < hi):
            wn, piece = 0.5 * (lo + hi), -2
        sw, cw = _half_angle_move(w, sw, cw, wn)
        w = wn
        if piece != -2:
            binding = piece
        if hi - lo <= _W_RTOL * hi:
            break
    return w, sw, cw, binding


@kernel
def _raw_contact(d, r1, r2, w_guess):
    """Contact length of the equal-angle construction, before the envelope (Fig. 10).

    ``lc = y_P2 + y_P3 = r1 sin(th1 + w) + r2 sin(th2 + w)`` with ``w`` the redistribution angle
    (the root of ``G(w) = A1/2``, capped at ``w_max``; ``lc`` = the chord 2h at w = 0), solved from
    ``w_guess`` (``_solve_angle``). Requires ``|r1 - r2| < d < r1 + r2``.

    Returns ``(lc, dlc/dd, capped, w, dw/dd)``: the derivatives by implicit differentiation of
    G(w) = A1/2, or of the binding tangency margin when capped (docs/model-contact.md).
    """
    th1, th2, h, a, b, s1, c1, s2, c2, ss, cs, inv_d = _frame(d, r1, r2)
    if not h > 0.0:  # pragma: no cover - binder_contact_warm clamps every d that rounds h to 0
        return 0.0, 0.0, False, 0.0, 0.0
    target = 0.25 * (r1 * r1 * _segment(th1, s1, c1) + r2 * r2 * _segment(th2, s2, c2))  # A1/2
    if target <= 0.0:
        w, sw, cw, binding = 0.0, 0.0, 1.0, -1
    else:
        w, sw, cw, binding = _solve_angle(
            d, r1, r2, th1, th2, s1, c1, s2, c2, ss, cs, target, w_guess
        )
    # the slope of the binding piece at w (the expressions of _pieces, only those needed)
    sinw = 2.0 * sw * cw
    cosw = 1.0 - 2.0 * sw * sw
    ssw = ss * cosw + cs * sinw  # sin(S + w)
    csw = cs * cosw - ss * sinw  # cos(S + w)
    # implicit differentiation (docs/model-contact.md): d(th)/dd from r1 cos th1 + r2 cos th2 = d
    # and r1 sin th1 = r2 sin th2 = h
    inv_h = 1.0 / h
    dth1 = -b * inv_h * inv_d
    dth2 = -a * inv_h * inv_d
    if binding < 0:
        gw = sw * (2.0 * r1 * r2 * (ssw * cw + csw * sw) - (r1 * r1 + r2 * r2) * sw)
        if gw > 0.0:
            gs = 2.0 * r1 * r2 * sw * sw * csw
            dw = (gs * inv_h - h) / gw  # dA1/dd = -2h, so d(A1/2)/dd = -h; dS/dd = -1/h
        else:
            dw = 0.0  # w underflowed to 0 (overlap below ~1e-100 of the radii): chord only
    else:
        if binding == 0:
            s_own, c_own, dth_own, r_other = s1, c1, dth1, r2
        else:
            s_own, c_own, dth_own, r_other = s2, c2, dth2, r1
        q_own = c_own * cw - s_own * sw  # cos(th_own + w/2)
        m_s = 2.0 * r_other * csw * cw
        m_w = m_s - r_other * ssw * sw - 0.5 * d * q_own
        m_d = -(s_own * cw + c_own * sw)  # -sin(th_own + w/2)
        dw = (m_s * inv_h + d * q_own * dth_own - m_d) / m_w  # m_th = -d cos(th_own + w/2)
    sp1, cp1 = s1 * cosw + c1 * sinw, c1 * cosw - s1 * sinw  # sin, cos of th1 + w
    sp2, cp2 = s2 * cosw + c2 * sinw, c2 * cosw - s2 * sinw
    lc = r1 * sp1 + r2 * sp2
    dlc = r1 * cp1 * (dth1 + dw) + r2 * cp2 * (dth2 + dw)
    return lc, dlc, binding >= 0, w, dw


@compiled_only
def _length_and_slope(d, r1, r2, th1, th2, h, a, w, capped, binding):
    """lc, dlc/dd and dw/dd for a solved angle w (implicit differentiation, see the docs)."""
    s = th1 + th2
    # d(th)/dd from r1 cos th1 + r2 cos th2 = d and r1 sin th1 = r2 sin th2 = h
    dth1 = -(d - a) / (h * d)
    dth2 = -a / (h * d)
    ds = -1.0 / h
    if not capped:
        gw = _cusp_dw(w, s, r1, r2)
        if gw > 0.0:
            sw = math.sin(0.5 * w)
            gs = 2.0 * r1 * r2 * sw * sw * math.cos(s + w)
            dw = (-h - gs * ds) / gw  # dA1/dd = -2h, so d(A1/2)/dd = -h
        else:
            dw = 0.0  # w underflowed to 0 (overlap below ~1e-100 of the radii): chord only
    else:
        if binding == 0:
            th_own, dth_own, r_other = th1, dth1, r2
        else:
            th_own, dth_own, r_other = th2, dth2, r1
        m_s = 2.0 * r_other * math.cos(s + w) * math.cos(0.5 * w)
        m_th = -d * math.cos(th_own + 0.5 * w)
        m_d = -math.sin(th_own + 0.5 * w)
        dw = -(m_s * ds + m_th * dth_own + m_d) / _margin_dw(w, th_own, s, d, r_other)
    lc = r1 * math.sin(th1 + w) + r2 * math.sin(th2 + w)
    dlc = r1 * math.cos(th1 + w) * (dth1 + dw) + r2 * math.cos(th2 + w) * (dth2 + dw)
    return lc, dlc, dw


@compiled_only
def _capped_branch(d, r1, r2):
    """On the capped branch at d: (F, dF/dd, lc, dlc/dd), F = 2 G(w_max) - A1 (>= 0: uncapped)."""
    th1, th2, h, a = lens_geometry(d, r1, r2)
    s = th1 + th2
    w, binding = _cap_angle(d, r1, r2, th1, th2, s)
    a1 = _lens_area(th1, th2, r1, r2)
    lc, dlc, dw = _length_and_slope(d, r1, r2, th1, th2, h, a, w, True, binding)
    sw = math.sin(0.5 * w)
    g_s = 2.0 * r1 * r2 * sw * sw * math.cos(s + w)
    df = 2.0 * (_cusp_dw(w, s, r1, r2) * dw - g_s / h) + 2.0 * h  # dA1/dd = -2h, dS/dd = -1/h
    return 2.0 * _cusp(w, s, r1, r2) - a1, df, lc, dlc


@compiled_only
def _cap_onset(r1, r2, lo, f_lo, hi, f_hi, tol):
    """Centre distance of the cap onset: root of F in [lo, hi] (F(lo) < 0 < F(hi)).

    Safeguarded Newton from the capped side (dF/dd from implicit differentiation); a step that
    leaves the bracket is replaced by bisection.
    """
    x = lo
    f = f_lo
    _, df, _, _ = _capped_branch(lo, r1, r2)
    for _ in range(_MAX_ITER):
        if df != 0.0 and abs(f / df) <= tol:
            return x - f / df
        xn = x - f / df if df != 0.0 else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        f, df, _, _ = _capped_branch(xn, r1, r2)
        if f < 0.0:
            lo = xn
        else:
            hi = xn
        if abs(xn - x) <= tol or hi - lo <= tol or f == 0.0:
            return xn
        x = xn
    return x


@compiled_only
def _smooth_peak(r1, r2, lo, s_lo, hi, s_hi, tol):
    """Stationary point of the capped branch: root of its slope in [lo, hi] (Illinois)."""
    side = 0
    x = 0.5 * (lo + hi)
    for _ in range(_MAX_ITER):
        x = (lo * s_hi - hi * s_lo) / (s_hi - s_lo)
        if not (lo < x < hi):
            x = 0.5 * (lo + hi)
        _, _, _, sx = _capped_branch(x, r1, r2)
        if sx == 0.0:
            return x
        if (sx > 0.0) == (s_lo > 0.0):
            lo, s_lo = x, sx
            if side == -1:
                s_hi *= 0.5
            side = -1
        else:
            hi, s_hi = x, sx
            if side == 1:
                s_lo *= 0.5
            side = 1
        if hi - lo <= tol:
            break
    return x


@compiled_only
def _peak_from(d, lc, r1, r2):
    """The envelope peak searched from ``d`` (where the raw curve rises with d) up to the touch.

    Returns ``(d_peak, lc_peak)``; ``d_peak = -1`` when there is no bracket (flat to rounding), in
    which case the value at ``d`` stands.
    """
    rs = r1 + r2
    f_lo, _, _, s_lo = _capped_branch(d, r1, r2)
    top = rs * (1.0 - 1e-9)
    f_top, _, _, s_top = _capped_branch(top, r1, r2)
    if f_top > 0.0 and f_lo < 0.0:
        d_k = _cap_onset(r1, r2, d, f_lo, top, f_top, _D_KINK_RTOL * rs)
        _, _, lc_k, s_k = _capped_branch(d_k, r1, r2)
        if s_k > _FLAT_SLOPE * lc / rs:
            return d_k, max(lc_k, lc)  # the capped branch already falls at the kink
        hi, s_hi = d_k, s_k
    else:
        hi, s_hi = top, s_top  # capped all the way (large size ratio)
    if not (s_hi <= 0.0 < s_lo):
        return -1.0, lc
    d_p = _smooth_peak(r1, r2, d, s_lo, hi, s_hi, _D_PEAK_RTOL * rs)
    _, _, lc_p, _ = _capped_branch(d_p, r1, r2)
    return d_p, max(lc_p, lc)


@kernel
def binder_contact_warm(d_mm, r1_mm, r2_mm, d_peak, lc_peak, w_guess):
    """Contact length ``lc`` [mm] with its derivative, after the envelope (Fig. 10, section 3.2.1),
    the angle solve started from ``w_guess``.

    ``lc(d) = max over d' in [d, r1 + r2) of`` the raw contact length ``lc(d')``: the raw curve
    increases with the overlap up to a single stationary point (past the cap, for unequal radii)
    and falls beyond; past that point ``lc`` is held at the peak value and its derivative is 0.
    For ``d <= |r1 - r2|`` (one circle inside the other) the value at the internal tangency is
    used. Below ``d_peak`` (when given) the envelope holds ``lc = lc_peak`` with no geometry to
    solve; otherwise the peak is searched for as needed (the same search as ``envelope_peak``).

    The bar laws evaluate the same pair again and again at distances that differ by ~1e-4
    relative between time steps and ~1e-7 between Newton iterations: the angle ``w`` of the
    previous evaluation then starts the angle solve next to its root.

    Parameters
    ----------
    d_mm, r1_mm, r2_mm : float
        Centre distance and the two total radii [mm].
    d_peak, lc_peak : float
        The pair's envelope peak (:func:`envelope_peak`); ``d_peak < 0``: none or not known (then
        it is searched for as needed).
    w_guess : float
        Start of the angle solve [rad], typically the ``w`` this function returned for the same
        pair before; ``< 0`` (or 0, or outside the solve's bracket) for a cold start. Any guess
        gives the same root: the solve keeps its bracket and safeguards (``_solve_angle``).

    Returns
    -------
    lc_mm, dlc_dd : float
        Contact length [mm] and its d-derivative [-] (<= 0).
    capped : bool
        True when the redistribution cap or the envelope binds.
    w, dw_dd : float
        The solved redistribution angle [rad] and its d-derivative [rad/mm]; -1 and 0 where no
        angle is solved (no overlap, envelope hold, one circle inside the other).
    """
    d, r1, r2 = d_mm, r1_mm, r2_mm
    rs = r1 + r2
    if d >= rs:
        return 0.0, 0.0, False, -1.0, 0.0
    if d_peak > 0.0 and d < d_peak:
        return lc_peak, 0.0, True, -1.0, 0.0
    # one circle inside the other, or within the clamp's offset of it: Heron's lens height of
    # equal disks at d ~ 1e-17 (a Newton iterate driving two centres together) rounds to 0
    inside = d <= abs(r1 - r2) + _D_INSIDE_RTOL * rs
    if inside:
        # no lens tip: evaluate at the internal tangency (relative offset keeps h > 0)
        d = abs(r1 - r2) + _D_INSIDE_RTOL * rs
    lc, dlc, capped, w, dw = _raw_contact(d, r1, r2, w_guess)
    if dlc * rs <= _FLAT_SLOPE * lc:  # dlc <= _FLAT_SLOPE lc / rs, without the division
        if inside:
            return lc, 0.0, True, -1.0, 0.0
        return lc, dlc, capped, w, dw
    # Past the peak (only the capped branch can rise with d). The peak is either the kink at the
    # cap onset d_k (F = 2 G(w_max) - A1 changes sign) or a smooth maximum of the capped branch.
    _, lc_p = _peak_from(d, lc, r1, r2)
    return lc_p, 0.0, True, -1.0, 0.0


@kernel
def binder_contact_predicted(d_mm, r1_mm, r2_mm, d_peak, lc_peak, d_prev, w_prev, dw_prev):
    """``binder_contact_warm`` started from a first-order prediction of the angle.

    The caller keeps three numbers per bar, those of its last evaluation: the distance ``d_prev``
    and the returned angle ``w_prev`` and slope ``dw_prev``; the solve then starts from
    ``w_prev + dw_prev (d - d_prev)``, whose error is O((d - d_prev)^2): ~1e-8 relative after a
    time step (1e-4 relative in d), ~1e-14 between Newton iterations, so one Newton iteration
    (its step's error |f''/(2f')| step^2 checked, as always) closes the solve where the plain
    warm start needs two after a time step. Any state gives the same root (the solve keeps its
    bracket and safeguards); ``w_prev < 0`` (no angle before) starts cold.

    Parameters
    ----------
    d_mm, r1_mm, r2_mm, d_peak, lc_peak : float
        As in :func:`binder_contact_warm`.
    d_prev, w_prev, dw_prev : float
        The bar's distance [mm], angle [rad] and ``dw/dd`` [rad/mm] of its last evaluation (the
        ``d_mm`` passed then and the last two values returned); ``w_prev = -1`` for none.

    Returns
    -------
    lc_mm, dlc_dd : float
        Contact length [mm] and its d-derivative [-] (Fig. 10, after the envelope).
    capped : bool
        True when the redistribution cap or the envelope binds.
    w, dw_dd : float
        The solved angle [rad] (-1 where none is solved, as in :func:`binder_contact_warm`) and
        its d-derivative [rad/mm] (0 where none is solved): the next call's ``w_prev, dw_prev``.
    """
    w_guess = predicted_angle(d_mm, d_prev, w_prev, dw_prev)
    return binder_contact_warm(d_mm, r1_mm, r2_mm, d_peak, lc_peak, w_guess)


@njit(cache=True, inline="always")
def predicted_angle(d_mm, d_prev, w_prev, dw_prev):
    """First-order start ``w_prev + dw_prev (d - d_prev)`` of the angle solve; ``w_prev`` if <= 0.

    A NaN or out-of-bracket prediction makes the solve start cold (it is safe either way).
    """
    if w_prev > 0.0:
        return w_prev + dw_prev * (d_mm - d_prev)
    return w_prev


@kernel
def envelope_peak(r1_mm, r2_mm):
    """Where the envelope of ``binder_contact_warm`` starts to hold: ``(d_peak, lc_peak)`` [mm].

    The peak depends on the two radii only, so a caller that meets the same pair of radii again
    and again (every bar of a graded packing, every Newton iteration) computes it once and passes it
    to :func:`binder_contact_warm` (or the functions over it). ``d_peak = -1`` when the raw curve
    never rises with ``d`` (no envelope: the raw construction holds down to one circle inside the
    other).
    """
    r1, r2 = r1_mm, r2_mm
    rs = r1 + r2
    d = abs(r1 - r2) + _D_INSIDE_RTOL * rs
    lc, dlc, _, _, _ = _raw_contact(d, r1, r2, -1.0)
    if dlc <= _FLAT_SLOPE * lc / rs:
        return -1.0, 0.0
    return _peak_from(d, lc, r1, r2)


@kernel
def effective_binder_area(d_mm, r1_mm, r2_mm, d_peak=-1.0, lc_peak=0.0):
    """Effective binder contact area ``A_ef,b = pi (lc/2)^2`` [mm^2] and its d-derivative [mm].

    Section 3.2.2: the area of the disk of diameter ``lc`` (not the length), so that the force
    scales with the square of the particle size as in 3D. ``d_peak``, ``lc_peak``: the pair's
    envelope peak when the caller has it (:func:`envelope_peak`), else computed as needed.
    """
    area, darea, _, _ = effective_binder_area_warm(d_mm, r1_mm, r2_mm, d_peak, lc_peak, -1.0)
    return area, darea


@kernel
def effective_binder_area_warm(d_mm, r1_mm, r2_mm, d_peak, lc_peak, w_guess):
    """:func:`effective_binder_area` with the angle solve started from ``w_guess`` [rad].

    Returns ``(area_mm2, darea_dd_mm, w, dw_dd)``: the solved angle and its d-derivative as in
    :func:`binder_contact_predicted` (-1 and 0 where no angle is solved), from which the caller
    predicts the guess of the next evaluation of the same pair.
    """
    lc, dlc, _, w, dw = binder_contact_warm(d_mm, r1_mm, r2_mm, d_peak, lc_peak, w_guess)
    return 0.25 * math.pi * lc * lc, 0.5 * math.pi * lc * dlc, w, dw


# Above this many distinct total radii the K x K table of envelope peaks is not built (a packing of
# continuously varying radii): every bar then finds its peak as needed, which is slower, not wrong.
ENVELOPE_TABLE_MAX_CLASSES = 256


def envelope_table(rp_mm):
    """Per-particle class index and the table of envelope peaks of every pair of classes.

    Parameters
    ----------
    rp_mm : array of float
        Total radii ``Rp`` of the particles [mm].

    Returns
    -------
    cls : int64 array (n,)
        Class of each particle (its distinct total radius).
    peak_d, peak_lc : float64 arrays (k, k)
        ``envelope_peak`` of each pair of classes; ``peak_d = -1`` where there is none. With more
        than ``ENVELOPE_TABLE_MAX_CLASSES`` classes a single class with ``peak_d = -1`` is returned.
    """
    rp = np.ascontiguousarray(rp_mm, dtype=np.float64)
    values, cls = np.unique(rp, return_inverse=True)
    k = len(values)
    if k > ENVELOPE_TABLE_MAX_CLASSES or k == 0:
        return np.zeros(len(rp), np.int64), np.full((1, 1), -1.0), np.zeros((1, 1))
    peak_d = np.full((k, k), -1.0)
    peak_lc = np.zeros((k, k))
    for a in range(k):
        for b in range(a, k):
            d_p, lc_p = envelope_peak(values[a], values[b])
            peak_d[a, b] = peak_d[b, a] = d_p
            peak_lc[a, b] = peak_lc[b, a] = lc_p
    return cls.astype(np.int64), peak_d, peak_lc
