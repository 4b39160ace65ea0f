"""Axial bar laws of stage 2: core contact, Kelvin-Voigt binder contact, virtual bar (section 3).

Forces are axial, compressive positive. ``bar_force`` is the one function the lattice engine calls
for every bar in every Newton iteration; it returns the force ``N`` [N], the consistent tangent
``kt = -dN/dd`` [N/mm] and the bar type (Fig. 8): 0 = none (virtual), 1 = binder, 2 = core.

Choices (docs/model-contact.md):

* every bar carries the virtual spring ``kv (d_start - d)`` (section 3.3); a real bar adds its
  contact law in parallel. Real contact forces vanish at the binder/none boundary, so ``N`` is then
  continuous across all type changes, including the switch of a tensile contact to virtual.
* the binder rate ``eps_dot`` comes from the change of length within the step (Eq. 8), signed so
  that closing is compressive; ``eta == 0`` skips the dashpot.
* the core contact adds its spring on top of the binder force at ``d = Ric_i + Ric_j`` (Eq. 9-10),
  with ``Rbar = (Ric_i^2 + Ric_j^2) / (Ric_i + Ric_j)``.
* a binder or core bar whose contact force would be tensile behaves as a virtual bar (section 3.3).
"""

from __future__ import annotations

import math

from numba import njit

from kernels._jit import kernel
from kernels.contact import effective_binder_area, effective_binder_area_warm

__all__ = [
    "geometric_type",
    "geometric_types",
    "BAR_NONE",
    "BAR_BINDER",
    "BAR_CORE",
    "core_radius_mean",
    "core_contact_stiffness",
    "binder_stress",
    "binder_force",
    "binder_force_warm",
    "binder_secant_stiffness",
    "virtual_force",
    "bar_force",
    "bar_force_warm",
]

# bar types (Fig. 8), also the law a bar follows (a contact in tension follows BAR_NONE)
BAR_NONE = 0
BAR_BINDER = 1
BAR_CORE = 2


@njit(cache=True, inline="always")
def geometric_type(d, rc_sum, rp_sum):
    """Fig. 8, the one bar-type rule: core if ``d <= Ric_i + Ric_j``, binder if ``d < Rp_i + Rp_j``,
    else none (a virtual bar). ``rc_sum`` and ``rp_sum`` are the sums of the two radii [mm]."""
    if rc_sum > 0.0 and d <= rc_sum:
        return BAR_CORE
    if d < rp_sum:
        return BAR_BINDER
    return BAR_NONE


@kernel
def geometric_types(d, rc_sum, rp_sum, out):
    """:func:`geometric_type` of arrays of bars, into the int64 array ``out``."""
    for e in range(d.shape[0]):
        out[e] = geometric_type(d[e], rc_sum[e], rp_sum[e])
    return out


@kernel
def core_radius_mean(rc_i, rc_j):
    """Size-weighted mean core radius ``Rbar = (rc_i^2 + rc_j^2) / (rc_i + rc_j)`` [mm] (Eq. 9).

    The radii weighted by themselves: equal cores give their radius, and the larger core (the one
    that carries the wider contact of Fig. 9) weighs more. 0 when both radii are 0.
    """
    s = rc_i + rc_j
    if s <= 0.0:
        return 0.0
    return (rc_i * rc_i + rc_j * rc_j) / s


@kernel
def core_contact_stiffness(rc_i, rc_j, ks):
    """Core contact stiffness ``k = ks * A_ef,ic`` [N/mm], ``A_ef,ic = pi Rbar^2`` (Eq. 9-10).

    Parameters
    ----------
    rc_i, rc_j : float
        Core radii Ric [mm].
    ks : float
        Surficial stiffness of the core [MPa/mm = N/mm^3].
    """
    rbar = core_radius_mean(rc_i, rc_j)
    return ks * math.pi * rbar * rbar


@kernel
def binder_stress(d, d_start, rp_i, rp_j, E, eta, dt):
    """Kelvin-Voigt stress of the binder (Eq. 11-12) and its derivative with respect to ``d``.

    ``eps = (rp_i + rp_j - d) / (rp_i + rp_j)`` (Eq. 11), ``eps_dot = (d_start - d) / (dt (rp_i +
    rp_j))`` (Eq. 8, closing is compressive), ``sigma = E eps + eta eps_dot`` (Eq. 12; no dashpot
    term when ``eta == 0``).

    Returns
    -------
    sigma : float
        [MPa].
    dsigma_dd : float
        [MPa/mm], ``-(E + eta/dt) / (rp_i + rp_j)``.
    """
    rs = rp_i + rp_j
    sigma = E * (rs - d) / rs
    dsigma = -E / rs
    if eta != 0.0:
        sigma += eta * (d_start - d) / (dt * rs)
        dsigma -= eta / (dt * rs)
    return sigma, dsigma


@kernel
def binder_force(d, d_start, rp_i, rp_j, E, eta, dt, d_peak=-1.0, lc_peak=0.0):
    """Binder contact force ``N = sigma A_ef,b`` [N] and tangent ``kt = -dN/dd`` [N/mm] (Eq. 11-13).

    ``A_ef,b = pi (lc/2)^2`` from the binder redistribution (Fig. 10, ``kernels.contact``), with its
    derivative from implicit differentiation. Zero for ``d >= rp_i + rp_j``; no tension cut here.
    """
    N, kt, _, _ = binder_force_warm(d, d_start, rp_i, rp_j, E, eta, dt, d_peak, lc_peak, -1.0)
    return N, kt


@kernel
def binder_force_warm(d, d_start, rp_i, rp_j, E, eta, dt, d_peak, lc_peak, w_guess):
    """:func:`binder_force` with the redistribution angle solve started from ``w_guess`` [rad].

    Returns ``(N, kt, w, dw_dd)``: the solved angle (-1 where none is solved) and its
    d-derivative, from which the caller predicts the guess of the next evaluation of the same bar
    (``kernels.contact.binder_contact_predicted``; any guess gives the same root).
    """
    if d >= rp_i + rp_j:
        return 0.0, 0.0, -1.0, 0.0
    area, darea, w, dw = effective_binder_area_warm(d, rp_i, rp_j, d_peak, lc_peak, w_guess)
    sigma, dsigma = binder_stress(d, d_start, rp_i, rp_j, E, eta, dt)
    return sigma * area, -(dsigma * area + sigma * darea), w, dw


@kernel
def binder_secant_stiffness(d, d_start, rp_i, rp_j, E, eta, dt):
    """Eq. 13's secant stiffness ``k = sigma A_ef,b / (eps d)`` [N/mm], the one the paper assembles.

    By construction ``k * eps * d`` is the binder force ``N`` of ``binder_force``; 0 if no overlap.
    """
    rs = rp_i + rp_j
    if d >= rs or d <= 0.0:
        return 0.0
    eps = (rs - d) / rs
    area, _ = effective_binder_area(d, rp_i, rp_j)
    sigma, _ = binder_stress(d, d_start, rp_i, rp_j, E, eta, dt)
    return sigma * area / (eps * d)


@kernel
def virtual_force(d, d_start, kv):
    """Virtual bar (section 3.3): ``N = kv (d_start - d)``, ``kt = kv``.

    The rest length is the length at the start of the step, so a virtual bar stores no load across
    steps: it steadies the lattice without carrying it.
    """
    return kv * (d_start - d), kv


@kernel
def bar_force(d, d_start, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, d_peak=-1.0, lc_peak=0.0):
    """Axial force, consistent tangent and type of one bar (Fig. 8, Eq. 9-13, section 3.3).

    Parameters
    ----------
    d, d_start : float
        Current centre distance and the distance at the start of the time step [mm].
    rc_i, rc_j : float
        Core radii Ric [mm] (>= 0).
    rp_i, rp_j : float
        Total radii Rp = Ric + t [mm] (Rp >= Ric).
    ks : float
        Surficial core stiffness [MPa/mm].
    E, eta : float
        Binder spring modulus [MPa] and dashpot viscosity [MPa s] (0 = no dashpot).
    dt : float
        Time step [s] (> 0 when ``eta > 0``).
    kv : float
        Virtual bar stiffness [N/mm].
    d_peak, lc_peak : float, optional
        The envelope peak of the pair of total radii (``kernels.contact.envelope_peak``), computed
        once per pair by a caller that has it; by default it is found as needed (slower).

    Returns
    -------
    N : float
        Axial force [N], compressive positive.
    kt : float
        ``-dN/dd`` [N/mm], >= 0.
    bar_type : int
        0 = none (virtual), 1 = binder, 2 = core.

    Notes
    -----
    Core if ``d <= rc_i + rc_j`` (and ``rc_i + rc_j > 0``), binder if ``rc_i + rc_j < d < rp_i +
    rp_j``, none otherwise. A core bar's force is the binder force at ``d`` plus
    ``k (rc_i + rc_j - d)``; every bar adds the virtual spring. A contact force below 0 (tension)
    leaves only the virtual spring and type 0.
    """
    N, kt, bar_type, _, _ = bar_force_warm(
        d, d_start, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, d_peak, lc_peak, -1.0
    )
    return N, kt, bar_type


@kernel
def bar_force_warm(d, d_start, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, d_peak, lc_peak, w_guess):
    """:func:`bar_force` with the binder angle solve started from ``w_guess`` [rad].

    Returns ``(N, kt, bar_type, w, dw_dd)``: the solved redistribution angle (-1 where none is
    solved) and its d-derivative, from which the lattice engine predicts the start of the next
    evaluation of the same bar, across Newton iterations and time steps
    (``kernels.assembly.assemble``).
    """
    nv, kvt = virtual_force(d, d_start, kv)
    rc = rc_i + rc_j
    rs = rp_i + rp_j
    bar_type = geometric_type(d, rc, rs)
    if bar_type == BAR_NONE:
        return nv, kvt, BAR_NONE, -1.0, 0.0
    nc = 0.0
    kc = 0.0
    w = -1.0
    dw = 0.0
    if rs > rc:
        nc, kc, w, dw = binder_force_warm(
            d, d_start, rp_i, rp_j, E, eta, dt, d_peak, lc_peak, w_guess
        )
    if bar_type == BAR_CORE:
        k = core_contact_stiffness(rc_i, rc_j, ks)
        nc += k * (rc - d)
        kc += k
    if nc < 0.0:
        return nv, kvt, BAR_NONE, w, dw
    return nc + nv, kc + kvt, bar_type, w, dw
