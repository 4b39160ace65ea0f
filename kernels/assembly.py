"""Stiffness and out-of-balance force of the bar lattice (paper Eq. 2-7, Fig. 6).

Within a time step the kinematics are linearised about the configuration at the step start (the
incremental lattice of section 2.2.2): bar ``e`` between particles ``i`` and ``j`` keeps its start
direction ``n`` and its length is ``d = d0 + n . (u_j - u_i)``. The bar laws (:mod:`kernels.laws`) are
non-linear in ``d``, so the step is solved by Newton-Raphson with the consistent tangent
``kt = -dN/dd`` (design.md: the paper's Eq. 13 secant gives the same equilibrium, more slowly). The
geometry is updated after each step, and the next step's bars start from the updated directions, so the
large rotations of compaction enter step by step, as in the paper.

Sign convention: ``N`` is compressive positive; it pushes ``i`` along ``-n`` and ``j`` along ``+n``.
``g`` is the sum of the forces on each degree of freedom (bars plus self-weight): zero at the free
degrees of freedom at equilibrium; ``-g`` is the reaction at a supported one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels.contact import predicted_angle
from kernels.laws import bar_force_warm, binder_force_warm, core_contact_stiffness

# _frozen_force's angle for a bar it did not evaluate: the bar's state is kept
KEEP_STATE = -2.0


def no_envelope_table(n: int):
    """``pcls, peak_d, peak_lc`` that make every bar find its envelope peak as needed."""
    return np.zeros(n, np.int64), np.full((1, 1), -1.0), np.zeros((1, 1))


@njit(cache=True)
def _frozen_force(d, d0, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, typ, d_peak, lc_peak, w_guess):
    """The law of ``kernels.laws.bar_force`` with the bar's contact/virtual state held fixed.

    A virtual bar keeps only its virtual spring; a contact bar keeps its binder (and, within
    ``Ric_i + Ric_j``, core) law even where the contact force is tensile (no cut-off). Freezing
    holds the tension cut-off (section 3.3), never the rigid cores: a virtual bar whose cores come
    to overlap within the step becomes a core bar (Fig. 8), otherwise two cores frozen as a virtual
    bar pass through each other unresisted. A core bar then keeps its core spring for the rest of
    the step, also where ``d`` opens past ``Ric_i + Ric_j`` (a linear spring, tension allowed until
    the bars are retyped after the step): core contacts can only be added within a frozen step, so
    the contact set cannot cycle and Newton ends (docs/robustness.md).
    """
    N = kv * (d0 - d)
    kt = kv
    rcs = rc_i + rc_j
    if typ == 0 and not (rcs > 0.0 and d <= rcs):
        return N, kt, 0, KEEP_STATE, 0.0
    rps = rp_i + rp_j
    out = 1
    w = -1.0
    dw = 0.0
    if rps > rcs and d < rps:
        nb, kb, w, dw = binder_force_warm(d, d0, rp_i, rp_j, E, eta, dt, d_peak, lc_peak, w_guess)
        N += nb
        kt += kb
    if rcs > 0.0 and (d <= rcs or typ == 2):
        k = core_contact_stiffness(rc_i, rc_j, ks)
        N += k * (rcs - d)
        kt += k
        out = 2
    return N, kt, out, w, dw


@njit(cache=True)
def assemble(
    x0, y0, ux, uy, bar_i, bar_j, nbars, perm, rc, rp,
    ks, E, eta, dt, kv, fext_y, ab, hb, g, bar_n, bar_type, bar_d, vw_x, vw_y, frozen, with_k,
    pcls, peak_d, peak_lc, bar_w,
):
    """Assemble the banded tangent stiffness ``ab`` and the nodal force sum ``g``.

    Degrees of freedom are numbered by the band order ``perm``: particle ``i`` owns rows
    ``2 perm[i]`` (x) and ``2 perm[i] + 1`` (y). ``ab`` is the lower band (``ab[r, hb - k] = K[r, r - k]``, kernels.solve)
    and must have ``hb + 1`` columns. ``vw_x``/``vw_y`` flag the virtual wall bars. With ``frozen`` the bars keep
    the contact/virtual state of ``bar_type`` (the types of the previous iteration). ``pcls``,
    ``peak_d``, ``peak_lc``: each particle's radius class and the envelope peaks of the class pairs
    (``kernels.contact.envelope_table``), so the bar laws skip the envelope search. Without
    ``with_k`` only the forces are assembled (``ab`` is left alone: it holds a factor). Writes each bar's force, type and length into ``bar_n``,
    ``bar_type`` and ``bar_d``. ``bar_w`` (``(nbars, 3)``): each bar's last evaluation of the
    binder redistribution (Fig. 10), the distance, the angle (-1: none) and its d-derivative; the
    angle solve starts from their first-order prediction and overwrites them. The result does not
    depend on them (to the 1e-12 of the angle solve), only the cost of the solve.
    """
    ndof = 2 * x0.shape[0]
    for r in range(ndof):
        g[r] = 0.0
    if with_k:
        for r in range(ndof):
            for k in range(hb + 1):
                ab[r, k] = 0.0
    for i in range(x0.shape[0]):
        p = 2 * perm[i]
        g[p + 1] += fext_y[i]
        # virtual wall bars (kernels.verification.virtual_wall_bars): kv, no stored load
        if vw_x[i] != 0:
            g[p] -= kv * ux[i]
            if with_k:
                ab[p, hb] += kv
        if vw_y[i] != 0:
            g[p + 1] -= kv * uy[i]
            if with_k:
                ab[p + 1, hb] += kv
    for e in range(nbars):
        i = bar_i[e]
        j = bar_j[e]
        dx = x0[j] - x0[i]
        dy = y0[j] - y0[i]
        d0 = (dx * dx + dy * dy) ** 0.5
        nx = dx / d0
        ny = dy / d0
        d = d0 + nx * (ux[j] - ux[i]) + ny * (uy[j] - uy[i])
        # start of the angle solve: first-order prediction from the bar's last evaluation
        wg = predicted_angle(d, bar_w[e, 0], bar_w[e, 1], bar_w[e, 2])
        if not frozen:
            N, kt, typ, w, dw = bar_force_warm(d, d0, rc[i], rc[j], rp[i], rp[j], ks, E, eta, dt,
                                               kv, peak_d[pcls[i], pcls[j]],
                                               peak_lc[pcls[i], pcls[j]], wg)
        else:
            N, kt, typ, w, dw = _frozen_force(d, d0, rc[i], rc[j], rp[i], rp[j], ks, E, eta, dt,
                                              kv, bar_type[e], peak_d[pcls[i], pcls[j]],
                                              peak_lc[pcls[i], pcls[j]], wg)
        if w != KEEP_STATE:
            bar_w[e, 0] = d
            bar_w[e, 1] = w
            bar_w[e, 2] = dw
        bar_n[e] = N
        bar_type[e] = typ
        bar_d[e] = d
        pi = 2 * perm[i]
        pj = 2 * perm[j]
        g[pi] -= N * nx
        g[pi + 1] -= N * ny
        g[pj] += N * nx
        g[pj + 1] += N * ny
        if not with_k:
            continue
        # A tensile Kelvin-Voigt stress on a widening contact area (a frozen contact opening
        # within the step) makes the consistent tangent -(dsigma A + sigma dA/dd) negative, and
        # K indefinite: the Cholesky would call it a mechanism. The matrix takes no less than the
        # virtual spring; the forces in g stay exact, so the equilibrium is the same
        # (docs/robustness.md).
        if kt < kv:
            kt = kv
        kxx = kt * nx * nx
        kxy = kt * nx * ny
        kyy = kt * ny * ny
        # diagonal blocks
        ab[pi, hb] += kxx
        ab[pi + 1, hb - 1] += kxy
        ab[pi + 1, hb] += kyy
        ab[pj, hb] += kxx
        ab[pj + 1, hb - 1] += kxy
        ab[pj + 1, hb] += kyy
        # off-diagonal block -kt n n^T between i and j, stored in the lower triangle
        lo = pi if pi > pj else pj
        hi = pj if pi > pj else pi
        ab[lo, hb - (lo - hi)] -= kxx
        ab[lo, hb - (lo - hi - 1)] -= kxy
        ab[lo + 1, hb - (lo + 1 - hi)] -= kxy
        ab[lo + 1, hb - (lo - hi)] -= kyy


@njit(cache=True)
def constrain(ab, hb, g, fixed):
    """Eliminate prescribed degrees of freedom: unit diagonal, zero row, column and right side."""
    ndof = g.shape[0]
    for r in range(ndof):
        if fixed[r]:
            g[r] = 0.0
            for k in range(1, hb + 1):
                ab[r, hb - k] = 0.0
                if r + k < ndof:
                    ab[r + k, hb - k] = 0.0
            ab[r, hb] = 1.0
