"""Bar laws (paper Fig. 8, Eq. 8-13, section 3.3) against the naive twin and their own tangents."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kernels import laws
from tests import naive as nv

# pervious-concrete-like defaults (paper section 6): ks 65 MPa/mm, E 50 MPa, eta 25 MPa s
KS, E, ETA, DT, KV = 65.0, 50.0, 25.0, 1e-5, 2e-3
RC_I, RC_J = 3.0, 2.5
RP_I, RP_J = 3.9, 3.25  # t / Ric = 0.3
RC, RS = RC_I + RC_J, RP_I + RP_J


def force(d, d_start=None, **kw):
    p = dict(rc_i=RC_I, rc_j=RC_J, rp_i=RP_I, rp_j=RP_J, ks=KS, E=E, eta=ETA, dt=DT, kv=KV)
    p.update(kw)
    d_start = d if d_start is None else d_start
    return laws.bar_force(d, d_start, p["rc_i"], p["rc_j"], p["rp_i"], p["rp_j"], p["ks"],
                          p["E"], p["eta"], p["dt"], p["kv"])


def test_classification():
    assert force(RS + 0.1)[2] == laws.BAR_NONE
    assert force(RS)[2] == laws.BAR_NONE  # d >= Rp_i + Rp_j is no contact (section 3.3)
    assert force(0.5 * (RC + RS))[2] == laws.BAR_BINDER
    assert force(RC)[2] == laws.BAR_CORE  # d <= Ric_i + Ric_j (section 3.1)
    assert force(RC - 0.1)[2] == laws.BAR_CORE


@pytest.mark.parametrize("boundary", [RC, RS])
@pytest.mark.parametrize("eta", [0.0, ETA])
def test_force_continuous_across_type_changes(boundary, eta):
    d_start = boundary + 1e-3  # closing: the dashpot pushes in compression too
    e = 1e-9
    n_in, kt_in, t_in = force(boundary - e, d_start, eta=eta)
    n_out, kt_out, t_out = force(boundary + e, d_start, eta=eta)
    assert t_in != t_out
    # a continuous N changes by at most kt * 2e across the boundary (rounding far below)
    assert abs(n_in - n_out) <= 2 * e * max(kt_in, kt_out) * 1.01 + 1e-12 * abs(n_in)


def test_tension_turns_virtual():
    d = 0.5 * (RC + RS)
    # opening fast with a huge dashpot: the Kelvin-Voigt stress is tensile
    n, kt, t = force(d, d - 1e-3, eta=1e3)
    assert t == laws.BAR_NONE
    assert n == pytest.approx(KV * (-1e-3))
    assert kt == KV
    # a core bar opening fast enough is virtual too
    n, kt, t = force(RC - 1e-4, RC - 1e-4 - 1.0, eta=1e3)
    assert (t, kt) == (laws.BAR_NONE, KV)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(0.02, 1.3),  # d = RS - x (RC at x = 1.65): binder and core
    v=st.floats(-1e-4, 1e-4),  # d_start - d
    eta=st.sampled_from([0.0, 1.74e-3, 25.0]),
)
def test_tangent_matches_finite_difference(x, v, eta):
    d = RS - x
    d_start = d + v
    n, kt, t = force(d, d_start, eta=eta)
    e = 1e-7 * x
    n_p, _, t_p = force(d + e, d_start, eta=eta)
    n_m, _, t_m = force(d - e, d_start, eta=eta)
    if not (t == t_p == t_m):
        return  # a type switch inside the stencil: kink
    if nv.binder_contact(d - e, RP_I, RP_J)[2] != nv.binder_contact(d + e, RP_I, RP_J)[2]:
        return  # the redistribution cap switches inside the stencil: kink
    # central difference: truncation O(e^2) relative, rounding 1e-16 |N| / e
    assert kt == pytest.approx((n_m - n_p) / (2 * e), rel=1e-5, abs=1e-9 * abs(n) / e)
    assert kt >= 0.0


@pytest.mark.parametrize("x", [0.05, 0.4, 1.0, 1.6])
@pytest.mark.parametrize("eta", [0.0, 25.0])
def test_against_naive_law(x, eta):
    """Two particles pressed together: the kernel against the law written out with naive areas."""
    d = RS - x
    d_start = d + 2e-5
    n, _, t = force(d, d_start, eta=eta)
    lc_env = nv.binder_contact_length(d, RP_I, RP_J)
    lc_raw, _, _ = nv.raw_contact_length(d, RP_I, RP_J)
    lc = None if lc_env == lc_raw else lc_env  # naive geometry has no envelope: pass it in then
    n_naive, t_naive = nv.naive_bar_force(d, d_start, RC_I, RC_J, RP_I, RP_J, KS, E, eta, DT, KV,
                                          lc=lc)
    assert t == t_naive
    assert n == pytest.approx(n_naive, rel=1e-8)  # naive quad + brentq at ~1e-12 relative


# eta / dt = 10 MPa beside E = 50 MPa: a mild dashpot. When the dashpot dominates (25 MPa s over
# 1e-5 s), N follows d_start - d rather than eps, and a Picard solve on Eq. 13's secant, which
# scales with eps, diverges: one more reason the engine uses the tangent (the identity holds).
@pytest.mark.parametrize("eta", [0.0, 1e-4])
def test_secant_gives_same_force_and_equilibrium(eta):
    """Eq. 13's secant k: k eps d = N; a secant (Picard) solve reaches Newton's equilibrium."""
    for d in (RS - 0.05, RS - 0.5, RS - 1.2):
        k = laws.binder_secant_stiffness(d, d - 1e-4, RP_I, RP_J, E, ETA, DT)
        nb, _ = laws.binder_force(d, d - 1e-4, RP_I, RP_J, E, ETA, DT)
        assert k * (RS - d) / RS * d == pytest.approx(nb, rel=1e-14)
    d_start = RS - 0.45  # closing towards the root at RS - 0.5, so the dashpot is compressive
    for d in (RS - 0.5, RS - 0.8, RS - 1.2):
        k = laws.binder_secant_stiffness(d, d_start, RP_I, RP_J, E, eta, DT)
        nb, _ = laws.binder_force(d, d_start, RP_I, RP_J, E, eta, DT)
        assert k * (RS - d) / RS * d == pytest.approx(nb, rel=1e-14)
    f_ext = laws.binder_force(RS - 0.5, d_start, RP_I, RP_J, E, eta, DT)[0]  # known root
    # Newton on the consistent tangent
    d = RS - 0.6
    for newton_iterations in range(1, 50):  # noqa: B007
        nb, kt = laws.binder_force(d, d_start, RP_I, RP_J, E, eta, DT)
        step = (nb - f_ext) / kt
        d += step
        if abs(step) < 1e-13 * RS:
            break
    d_newton = d
    # secant stiffness lagged one iteration: N = k(d_n) eps d. Undamped it cycles (N ~ delta^2
    # makes the map's slope -1), so it is relaxed by 1/2, as a Picard scheme needs
    d = RS - 0.6
    for picard_iterations in range(1, 500):  # noqa: B007
        k = laws.binder_secant_stiffness(d, d_start, RP_I, RP_J, E, eta, DT)
        d_new = RS - f_ext * RS / (k * d)
        step = 0.5 * (d_new - d)
        d += step
        if abs(step) < 1e-13 * RS:
            break
    assert d_newton == pytest.approx(RS - 0.5, rel=1e-12)
    assert d == pytest.approx(d_newton, rel=1e-11)
    assert newton_iterations < picard_iterations


def test_bare_cores():
    """t = 0: no binder part; N = ks pi Rbar^2 (sum Ric - d) plus the virtual spring (Eq. 9-10)."""
    rbar = (RC_I**2 + RC_J**2) / RC
    d = RC - 1e-3
    n, kt, t = force(d, d, rp_i=RC_I, rp_j=RC_J)
    assert t == laws.BAR_CORE
    assert n == pytest.approx(KS * math.pi * rbar**2 * 1e-3, rel=1e-12)
    assert kt == pytest.approx(KS * math.pi * rbar**2 + KV, rel=1e-12)
    assert force(RC + 1e-6, RC, rp_i=RC_I, rp_j=RC_J)[2] == laws.BAR_NONE
    assert laws.core_radius_mean(2.0, 2.0) == 2.0


def test_fully_deformable_particles():
    """Ric = 0: never a core contact; finite down to full overlap and through containment."""
    for d in (RS - 1e-9, RS - 0.5, 2.0, 0.3, 0.0):
        n, kt, t = force(d, d, rc_i=0.0, rc_j=0.0)
        assert t == laws.BAR_BINDER
        assert np.isfinite(n) and np.isfinite(kt) and n >= 0.0 and kt >= 0.0


def test_elastic_binder_ignores_rate():
    """eta = 0 skips the dashpot: d_start and dt only enter through the virtual spring."""
    d = RS - 0.4
    n1, kt1, _ = force(d, d + 1e-3, eta=0.0, dt=1e-5)
    n2, kt2, _ = force(d, d + 1e-3, eta=0.0, dt=0.0)
    assert (n1, kt1) == (n2, kt2)
    n3, _, _ = force(d, d, eta=0.0)
    assert n1 - n3 == pytest.approx(KV * 1e-3)


@pytest.mark.parametrize("eta", [1e12, 1e300])
def test_huge_viscosity_is_finite(eta):
    for d_start_offset in (1e-6, 0.0, -1e-6):
        n, kt, _ = force(RS - 0.4, RS - 0.4 + d_start_offset, eta=eta)
        assert np.isfinite(n) and np.isfinite(kt)


def test_stiffness_ratio_1e9():
    """ks A_ef,ic : kv = 1e9 (docs/robustness.md): finite, and the virtual part is not lost."""
    kv = KS * math.pi * ((RC_I**2 + RC_J**2) / RC) ** 2 / 1e9
    n, kt, t = force(RC - 1e-3, RC - 1e-3, kv=kv)
    assert t == laws.BAR_CORE and np.isfinite(n) and np.isfinite(kt)
    n, kt, t = force(RS + 1.0, RS + 0.9, kv=kv)
    assert (n, kt, t) == (pytest.approx(-0.1 * kv), kv, laws.BAR_NONE)


def frozen(d, d_start, typ, release, eta=ETA):
    """The kernel's frozen law (kernels.assembly._frozen_force) of one bar: (N, kt, type)."""
    from kernels.assembly import _frozen_force

    n, kt, t, _, _ = _frozen_force(d, d_start, RC_I, RC_J, RP_I, RP_J, KS, E, eta, DT, KV, typ,
                                   -1.0, 0.0, -1.0, release)  # fmt: skip
    return n, kt, t


def test_a_frozen_contact_snapping_off_in_tension_is_released():
    """Section 3.3 ("contacts subjected to tensile stress ... 'no contact'") within a frozen step.

    Opening fast at the edge of its binder, a frozen contact is tensile and its consistent tangent
    -(dsigma A + sigma dA/dd) is negative (the area shrinks as the square root of the overlap):
    held, the matrix clamps it to kv. With ``release`` the bar is a virtual one instead.
    """
    d, d_start = RS - 1e-5, RS - 1e-2  # opening by 1e-2 mm in the step, 1e-5 mm of overlap left
    n, kt, t = frozen(d, d_start, laws.BAR_BINDER, release=False)
    assert t == laws.BAR_BINDER and n < 0.0 and kt < 0.0
    # the kernel's tangent is the law's derivative there (central difference, step 1e-9 of the
    # 1e-5 overlap: its truncation error is ~1e-8 of kt)
    h = 1e-9
    fd = -(frozen(d + h, d_start, laws.BAR_BINDER, False)[0]
           - frozen(d - h, d_start, laws.BAR_BINDER, False)[0]) / (2 * h)  # fmt: skip
    assert kt == pytest.approx(fd, rel=1e-5)
    assert frozen(d, d_start, laws.BAR_BINDER, release=True) == (pytest.approx(KV * (d_start - d)),
                                                                 KV, laws.BAR_NONE)  # fmt: skip
    # not released: a tensile contact whose tangent is still stiff (mid-overlap, where the
    # dashpot's eta / dt dominates), a compressed one, and a core bar (in tension here: its
    # cores hold it until the bars are retyped after the step)
    for d, d_start, typ, sign in ((0.5 * (RC + RS), 0.5 * (RC + RS) - 1e-3, laws.BAR_BINDER, -1),
                                  (RS - 1e-5, RS, laws.BAR_BINDER, 1),
                                  (RC - 1e-3, RC - 2e-3, laws.BAR_CORE, -1)):  # fmt: skip
        held = frozen(d, d_start, typ, release=False)
        assert frozen(d, d_start, typ, release=True) == held
        assert held[2] == typ and np.sign(held[0]) == sign
    # the twin's frozen law (tests/naive.py) makes the same choice over a sweep of openings
    for d in np.linspace(RC + 0.01, RS + 0.01, 41):
        for d_start in (d - 1e-2, d - 1e-4, d, d + 1e-3):
            for release in (False, True):
                k = frozen(d, d_start, laws.BAR_BINDER, release)
                t = nv.naive_frozen_bar_force(d, d_start, RC_I, RC_J, RP_I, RP_J, KS, E, ETA, DT, KV,
                                              1, release)  # fmt: skip
                assert k[2] == t[2]
                # the same law written twice: equal to round-off of the force's own terms
                assert k[0] == pytest.approx(t[0], rel=1e-9, abs=1e-12)
