"""Contact geometry (paper Fig. 10, section 3.2.1) against naive twins and analytic limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from kernels import contact as c
from tests import naive as nv

radius = st.floats(0.3, 4.0)
# overlap as a fraction of the largest possible lens-regime overlap, kept off both ends
fraction = st.floats(1e-3, 0.999)


def _distance(r1, r2, f):
    """A centre distance in the lens regime |r1 - r2| < d < r1 + r2."""
    lo = abs(r1 - r2)
    return r1 + r2 - f * (r1 + r2 - lo)


@settings(max_examples=40, deadline=None)
@given(r1=radius, r2=radius, f=fraction)
@example(r1=1.0, r2=1.0, f=0.1)
@example(r1=4.0, r2=0.3, f=0.5)
def test_lens_area_matches_quadrature(r1, r2, f):
    d = _distance(r1, r2, f)
    # quad is asked for 1e-12 relative; the kernel is closed-form, so 1e-9 leaves a wide margin
    assert nv.lens_area(d, r1, r2) == pytest.approx(nv.naive_lens_area(d, r1, r2), rel=1e-9)


@settings(max_examples=30, deadline=None)
@given(r1=radius, r2=radius, f=st.floats(1e-3, 0.6), u=st.floats(0.05, 1.0))
@example(r1=1.0, r2=1.0, f=0.05, u=1.0)
def test_cusp_area_matches_region_outside_both_disks(r1, r2, f, u):
    d = _distance(r1, r2, f)
    w = u * nv.redistribution_cap(d, r1, r2)
    expected = nv.naive_cusp_area(d, r1, r2, w)
    # naive quad at 1e-11 relative; 1e-8 covers it and the rounding of a small difference
    assert nv.cusp_area(w, d, r1, r2) == pytest.approx(expected, rel=1e-8, abs=1e-14)


@settings(max_examples=30, deadline=None)
@given(r1=radius, r2=radius, f=st.floats(1e-3, 0.6))
def test_cap_matches_naive_tangency(r1, r2, f):
    d = _distance(r1, r2, f)
    # brentq at rtol 1e-14 on a condition linear in w near the root
    assert nv.redistribution_cap(d, r1, r2) == pytest.approx(nv.naive_cap(d, r1, r2), rel=1e-9)


@pytest.mark.parametrize("r1, r2, f", [(1.0, 1.0, 0.1), (1.6, 1.0, 0.1), (3.0, 1.0, 0.05)])
def test_cusp_formula_is_invalid_beyond_the_cap(r1, r2, f):
    """Past w_max the straight edge cuts a disk: G(w) no longer is the area outside both."""
    d = _distance(r1, r2, f)
    w = 1.3 * nv.redistribution_cap(d, r1, r2)
    g = nv.cusp_area(w, d, r1, r2)
    assert abs(g - nv.naive_cusp_area(d, r1, r2, w)) > 1e-3 * g


@settings(max_examples=40, deadline=None)
@given(r1=radius, r2=radius, f=fraction)
@example(r1=1.0, r2=1.0, f=1e-3)
def test_redistributed_area_equals_lens_area(r1, r2, f):
    """A2 = A1 (Fig. 10): half the lens into each cusp, unless the cap binds."""
    d = _distance(r1, r2, f)
    w, capped = nv.redistribution_angle(d, r1, r2)
    a1 = nv.lens_area(d, r1, r2)
    if capped:
        assert w == pytest.approx(nv.redistribution_cap(d, r1, r2), rel=1e-12)
        assert 2.0 * nv.cusp_area(w, d, r1, r2) < a1
    else:
        # the solve stops at 1e-12 relative in w; G ~ w^2..w^3 so 1e-10 in area
        assert 2.0 * nv.cusp_area(w, d, r1, r2) == pytest.approx(a1, rel=1e-10)
        m_i, m_j = nv.tangency_margins(w, d, r1, r2)
        assert m_i >= 0.0 and m_j >= 0.0


@pytest.mark.parametrize("r1, r2, f", [(1.0, 1.0, 0.05), (1.6, 1.0, 0.1), (1.6, 1.0, 0.3),
                                       (3.0, 1.0, 0.05), (10.0, 1.0, 0.05)])
def test_redistribution_matches_naive_solve(r1, r2, f):
    d = (r1 + r2) * (1.0 - f)
    w, capped = nv.redistribution_angle(d, r1, r2)
    w_naive, capped_naive = nv.naive_redistribution_angle(d, r1, r2)
    assert capped == capped_naive
    assert w == pytest.approx(w_naive, rel=1e-9)  # brentq rtol 1e-13 over quad at 1e-11
    lc, _, _ = nv.raw_contact_length(d, r1, r2)
    assert lc == pytest.approx(nv.naive_raw_contact_length(d, r1, r2), rel=1e-9)


def test_tiny_overlap_lens_matches_asymptote():
    """A1 -> (4/3) h delta as delta -> 0 (parabolic lens); relative correction O(delta / R)."""
    r1, r2 = 1.7, 0.9
    for nominal in (1e-8, 1e-12):
        d = r1 + r2 - nominal
        delta = (r1 + r2) - d  # the overlap d actually represents (exact by Sterbenz)
        _, _, h, _ = c.lens_geometry(d, r1, r2)
        rstar = r1 * r2 / (r1 + r2)
        assert h == pytest.approx(math.sqrt(2.0 * rstar * delta), rel=10 * delta)
        # plain th - sin th cos th would lose ~1e-16 / th^2 ~ 1e-4 here; the series keeps 1e-9
        assert nv.lens_area(d, r1, r2) == pytest.approx(4.0 / 3.0 * h * delta, rel=1e-9 + 10 * delta)


def test_equal_disks_tiny_overlap_contact_is_sqrt3_chord():
    """Equal radii, delta -> 0: parabolic cusp filled to height Y with Y^3 = 3 h^2 Y, lc = sqrt3 2h.

    (docs/model-contact.md); the first correction is O(delta / R) (0.4 delta/R measured).
    """
    r = 1.3
    for nominal in (1e-6, 1e-10):
        d = 2 * r - nominal
        delta = 2 * r - d
        _, _, h, _ = c.lens_geometry(d, r, r)
        lc = nv.binder_contact_length(d, r, r)
        assert lc / (2 * h) == pytest.approx(math.sqrt(3.0), rel=1e-8 + delta / r)


def test_equal_disks_cap_is_common_tangent():
    """Equal radii: the cusp holds half the lens until d = pi R / 2; then P2P3 is the common
    tangent y = R and lc = 2R (cusp capacity d R - pi R^2 / 2 + A1/2 >= A1/2)."""
    r = 1.3
    d0 = math.pi * r / 2
    assert not nv.redistribution_angle(d0 * (1 + 1e-6), r, r)[1]
    assert nv.redistribution_angle(d0 * (1 - 1e-6), r, r)[1]
    for d in (d0 * 0.999, 1.5, 0.5, 1e-3, 0.0):
        assert nv.binder_contact_length(d, r, r) == pytest.approx(2 * r, rel=1e-12)
    th, _, _, _ = c.lens_geometry(1.5, r, r)
    assert th + nv.redistribution_cap(1.5, r, r) == pytest.approx(math.pi / 2, rel=1e-12)


def test_no_overlap_and_containment():
    assert nv.lens_area(3.0, 1.0, 2.0) == 0.0
    assert nv.binder_contact_length(3.0, 1.0, 2.0) == 0.0
    assert nv.binder_contact_length(5.0, 1.0, 2.0) == 0.0
    assert nv.redistribution_angle(3.0, 1.0, 2.0) == (0.0, False)
    # one inside the other: sentinel angle, lens = small disk, lc = its value at internal tangency
    assert nv.lens_area(0.5, 1.0, 2.0) == pytest.approx(math.pi)
    assert nv.redistribution_angle(0.5, 1.0, 2.0) == (0.0, True)
    inside = nv.binder_contact_length(0.5, 1.0, 2.0)
    at_tangency = nv.binder_contact_length(1.0 + 1e-7, 1.0, 2.0)
    assert np.isfinite(inside) and inside > 0
    assert inside == pytest.approx(at_tangency, rel=1e-6)  # envelope is flat there


@pytest.mark.parametrize("r1, r2", [(1.0, 1.0), (1.3, 1.0), (1.6, 1.0), (3.0, 1.0), (10.0, 1.0),
                                    (20.0, 1.0)])
def test_contact_length_monotone_and_continuous(r1, r2):
    """lc never shrinks under more overlap and has no jumps, down to full containment."""
    rs = r1 + r2
    d = np.linspace(0.0, rs * 0.999, 1500)
    lc, capped = nv.contact_lengths(d, r1, r2)
    step = d[1] - d[0]
    assert np.all(np.isfinite(lc))
    # at the cap onset the capped and uncapped branches meet only to the solve tolerance (w to
    # 1e-12 relative, the capped/uncapped test at 1e-11 in area): allow 1e-10 of rs
    assert np.all(np.diff(lc) <= 1e-10 * rs)
    slopes = np.array([abs(nv.binder_contact(x, r1, r2)[1]) for x in d])
    # a jump would exceed what the local slope allows over one step (factor 3 for curvature)
    # (plus the 1e-10 rs solve noise of the envelope value, as above)
    bound = 3.0 * step * np.maximum(slopes[1:], slopes[:-1]) + 1e-10 * rs
    assert np.all(np.abs(np.diff(lc)) <= bound)


@pytest.mark.parametrize("r1, r2", [(1.0, 1.0), (1.6, 1.0), (3.0, 1.0), (10.0, 1.0)])
def test_raw_slope_changes_sign_once(r1, r2):
    """The envelope assumes one stationary point of the raw curve (docs/model-contact.md)."""
    lo = abs(r1 - r2)
    d = np.linspace(lo + 1e-6 * (r1 + r2), (r1 + r2) * 0.999, 800)
    s = np.array([nv.raw_contact_length(x, r1, r2)[1] for x in d])
    flat = 1e-9 * (r1 + r2)
    sign = np.where(s > flat, 1, -1)
    assert np.count_nonzero(np.diff(sign)) <= 1


@settings(max_examples=60, deadline=None)
@given(r1=radius, r2=radius, f=st.floats(1e-3, 0.999))
def test_contact_derivatives_match_finite_differences(r1, r2, f):
    d = _distance(r1, r2, f)
    lc, dlc, _ = nv.binder_contact(d, r1, r2)
    area, darea = c.effective_binder_area(d, r1, r2)
    e = 1e-6 * min(d, r1 + r2 - d)
    lp, _, cp = nv.binder_contact(d + e, r1, r2)
    lm, _, cm = nv.binder_contact(d - e, r1, r2)
    if cp != cm:
        return  # the cap switches inside the stencil: a kink, no derivative to compare
    fd = (lp - lm) / (2 * e)
    # central difference error O(e^2 lc''') plus noise / e, the noise being the solve tolerance
    # (~1e-11 lc where the envelope holds the cap-onset value, 1e-16 lc elsewhere)
    assert dlc == pytest.approx(fd, rel=1e-5, abs=1e-10 * lc / e)
    ap, _ = c.effective_binder_area(d + e, r1, r2)
    am, _ = c.effective_binder_area(d - e, r1, r2)
    assert darea == pytest.approx((ap - am) / (2 * e), rel=1e-5, abs=1e-10 * area / e)
    assert area == pytest.approx(math.pi * lc * lc / 4)


def test_large_size_ratio_caps_at_once():
    """20 : 1 (docs/robustness.md): with one angle for both disks the cap binds at any overlap."""
    for f in (1e-6, 1e-3, 0.05):
        d = 21.0 * (1 - f)
        assert nv.redistribution_angle(d, 20.0, 1.0)[1]
        assert nv.binder_contact_length(d, 20.0, 1.0) > 0.0


def test_contact_lengths_wrapper():
    d = np.array([[1.5, 1.9], [2.0, 2.6]])
    lc, capped = nv.contact_lengths(d, 1.0, 1.0)
    assert lc.shape == (2, 2) and capped.dtype == np.bool_
    for k in np.ndindex(d.shape):
        assert lc[k] == nv.binder_contact_length(d[k], 1.0, 1.0)
    with pytest.raises(ValueError):
        nv.contact_lengths([1.0], [-1.0], [1.0])
    with pytest.raises(ValueError):
        nv.contact_lengths([np.nan], [1.0], [1.0])


@pytest.mark.parametrize("r1,r2", [(1.25, 1.25), (2.0, 1.25), (3.0, 1.0), (5.2, 4.095), (20.0, 1.0)])
def test_cached_envelope_equals_the_search(r1, r2):
    """binder_contact_cached with the pair's envelope_peak gives binder_contact's values.

    Both evaluate the same construction; below the peak the cached one returns the stored peak
    (found by the same search), so agreement is to round-off of that search (1e-12 relative).
    """
    d_p, lc_p = c.envelope_peak(r1, r2)
    for d in np.linspace(0.0, (r1 + r2) * 1.01, 301)[1:]:
        ref = nv.binder_contact(d, r1, r2)
        got = nv.binder_contact_cached(d, r1, r2, d_p, lc_p)
        assert got[0] == pytest.approx(ref[0], rel=1e-12, abs=1e-15)
        assert got[1] == pytest.approx(ref[1], rel=1e-9, abs=1e-12)


# --- warm-started angle solve (binder_contact_warm) ---------------------------------------------
#
# The cold and the warm solve stop at 1e-12 relative in w (a converged step is applied, so the
# angle left is closer still), so the two angles differ by at most ~2e-12 relative. lc =
# r1 sin(th1 + w) + r2 sin(th2 + w) moves by at most (r1 + r2) dw with w < pi: 1e-11 of (r1 + r2)
# covers it. dlc/dd divides by dG/dw (or a margin slope), which goes to 0 at the equal-radii cap:
# its relative change is the angle's times that condition; 1e-9 as in the cached-envelope test.
_LC_TOL = 1e-11
_DLC_RTOL = 1e-9


def _at_cap_onset(d, r1, r2):
    """True where the capped flag flips within 1e-9 relative of d (both flags are then right)."""
    return nv.binder_contact(d * (1 - 1e-9), r1, r2)[2] != nv.binder_contact(d * (1 + 1e-9), r1, r2)[2]


def _assert_same(got, ref, d, r1, r2):
    rs = r1 + r2
    assert got[0] == pytest.approx(ref[0], abs=_LC_TOL * rs)
    if got[2] != ref[2]:
        assert _at_cap_onset(d, r1, r2)  # a kink: lc agrees, dlc is either one-sided slope
        return
    assert got[1] == pytest.approx(ref[1], rel=_DLC_RTOL, abs=_DLC_RTOL * ref[0] / rs)
    assert (got[3] < 0) == (ref[3] < 0)
    if ref[3] >= 0:
        assert got[3] == pytest.approx(ref[3], rel=10 * _LC_TOL)


guess_kind = st.sampled_from(["exact", "perturbed", "zero", "huge", "past cap", "nan", "pi"])


@settings(max_examples=80, deadline=None)
@given(r1=radius, r2=radius, f=st.floats(1e-6, 1.02), kind=guess_kind,
       rel=st.floats(1e-8, 1e-1), sign=st.sampled_from([-1.0, 1.0]))
@example(r1=1.3, r2=1.3, f=0.5, kind="past cap", rel=1e-3, sign=1.0)  # capped, equal radii
@example(r1=4.0, r2=0.3, f=0.3, kind="perturbed", rel=1e-1, sign=1.0)  # capped, 13:1
@example(r1=5.2, r2=4.095, f=0.2, kind="zero", rel=1e-8, sign=1.0)
def test_warm_start_gives_the_cold_result(r1, r2, f, kind, rel, sign):
    """Any guess (right, near, 0, far, beyond the cap, NaN) gives the cold solve's values."""
    rs, lo = r1 + r2, abs(r1 - r2)
    d = rs - f * (rs - lo)  # f > 1: one circle inside the other
    if d <= 0.0:
        return
    d_p, lc_p = c.envelope_peak(r1, r2)
    for peak in ((d_p, lc_p), (-1.0, 0.0)):  # with the pair's peak and searching for it
        ref = c.binder_contact_warm(d, r1, r2, *peak, -1.0)
        assert ref[:3] == nv.binder_contact_cached(d, r1, r2, *peak)
        w0 = ref[3] if ref[3] > 0 else 0.5
        if kind == "exact":
            guess = w0
        elif kind == "perturbed":
            guess = w0 * (1.0 + sign * rel)
        elif kind == "zero":
            guess = 0.0
        elif kind == "huge":
            guess = 1e6
        elif kind == "past cap":
            guess = 1.5 * nv.redistribution_cap(d, r1, r2) if lo < d < rs else 2.0
        elif kind == "nan":
            guess = math.nan
        else:
            guess = math.pi
        got = c.binder_contact_warm(d, r1, r2, *peak, guess)
        assert all(np.isfinite(got[:2]))
        _assert_same(got, ref, d, r1, r2)


@pytest.mark.parametrize("predicted", [False, True])
@pytest.mark.parametrize("r1, r2, flags_seen", [
    (5.2, 4.095, {False, True}),  # cap onset = envelope peak (the kink)
    (1.3, 1.3, {False, True}),  # equal radii: cap onset at d = pi R / 2, no envelope
    (5.0, 1.0, {False, True}),  # a capped branch between the onset and the envelope peak
    (20.0, 1.0, {True}),  # capped at any overlap
])
def test_warm_start_along_a_creeping_compaction(r1, r2, flags_seen, predicted):
    """What the simulator does: d shrinks (then grows back) by 1e-4 relative a step, each call
    started from the previous step's angle (or, predicted, from the previous evaluation's angle
    and slope); through the cap onset and into the envelope. Each step is evaluated twice, the
    second time 1e-7 relative away (the next Newton iteration of the same step)."""
    rs = r1 + r2
    d_p, lc_p = c.envelope_peak(r1, r2)
    d_end = max(abs(r1 - r2), 0.7 * rs) if d_p < 0 else 0.995 * d_p
    n = int(math.log(rs / d_end) / 1e-4) + 1
    path = rs * (1.0 - 1e-4) ** np.arange(1, n + 1)
    flags = set()
    for d_seq in (path, path[::-1]):
        w, dw, d_prev = -1.0, 0.0, 0.0
        for d_step in d_seq:
            for d in (d_step, d_step * (1.0 + 1e-7)):
                ref = c.binder_contact_warm(d, r1, r2, d_p, lc_p, -1.0)
                if predicted:
                    got = c.binder_contact_predicted(d, r1, r2, d_p, lc_p, d_prev, w, dw)
                    dw, d_prev = got[4], d
                else:
                    got = c.binder_contact_warm(d, r1, r2, d_p, lc_p, w)
                _assert_same(got[:4], ref, d, r1, r2)
                flags.add(got[2])
                w = got[3]
    assert flags == flags_seen  # the path did cross the cap onset (or into the envelope)


state_kind = st.sampled_from(["exact", "stale", "none", "huge slope", "nan slope", "nan d"])


@settings(max_examples=60, deadline=None)
@given(r1=radius, r2=radius, f=st.floats(1e-6, 1.02), kind=state_kind,
       rel=st.floats(1e-8, 1e-1), sign=st.sampled_from([-1.0, 1.0]))
@example(r1=5.2, r2=4.095, f=0.02, kind="exact", rel=1e-4, sign=1.0)  # small overlap, a step
@example(r1=4.0, r2=0.3, f=0.3, kind="exact", rel=1e-2, sign=-1.0)  # capped, 13:1
def test_predicted_start_gives_the_cold_result(r1, r2, f, kind, rel, sign):
    """binder_contact_predicted from the state of an evaluation at d (1 + rel), right or wrong
    (stale slope, none, huge or NaN), gives the cold values, and its dw/dd is the slope of w."""
    rs, lo = r1 + r2, abs(r1 - r2)
    d = rs - f * (rs - lo)  # f > 1: one circle inside the other
    d0 = d * (1.0 + sign * rel)
    if d <= 0.0 or d0 <= 0.0:
        return
    d_p, lc_p = c.envelope_peak(r1, r2)
    state = c.binder_contact_predicted(d0, r1, r2, d_p, lc_p, 0.0, -1.0, 0.0)
    d_prev, w_prev, dw_prev = d0, state[3], state[4]
    if kind == "stale":
        dw_prev = -dw_prev
    elif kind == "none":
        w_prev = -1.0
    elif kind == "huge slope":
        dw_prev = 1e12
    elif kind == "nan slope":
        dw_prev = math.nan
    elif kind == "nan d":
        d_prev = math.nan
    ref = c.binder_contact_warm(d, r1, r2, d_p, lc_p, -1.0)
    got = c.binder_contact_predicted(d, r1, r2, d_p, lc_p, d_prev, w_prev, dw_prev)
    assert all(np.isfinite(got[:2])) and np.isfinite(got[4])
    _assert_same(got[:4], ref, d, r1, r2)
    # well inside the lens regime: 1e-4 of the overlap, and at most 1e-6 of the radii's sum
    e = min(1e-4 * min(rs - d, d - lo), 1e-6 * rs)
    if got[3] > 0.0 and e > 0.0:
        # central difference: w varies on the scale of the overlap, or faster (r1 = r2 = 1 at an
        # overlap of 0.43: the one-sided slopes differ by 0.6 % across 1e-4 of it, and the central
        # difference there is 2e-5 off the analytic slope, which the differences at 1e-5, 1e-6 and
        # 1e-7 of it approach as e^2). At e = 1e-6 rs the truncation there is 4e-8 of the slope
        # and the rounding ~1e-16 rs / e about 1e-10 (at the smallest overlaps, where e is 1e-4 of
        # the overlap, both stay under 1e-5); 1e-5 relative (or of w / overlap), unless the cap
        # flag differs across the stencil (a kink in w at the cap onset)
        w_p = c.binder_contact_warm(d + e, r1, r2, d_p, lc_p, -1.0)
        w_m = c.binder_contact_warm(d - e, r1, r2, d_p, lc_p, -1.0)
        if w_p[2] == w_m[2] == got[2] and w_p[3] > 0.0 and w_m[3] > 0.0:
            assert got[4] == pytest.approx((w_p[3] - w_m[3]) / (2 * e), rel=1e-5,
                                           abs=1e-5 * got[3] / (rs - d))


def test_angle_pieces_derivatives_match_finite_differences():
    """G, the margins and their first and second w-derivatives (the stopping rule relies on
    f''/(2 f')): central differences at step 1e-5 are accurate to ~1e-9 relative here."""
    for d, r1, r2 in ((7.5, 5.2, 4.095), (1.5, 1.3, 1.3), (20.5, 20.0, 1.0)):
        s1, c1, s2, c2, ss, cs = c._frame(d, r1, r2)[5:11]

        def pieces(w, s1=s1, c1=c1, s2=s2, c2=c2, ss=ss, cs=cs, d=d, r1=r1, r2=r2):
            return c._pieces(w, math.sin(w / 2), math.cos(w / 2), d, r1, r2, s1, c1, s2, c2, ss, cs)

        w, e = 0.3 * nv.redistribution_cap(d, r1, r2), 1e-5
        p, pp, pm = pieces(w), pieces(w + e), pieces(w - e)
        assert p[0] == pytest.approx(nv.cusp_area(w, d, r1, r2), rel=1e-12)
        assert (p[3], p[6]) == pytest.approx(nv.tangency_margins(w, d, r1, r2), rel=1e-12)
        for i in (0, 3, 6):  # G, m_i, m_j
            scale = abs(p[i]) / w + abs(p[i + 1]) + abs(p[i + 2]) * w
            assert p[i + 1] == pytest.approx((pp[i] - pm[i]) / (2 * e), abs=1e-8 * scale)
            assert p[i + 2] * w == pytest.approx(w * (pp[i + 1] - pm[i + 1]) / (2 * e),
                                                 abs=1e-8 * scale)
