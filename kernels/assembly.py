"""Stiffness and out-of-balance force of the bar lattice (paper Eq. 2-7, Fig. 6).

Within a time step the kinematics are linearised about the configuration at the step start (the
incremental lattice of section 2.2.2): bar ``e`` between particles ``i`` and ``j`` keeps its start
direction ``n`` and its length is ``d = d0 + n . (u_j - u_i)``. The bar laws (:mod:`kernels.laws`) are
non-linear in ``d``, so the step is solved by Newton-Raphson with the consistent tangent
``kt = -dN/dd`` (docs/model.md, Equilibrium: the paper's Eq. 13 secant gives the same equilibrium, more slowly). The
geometry is updated after each step, and the next step's bars start from the updated directions, so the
large rotations of compaction enter step by step, as in the paper.

Sign convention: ``N`` is compressive positive; it pushes ``i`` along ``-n`` and ``j`` along ``+n``.
``g`` is the sum of the forces on each degree of freedom (bars plus self-weight): zero at the free
degrees of freedom at equilibrium; ``-g`` is the reaction at a supported one.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel
from kernels.contact import predicted_angle
from kernels.laws import (
    BAR_BINDER,
    BAR_CORE,
    BAR_NONE,
    bar_force_warm,
    binder_force_warm,
    core_contact_stiffness,
    geometric_type,
)

# _frozen_force's angle for a bar it did not evaluate: the bar's state is kept
KEEP_STATE = -2.0


def no_envelope_table(n: int):
    """``pcls, peak_d, peak_lc`` that make every bar find its envelope peak as needed."""
    return np.zeros(n, np.int64), np.full((1, 1), -1.0), np.zeros((1, 1))


@kernel
def _frozen_force(d, d0, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, typ, d_peak, lc_peak, w_guess,
                  release):  # fmt: skip
    """The law of ``kernels.laws.bar_force`` with the bar's contact/virtual state held fixed.

    A virtual bar keeps only its virtual spring; a contact bar keeps its binder (and, within
    ``Ric_i + Ric_j``, core) law even where the contact force is tensile (no cut-off). Freezing
    holds the tension cut-off (section 3.3), never the rigid cores: a virtual bar whose cores come
    to overlap within the step becomes a core bar (Fig. 8), otherwise two cores frozen as a virtual
    bar pass through each other unresisted. A core bar then keeps its core spring for the rest of
    the step, also where ``d`` opens past ``Ric_i + Ric_j`` (a linear spring, tension allowed until
    the bars are retyped after the step): core contacts can only be added within a frozen step, so
    the contact set cannot cycle and Newton ends (docs/robustness.md).

    With ``release`` a binder contact in tension whose tangent has fallen below the virtual
    stiffness ``kv`` is released to a virtual bar, and ``bars.law`` keeps it one for the rest of
    the step (section 3.3: "contacts subjected to tensile stress ... modeled as a 'no contact'
    material"). Such a contact is snapping off: the tensile stress acts on a binder area that
    shrinks as the bar opens, and ``kt = -(dsigma A + sigma dA/dd)`` turns negative near the
    binder's edge; held, its tangent is clamped to ``kv`` in the matrix (:func:`assemble`) and
    Newton crawls at a linear rate. Releases, like core onsets, only go one way within a step, so
    the contact set still cannot cycle (kernels.stepper.RELEASE_AFTER).
    """
    N = kv * (d0 - d)
    kt = kv
    rcs = rc_i + rc_j
    rps = rp_i + rp_j
    geo = geometric_type(d, rcs, rps)
    if typ == BAR_NONE and geo != BAR_CORE:
        return N, kt, BAR_NONE, KEEP_STATE, 0.0
    out = BAR_BINDER
    w = -1.0
    dw = 0.0
    if rps > rcs and geo != BAR_NONE:  # d < Rp_i + Rp_j
        nb, kb, w, dw = binder_force_warm(d, d0, rp_i, rp_j, E, eta, dt, d_peak, lc_peak, w_guess)
        N += nb
        kt += kb
    if geo == BAR_CORE or (rcs > 0.0 and typ == BAR_CORE):
        k = core_contact_stiffness(rc_i, rc_j, ks)
        N += k * (rcs - d)
        kt += k
        out = BAR_CORE
    if release and out == BAR_BINDER and N < 0.0 and kt < kv:
        return kv * (d0 - d), kv, BAR_NONE, KEEP_STATE, 0.0
    return N, kt, out, w, dw


@kernel
def assemble(x0, u, bars, nbars, perm, hb, particles, materials, dt, virtual, frozen, release, with_k,
             clear, ab, g):  # fmt: skip
    """Assemble the banded tangent stiffness ``ab`` and the nodal force sum ``g`` (Eq. 2-7).

    ``x0`` and ``u`` are ``(n, 2)``: the positions at the step start and the step's increments
    (:func:`assemble_nd` takes any dimension ``D``).
    Degrees of freedom are numbered by the band order ``perm``: particle ``i`` owns rows
    ``D perm[i] + a`` for its axes ``a``. ``ab`` is the lower band (``ab[r, hb - k] = K[r, r - k]``,
    kernels.solve) and must have ``hb + 1`` columns. ``virtual`` (``(n, D)``, kernels.records.Contacts)
    flags the virtual wall bars. With ``frozen`` the bars keep the contact/virtual state of
    ``bars.law`` (the laws of the previous iteration), and with ``release`` as well the contacts
    that snap off in tension are released (:func:`_frozen_force`). ``particles.pcls``, ``peak_d``,
    ``peak_lc``: each particle's radius class and the envelope peaks of the class pairs
    (``kernels.contact.envelope_table``), so the bar laws skip the envelope search. Without ``with_k``
    only the forces are assembled (``ab`` is left alone: it holds a factor); with it and ``clear``
    the band is zeroed first (without ``clear`` the caller zeroed the entries the lattice can fill:
    kernels.stepper._newton: the sparse factor's pattern). ``dt`` [s] is the
    duration of the step (the dashpot rate of Eq. 8). Writes each bar's force, law and length into
    ``bars.force``, ``bars.law`` and ``bars.length``. ``bars.w``: each bar's last evaluation of the
    binder redistribution (Fig. 10), the distance, the angle (-1: none) and its d-derivative; the
    angle solve starts from their first-order prediction and overwrites them. The result does not
    depend on them (to the 1e-12 of the angle solve), only the cost of the solve.
    """
    kv = materials.kv
    _loads_and_wall_bars(x0, u, perm, hb, particles, kv, virtual, with_k, clear, ab, g)
    # the planar lattice, written out with the records' arrays as locals: the hot path of stage 2
    bar_i = bars.i
    bar_j = bars.j
    bw = bars.w
    bar_force = bars.force
    bar_law = bars.law
    bar_length = bars.length
    rc = particles.rc
    rp = particles.rp
    pcls = particles.pcls
    peak_d = particles.peak_d
    peak_lc = particles.peak_lc
    ks = materials.ks
    E = materials.E
    eta = materials.eta
    for e in range(nbars):
        i = bar_i[e]
        j = bar_j[e]
        dx = x0[j, 0] - x0[i, 0]
        dy = x0[j, 1] - x0[i, 1]
        d0 = (dx * dx + dy * dy) ** 0.5
        nx = dx / d0
        ny = dy / d0
        d = d0 + nx * (u[j, 0] - u[i, 0]) + ny * (u[j, 1] - u[i, 1])
        # start of the angle solve: first-order prediction from the bar's last evaluation
        wg = predicted_angle(d, bw[e, 0], bw[e, 1], bw[e, 2])
        ci = pcls[i]
        cj = pcls[j]
        if not frozen:
            N, kt, typ, w, dw = bar_force_warm(d, d0, rc[i], rc[j], rp[i], rp[j], ks, E, eta, dt,
                                               kv, peak_d[ci, cj], peak_lc[ci, cj], wg)
        else:
            N, kt, typ, w, dw = _frozen_force(d, d0, rc[i], rc[j], rp[i], rp[j], ks, E, eta, dt,
                                              kv, bar_law[e], peak_d[ci, cj], peak_lc[ci, cj], wg,
                                              release)  # fmt: skip
        if w != KEEP_STATE:
            bw[e, 0] = d
            bw[e, 1] = w
            bw[e, 2] = dw
        bar_force[e] = N
        bar_law[e] = typ
        bar_length[e] = d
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
        stamp_planar(ab, hb, pi, pj, kt, nx, ny)


@njit(cache=True, inline="always")
def stamp_planar(ab, hb, pi, pj, kt, nx, ny):
    """Add a planar bar's stiffness ``kt n n^T`` (Eq. 2-7) between the rows ``pi`` and ``pj`` of
    its two particles to the lower band ``ab``: the two diagonal blocks and the off-diagonal one."""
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


@kernel
def _loads_and_wall_bars(x0, u, perm, hb, particles, kv, virtual, with_k, clear, ab, g):
    """Start the assembly: zero ``g`` (and ``ab`` with ``clear``), add the loads and the virtual
    wall bars."""
    n = x0.shape[0]
    dim = x0.shape[1]
    ndof = dim * n
    for r in range(ndof):
        g[r] = 0.0
    if with_k and clear:
        for r in range(ndof):
            for k in range(hb + 1):
                ab[r, k] = 0.0
    for i in range(n):
        p = dim * perm[i]
        for a in range(dim):
            g[p + a] += particles.fext[i, a]
            # virtual wall bars (kernels.verification.virtual_wall_bars): kv, no stored load
            if virtual[i, a] >= 0:
                g[p + a] -= kv * u[i, a]
                if with_k:
                    ab[p + a, hb] += kv


@kernel
def assemble_nd(x0, u, bars, nbars, perm, hb, particles, materials, dt, virtual, frozen, release,
                with_k, clear, ab, g):  # fmt: skip
    """:func:`assemble` for positions of any dimension ``D`` (``D x D`` blocks)."""
    _loads_and_wall_bars(x0, u, perm, hb, particles, materials.kv, virtual, with_k, clear, ab, g)
    _bars_nd(x0, u, bars, nbars, perm, hb, particles, materials, dt, frozen, release, with_k, ab, g)


@kernel
def _bar_law(e, d, d0, i, j, bars, particles, materials, dt, frozen, release):
    """The law of bar ``e`` at length ``d`` (start length ``d0``): ``(N, kt)``; keeps its state.

    :func:`assemble` for other dimensions than 2 (the planar loop has it written out).
    """
    rc = particles.rc
    rp = particles.rp
    pcls = particles.pcls
    bw = bars.w
    ci = pcls[i]
    cj = pcls[j]
    wg = predicted_angle(d, bw[e, 0], bw[e, 1], bw[e, 2])
    if not frozen:
        N, kt, typ, w, dw = bar_force_warm(
            d, d0, rc[i], rc[j], rp[i], rp[j], materials.ks, materials.E, materials.eta, dt,
            materials.kv, particles.peak_d[ci, cj], particles.peak_lc[ci, cj], wg,
        )  # fmt: skip
    else:
        N, kt, typ, w, dw = _frozen_force(
            d, d0, rc[i], rc[j], rp[i], rp[j], materials.ks, materials.E, materials.eta, dt,
            materials.kv, bars.law[e], particles.peak_d[ci, cj], particles.peak_lc[ci, cj], wg,
            release,
        )  # fmt: skip
    if w != KEEP_STATE:
        bw[e, 0] = d
        bw[e, 1] = w
        bw[e, 2] = dw
    bars.force[e] = N
    bars.law[e] = typ
    bars.length[e] = d
    return N, (materials.kv if kt < materials.kv else kt)


@compiled_only
def _bars_nd(x0, u, bars, nbars, perm, hb, particles, materials, dt, frozen, release, with_k, ab, g):
    """:func:`_bars_2d` for any dimension: D x D blocks ``kt n n^T`` (the same numbers for D = 2)."""
    dim = x0.shape[1]
    nv = np.empty(dim)
    for e in range(nbars):
        i = bars.i[e]
        j = bars.j[e]
        s = 0.0
        for a in range(dim):
            nv[a] = x0[j, a] - x0[i, a]
            s += nv[a] * nv[a]
        d0 = s**0.5
        d = d0
        for a in range(dim):
            nv[a] = nv[a] / d0
            d += nv[a] * (u[j, a] - u[i, a])
        N, kt = _bar_law(e, d, d0, i, j, bars, particles, materials, dt, frozen, release)
        pi = dim * perm[i]
        pj = dim * perm[j]
        for a in range(dim):
            g[pi + a] -= N * nv[a]
            g[pj + a] += N * nv[a]
        if not with_k:
            continue
        # + on both diagonal blocks (lower triangle), - between i and j
        lo = pi if pi > pj else pj
        hi = pj if pi > pj else pi
        for a in range(dim):
            for b in range(dim):
                kab = kt * nv[min(a, b)] * nv[max(a, b)]
                if b <= a:
                    ab[pi + a, hb - (a - b)] += kab
                    ab[pj + a, hb - (a - b)] += kab
                ab[lo + a, hb - (lo + a - hi - b)] -= kab


@kernel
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


def assemble_lattice(pos, u, edge_i, edge_j, perm, hb, particles, materials, dt, bar_w=None,
                     virtual=None, frozen=False, release=False):  # fmt: skip
    """Python wrapper of :func:`assemble` over every given edge (tests, benchmarks).

    Returns ``(ab, g, bars)``: the lower band of the tangent, the nodal force sum and the
    :class:`kernels.records.Bars` with each bar's force, law and length.
    """
    from kernels.records import NO_WALL, new_bars

    pos = np.ascontiguousarray(pos, dtype=np.float64)
    u = np.ascontiguousarray(u, dtype=np.float64)
    n, dim = pos.shape
    ne = len(edge_i)
    bars = new_bars(ne)
    bars.i[:ne] = edge_i
    bars.j[:ne] = edge_j
    bars.w[:] = -1.0 if bar_w is None else bar_w
    if virtual is None:
        virtual = np.full((n, dim), NO_WALL, np.int64)
    ab = np.zeros((dim * n, hb + 1))
    g = np.zeros(dim * n)
    kernel = assemble if dim == 2 else assemble_nd
    kernel(pos, u, bars, ne, np.asarray(perm, np.int64), int(hb), particles, materials, float(dt),
           virtual, frozen, release, True, True, ab, g)  # fmt: skip
    return ab, g, bars


def particles_record(rc, rp, fext=None, envelope=True):
    """A :class:`kernels.records.Particles` of the radii (no load unless ``fext`` (n, D) is given)."""
    from kernels.contact import envelope_table
    from kernels.records import Particles

    rc = np.ascontiguousarray(rc, dtype=np.float64)
    rp = np.ascontiguousarray(rp, dtype=np.float64)
    n = len(rp)
    table = envelope_table(rp) if envelope else no_envelope_table(n)
    fext = np.zeros((n, 2)) if fext is None else np.ascontiguousarray(fext, dtype=np.float64)
    return Particles(rc, rp, fext, *table, fext.copy())


def materials_record(ks, E, eta, kv, wall_strength=0.0):
    """A :class:`kernels.records.Materials` from plain numbers."""
    from kernels.records import Materials

    return Materials(float(ks), float(E), float(eta), float(kv), float(wall_strength))
