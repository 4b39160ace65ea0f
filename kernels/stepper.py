"""The compiled time loop of stage 2 (paper Fig. 3, sections 2.2-2.2.4).

One call advances the compaction step by step until the end, a requested stop (record buffer full,
snapshot, progress chunk), or an event that needs Python: the triangulation stopped being Delaunay
(rebuild it), a mechanism that retriangulation could not cure, a Newton solve that did not converge.
Every step is: check the triangulation, filter the bars (``d < c (Rp_i + Rp_j)``), put supports on
the particles touching the container and the imposed piston step on those under it, solve
equilibrium by Newton-Raphson, run the verifications (release tensile supports, support particles
that crossed a wall, re-solve), on a singular matrix widen the cut-off and retry, then move the
particles, push apart core overlaps and record the observables.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels.assembly import assemble, constrain
from kernels.lattice import delaunay_still_valid, filter_bars
from kernels.solve import PIVOT_RTOL, band_cholesky, band_solve
from kernels.verification import (
    FREE,
    assign_supports,
    push_apart_core_overlaps,
    reactions,
    refresh_supports,
    verify_supports,
    virtual_wall_bars,
)

# return codes of run_steps
DONE = 0
REBUILD = 1
STOP = 2  # a requested stop step was reached (snapshot or progress)
SINGULAR = 3
NO_CONVERGENCE = 4
UNSETTLED = 5  # the verifications still changed supports after max_verify re-solves
COINCIDENT = 6  # two bar ends at the same centre: no bar direction (the pair in bar_i/bar_j[0])
TOO_FAR = 7  # a particle moved more than MAX_MOVE of its radius in one step (it is in bar_i[0])

# The incremental lattice keeps each bar's start direction within a step (section 2.2.2): a particle
# that slides past its neighbours by a good part of its size in one step is no longer described by
# it (cores pass through each other, particles land on one spot). Such a step is refused.
MAX_MOVE = 0.5

# A support released and caught crossing again in the same step is held this many steps, unless its
# tension exceeds HOLD_SHARE of the reactions (kernels.verification.verify_supports)
HOLD_STEPS = 25
HOLD_SHARE = 1e-2

# Newton iterations with free bar typing before the types are frozen for the step
FREEZE_AFTER = 4
# backtracking: a correction that multiplies the out-of-balance force by more than BACKTRACK_GROWTH
# is halved, down to MIN_STEP_SHARE of it, before the iterate is accepted as is
BACKTRACK_GROWTH = 2.0
MIN_STEP_SHARE = 1.0 / 16.0
# A correction computed where the out-of-balance force already meets the tolerance (only the
# correction test is left) uses the factor already at hand, from an earlier iteration or step, if
# it was made with the same supports: near the solution the tangent changes little, and the residual
# and both tests are still evaluated exactly at the accepted state. At most MAX_CHEAP such
# corrections in a solve (more let a soft mode, a particle held by virtual bars only, wander
# between stale and fresh corrections: docs/robustness.md).
MAX_CHEAP = 1

# Round-off floor of the convergence tests, in units of machine epsilon times the box size: a
# residual force below ROUNDOFF * eps * L * |diag K| (the force of a displacement of ROUNDOFF ulps of
# the coordinates) and a correction below ROUNDOFF * eps * L * sqrt(n) count as converged whatever
# the reactions. Without it a step with no load on the lattice (the piston not yet on the packing, the
# stage-1 pre-stress relaxing) compares round-off with round-off and never converges
# (docs/robustness.md).
ROUNDOFF = 64.0
EPS = 2.220446049250313e-16

# istate slots
I_STEP = 0  # last completed step
I_RETRI = 1  # retriangulations (cut-off widenings) so far
I_NEWTON = 2  # Newton iterations so far
I_REBUILT = 3  # 1 when the triangulation was just rebuilt (skip the validity check once)
I_FAIL_ROW = 4  # failing degree of freedom of a singular matrix / step of a failure
I_REBUILDS = 5  # full triangulation rebuilds so far
I_VERIFY = 6  # verification re-solves so far
I_ASSEMBLIES = 7  # force-and-stiffness assemblies so far
I_FACTORS = 8  # factorisations so far
N_ISTATE = 9

# pstate slots (the predictor's state, kept with its history uxp, uyp)
P_COUNT = 0  # accepted steps in the history
P_KIND = 1  # the candidate in use (_predict)

# fstate slots
F_MAX_RES = 0
F_MAX_OVERLAP = 1
F_LAST_RES = 2
F_LAST_DU = 3  # relative correction of a Newton solve that did not converge
N_FSTATE = 4

# columns of the record buffer
R_STEP = 0
R_H = 1
R_BASE = 2
R_LEFT = 3
R_RIGHT = 4
R_TOP = 5
R_NBARS = 6
R_NNONE = 7
R_NBINDER = 8
R_NCORE = 9
R_NEWTON = 10
R_RES = 11
R_RETRI = 12
R_TENSION = 13
N_REC = 14


@njit(cache=True, inline="always")
def geometric_type(d, rc_sum, rp_sum):
    """Fig. 8: core if ``d <= Ric_i + Ric_j``, binder if below ``Rp_i + Rp_j``, else none."""
    if rc_sum > 0.0 and d <= rc_sum:
        return 2
    if d < rp_sum:
        return 1
    return 0


# Newton predictor candidates, from the free increments u_n (row 0 of the history), u_(n-1), ...:
# 0: u_n; 1: 2 u_n - u_(n-1) (smooth creep under the constant piston speed); 2: u_(n-1) and
# 3: 2 u_(n-1) - u_(n-3) (a lattice that alternates between two states from step to step: bars at
# the tension cut-off, Delaunay edges flipping back and forth; docs/performance.md). Each step uses
# the one that foresaw the last step best.
N_PRED_KINDS = 4
N_PRED_HISTORY = 4  # rows of the history arrays uxp, uyp
PRED_NEEDS = (1, 2, 2, 4)  # steps of history each candidate needs


@njit(cache=True, inline="always")
def _predict(h, i, kind):
    """Predicted free increment of particle ``i`` by candidate ``kind`` from history ``h``."""
    if kind == 0:
        return h[0, i]
    if kind == 1:
        return 2.0 * h[0, i] - h[1, i]
    if kind == 2:
        return h[1, i]
    return 2.0 * h[1, i] - h[3, i]


@njit(cache=True)
def _same_supports(fix_x, fix_y, fx, fy):
    """True when every particle has the supports ``fx``, ``fy`` (their increments follow)."""
    for i in range(fix_x.shape[0]):
        if fix_x[i] != fx[i] or fix_y[i] != fy[i]:
            return False
    return True


@njit(cache=True)
def _newton(
    x0, y0, ux, uy, bar_i, bar_j, nb, perm, rc, rp, ks, E, eta, dt, kv, fext_y,
    ab, hb, g, bar_n, bar_type, bar_d, fix_x, fix_y, px, py, fixed, du, tol, max_it,
    vw_x, vw_y, fixed_f, fac, lscale, pcls, peak_d, peak_lc, first, bar_w, abf, istate,
):
    """Newton-Raphson on the step's increments; returns (status, iterations, residual, fref, du).

    status: 0 converged, 1 singular (failing row in ``iterations``), 2 not converged. Convergence
    (section 2.2.2): the relative out-of-balance force ``|g_free| / fref`` and the relative
    correction ``|du| / |u|`` both below ``tol``. ``fref = |reactions| + |loads|``, raised to the
    round-off floor ``ROUNDOFF eps lscale |diag K| / tol`` when the lattice carries (almost) no load,
    and the correction test has the floor ``ROUNDOFF eps lscale sqrt(n)``: below them both norms
    are round-off (``lscale`` is the box size that sets the resolution of the coordinates).

    ``ab`` receives the tangent of each iterate; its factor is kept in ``abf`` (``fac[0] = 1``,
    supports ``fixed_f``) across iterations and steps, for the corrections of MAX_CHEAP.
    """
    n = x0.shape[0]
    ndof = 2 * n
    for i in range(n):
        p = 2 * perm[i]
        fixed[p] = fix_x[i] != FREE
        fixed[p + 1] = fix_y[i] != FREE
        if fixed[p]:
            ux[i] = px[i]
        if fixed[p + 1]:
            uy[i] = py[i]
    same = fac[0] == 1  # the factor at hand was made with these supports
    if same:
        for r in range(ndof):
            if fixed[r] != fixed_f[r]:
                same = False
                break
    cheap = 0
    dnorm = np.inf
    unorm = 0.0
    res = np.inf
    fref = 0.0
    ffloor = 0.0
    dfloor = ROUNDOFF * EPS * lscale * np.sqrt(ndof)
    lam = 1.0  # share of the last Newton correction applied (backtracking)
    rabs_prev = np.inf
    it = 0  # Newton corrections computed so far (backtracking halvings are not counted)
    while True:
        # A bar whose contact force crosses zero within the step switches between its contact law
        # and the virtual law (tension -> virtual, section 3.3): the force is continuous but its
        # slope jumps, and Newton can cycle across the kink. After FREEZE_AFTER iterations the
        # types are frozen for the rest of the step; they are reassigned after the step (2.2.3).
        frozen = it >= FREEZE_AFTER
        assemble(x0, y0, ux, uy, bar_i, bar_j, nb, perm, rc, rp, ks, E, eta, dt, kv, fext_y,
                 ab, hb, g, bar_n, bar_type, bar_d, vw_x, vw_y, frozen, True,
                 pcls, peak_d, peak_lc, bar_w)
        istate[I_ASSEMBLIES] += 1
        kd = 0.0
        for r in range(ndof):
            if not fixed[r]:
                kd += ab[r, hb] * ab[r, hb]
        ffloor = ROUNDOFF * EPS * lscale * np.sqrt(kd)
        rfree = 0.0
        rfix = 0.0
        for r in range(ndof):
            if fixed[r]:
                rfix += g[r] * g[r]
            else:
                rfree += g[r] * g[r]
        fl = 0.0
        for i in range(n):
            fl += fext_y[i] * fext_y[i]
        fref = np.sqrt(rfix) + np.sqrt(fl)
        if fref * tol < ffloor:
            fref = ffloor / tol
        rfree = np.sqrt(rfree)
        res = rfree / fref if fref > 0.0 else (0.0 if rfree == 0.0 else np.inf)
        if it > 0 and res <= tol and dnorm <= max(tol * unorm, dfloor):
            return 0, it, res, fref, 0.0
        if it >= max_it:
            break
        if it > 0 and rfree > BACKTRACK_GROWTH * rabs_prev and lam > MIN_STEP_SHARE:
            # Backtracking: the correction made the out-of-balance force grow (a kink of a bar
            # law, e.g. the cap of the binder redistribution or a contact onset, lies in between):
            # take half of it and look again, without a new factorisation.
            half = 0.5 * lam
            for i in range(n):
                p = 2 * perm[i]
                if not fixed[p]:
                    ux[i] -= half * du[p]
                if not fixed[p + 1]:
                    uy[i] -= half * du[p + 1]
            lam = half
            dnorm *= 0.5
            continue
        rabs_prev = rfree
        lam = 1.0
        it += 1
        if same and res <= tol and cheap < MAX_CHEAP:
            cheap += 1  # only the correction test is left: the factor at hand will do
        else:
            constrain(ab, hb, g, fixed)
            for r in range(ndof):
                for k in range(hb + 1):
                    abf[r, k] = ab[r, k]
            bad = band_cholesky(abf, ndof, hb, PIVOT_RTOL, first)
            istate[I_FACTORS] += 1
            if bad >= 0:
                fac[0] = 0
                return 1, bad, res, fref, 0.0
            fac[0] = 1
            same = True
            for r in range(ndof):
                fixed_f[r] = fixed[r]
        for r in range(ndof):
            du[r] = 0.0 if fixed[r] else g[r]
        band_solve(abf, ndof, hb, du, first)
        dn = 0.0
        un = 0.0
        for i in range(n):
            p = 2 * perm[i]
            if not fixed[p]:
                ux[i] += du[p]
                dn += du[p] * du[p]
            if not fixed[p + 1]:
                uy[i] += du[p + 1]
                dn += du[p + 1] * du[p + 1]
            un += ux[i] * ux[i] + uy[i] * uy[i]
        dnorm = np.sqrt(dn)
        unorm = np.sqrt(un)
        if not np.isfinite(dnorm):
            fac[0] = 0
            return 2, it + 1, np.inf, fref, np.inf
    return 2, max_it, res, fref, dnorm / max(unorm, dfloor)


@njit(cache=True)
def run_steps(
    # geometry and state (x, y updated in place)
    x, y, rc, rp, width, h0, step_dz, n_steps,
    # triangulation of the last rebuild
    triangles, quads, hull, edge_i, edge_j, perm, hb, scale, always_rebuild,
    # materials and numerics
    ks, E, eta, dt, kv, fext_y, strength,
    cutoff0, growth, max_retri, tol, max_it, max_verify, overlap_rtol,
    # stop schedule: record steps (sorted), stop steps (sorted), progress chunk
    record_steps, stop_steps, chunk,
    # outputs and work arrays
    rec, istate, fstate, uxp, uyp, pstate,
    keep, bar_i, bar_j, bar_n, bar_type, bar_d, ab, g, du, fixed,
    fix_x, fix_y, px, py, react, vw_x, vw_y, hold_until,
    pcls, peak_d, peak_lc, edge_w,
):
    """Advance the compaction; returns a code (DONE, REBUILD, STOP, SINGULAR, NO_CONVERGENCE,
    UNSETTLED).

    ``istate[I_STEP]`` is the last completed step; a call resumes after it. ``rec`` receives one
    row per step listed in ``record_steps`` (at the row of its index). The bars of the last step
    are left in ``bar_i``, ``bar_j``, ``bar_n``, ``bar_type``, ``bar_d`` (their count is returned in
    ``istate[I_FAIL_ROW]`` on STOP and DONE) for snapshots.
    """
    n = x.shape[0]
    x0 = np.empty(n)
    y0 = np.empty(n)
    ux = np.empty(n)
    uy = np.empty(n)
    released = np.zeros(n, np.int64)
    sfx = np.empty(n, np.int64)
    sfy = np.empty(n, np.int64)
    first = np.zeros(2 * n, np.int64)  # profile of the factor (kernels.solve)
    # the factor of the tangent (kernels.solve), kept across iterations and steps of this call:
    # abf, whether it holds one (fac[0] = 1) and the supports it was made with (fixed_f)
    abf = np.empty_like(ab)
    fac = np.zeros(1, np.int64)
    fixed_f = np.zeros(2 * n, np.bool_)
    bar_w = np.empty((edge_i.shape[0], 3))
    # the first solution of a step and its supports (taken back when the verifications return to
    # them)
    ux1 = np.empty(n)
    uy1 = np.empty(n)
    fx1 = np.empty(n, np.int64)
    fy1 = np.empty(n, np.int64)
    g1 = np.empty(2 * n)
    bn1 = np.empty(edge_i.shape[0])
    bt1 = np.empty(edge_i.shape[0], np.int64)
    bd1 = np.empty(edge_i.shape[0])
    res1 = 0.0
    fref1 = 0.0
    perr = np.zeros(N_PRED_KINDS)
    stol = 1e-6 * scale
    ctol = 1e-9 * scale
    lscale = max(width, h0)
    nrec = record_steps.shape[0]
    nstop = stop_steps.shape[0]
    # position in the schedules
    rk = np.searchsorted(record_steps, istate[I_STEP] + 1)
    sk = np.searchsorted(stop_steps, istate[I_STEP] + 1)
    steps_this_call = 0
    nb = 0
    while istate[I_STEP] < n_steps:
        step = istate[I_STEP] + 1
        if always_rebuild and istate[I_REBUILT] == 0:
            return REBUILD
        if istate[I_REBUILT] == 0:
            if not delaunay_still_valid(x, y, triangles, quads, hull, scale):
                return REBUILD
        istate[I_REBUILT] = 0
        h_old = h0 - step_dz * (step - 1)
        h_new = h0 - step_dz * step
        for i in range(n):
            x0[i] = x[i]
            y0[i] = y[i]
        if step == 1:
            assign_supports(x0, y0, rp, width, h_old, h_new, stol, fix_x, fix_y, px, py)
        for i in range(n):
            sfx[i] = fix_x[i]
            sfy[i] = fix_y[i]
        cutoff = cutoff0
        retries = 0
        it_step = 0
        res = 0.0
        fref = 0.0
        while True:
            nb = filter_bars(x0, y0, rp, edge_i, edge_j, cutoff, keep)
            for e in range(nb):
                bar_i[e] = edge_i[keep[e]]
                bar_j[e] = edge_j[keep[e]]
                for c in range(3):
                    bar_w[e, c] = edge_w[keep[e], c]
                if abs(x0[bar_i[e]] - x0[bar_j[e]]) + abs(y0[bar_i[e]] - y0[bar_j[e]]) <= ctol:
                    bar_i[0] = bar_i[e]
                    bar_j[0] = bar_j[e]
                    istate[I_FAIL_ROW] = step
                    return COINCIDENT
            for i in range(n):
                fix_x[i] = sfx[i]
                fix_y[i] = sfy[i]
            refresh_supports(x0, y0, rp, width, h_new, fix_x, fix_y, px, py)
            status = 0
            changes = 0
            # predictor (docs/model.md): the candidate of _predict that foresaw the last step best
            kind = pstate[P_KIND]
            for i in range(n):
                ux[i] = _predict(uxp, i, kind)
                uy[i] = _predict(uyp, i, kind)
                released[i] = 0
            have_first = False
            for vl in range(max_verify + 1):
                virtual_wall_bars(x0, y0, rp, width, h_old, cutoff, fix_x, fix_y, vw_x, vw_y)
                if have_first and _same_supports(fix_x, fix_y, fx1, fy1):
                    # The verifications put back the supports of the first solve (a support
                    # released for tension and caught crossing again): the first solution is the
                    # solution of this problem, already converged. Take it back instead of
                    # re-solving; the released particle keeps its support (released = 2).
                    ux[:] = ux1
                    uy[:] = uy1
                    g[:] = g1
                    bar_n[:nb] = bn1[:nb]
                    bar_type[:nb] = bt1[:nb]
                    bar_d[:nb] = bd1[:nb]
                    res = res1
                    fref = fref1
                else:
                    # a re-solve after a support change starts from the last solution
                    status, its, res, fref, drel = _newton(
                        x0, y0, ux, uy, bar_i, bar_j, nb, perm, rc, rp, ks, E, eta, dt, kv,
                        fext_y, ab, hb, g, bar_n, bar_type, bar_d, fix_x, fix_y, px, py, fixed,
                        du, tol, max_it, vw_x, vw_y, fixed_f, fac, lscale, pcls, peak_d, peak_lc,
                        first, bar_w, abf, istate,
                    )
                    if status == 1:
                        break
                    it_step += its
                    if status == 2:
                        istate[I_NEWTON] += it_step
                        istate[I_FAIL_ROW] = step
                        fstate[F_LAST_RES] = res
                        fstate[F_LAST_DU] = drel
                        return NO_CONVERGENCE
                    if not have_first:
                        have_first = True
                        ux1[:] = ux
                        uy1[:] = uy
                        fx1[:] = fix_x
                        fy1[:] = fix_y
                        g1[:] = g
                        bn1[:nb] = bar_n[:nb]
                        bt1[:nb] = bar_type[:nb]
                        bd1[:nb] = bar_d[:nb]
                        res1 = res
                        fref1 = fref
                changes = verify_supports(
                    x0, y0, ux, uy, rp, width, h_new, g, perm, strength, tol * fref, ctol,
                    vl < max_verify, fix_x, fix_y, px, py, released, step, hold_until,
                    HOLD_STEPS, HOLD_SHARE * fref,
                )
                if changes == 0:
                    break
                istate[I_VERIFY] += 1
            if status != 1:
                if changes != 0:
                    # the last re-solve still left a particle through a wall: never accept it
                    istate[I_NEWTON] += it_step
                    istate[I_FAIL_ROW] = step
                    return UNSETTLED
                break
            # section 2.2.3: a singular matrix (mechanism) -> retriangulate with a larger cut-off
            fac[0] = 0
            retries += 1
            istate[I_RETRI] += 1
            if retries > max_retri:
                istate[I_FAIL_ROW] = its  # failing degree of freedom
                istate[I_NEWTON] += it_step
                return SINGULAR
            cutoff *= growth
        # accept the step
        istate[I_NEWTON] += it_step
        for e in range(nb):
            for c in range(3):  # the start of each bar's angle solve in the next step
                edge_w[keep[e], c] = bar_w[e, c]
        for i in range(n):
            if ux[i] * ux[i] + uy[i] * uy[i] > (MAX_MOVE * rp[i]) ** 2:
                bar_i[0] = i
                istate[I_FAIL_ROW] = step
                return TOO_FAR
        # score the predictor candidates on this step's free increments, then add it to the history
        for k in range(N_PRED_KINDS):
            perr[k] = 0.0
        for i in range(n):
            ax = ux[i] if fix_x[i] == FREE else 0.0
            ay = uy[i] if fix_y[i] == FREE else 0.0
            for k in range(N_PRED_KINDS):
                ex = ax - _predict(uxp, i, k)
                ey = ay - _predict(uyp, i, k)
                perr[k] += ex * ex + ey * ey
        best = 0
        for k in range(1, N_PRED_KINDS):
            if pstate[P_COUNT] >= PRED_NEEDS[k] and perr[k] < perr[best]:
                best = k
        pstate[P_KIND] = best
        for i in range(n):
            x[i] = x0[i] + ux[i]
            y[i] = y0[i] + uy[i]
            for k in range(uxp.shape[0] - 1, 0, -1):
                uxp[k, i] = uxp[k - 1, i]
                uyp[k, i] = uyp[k - 1, i]
            uxp[0, i] = ux[i] if fix_x[i] == FREE else 0.0
            uyp[0, i] = uy[i] if fix_y[i] == FREE else 0.0
        pstate[P_COUNT] += 1
        if res > fstate[F_MAX_RES]:
            fstate[F_MAX_RES] = res
        fstate[F_LAST_RES] = res
        worst = push_apart_core_overlaps(
            x, y, rc, rp, width, h_new, bar_i, bar_j, nb, overlap_rtol
        )
        if worst > fstate[F_MAX_OVERLAP]:
            fstate[F_MAX_OVERLAP] = worst
        istate[I_STEP] = step
        steps_this_call += 1
        if rk < nrec and record_steps[rk] == step:
            reactions(g, perm, fix_x, fix_y, vw_x, vw_y, ux, uy, kv, react)
            rec[rk, R_STEP] = step
            rec[rk, R_H] = h_new
            rec[rk, R_BASE] = react[0]
            rec[rk, R_LEFT] = react[1]
            rec[rk, R_RIGHT] = react[2]
            rec[rk, R_TOP] = react[3]
            rec[rk, R_NBARS] = nb
            # Fig. 8 classifies a bar by its length; a contact in tension acts as a virtual bar
            # (section 3.3) but is still counted as the contact its length makes it
            c0 = 0
            c1 = 0
            c2 = 0
            ct = 0
            for e in range(nb):
                t = geometric_type(bar_d[e], rc[bar_i[e]] + rc[bar_j[e]], rp[bar_i[e]] + rp[bar_j[e]])
                if t == 0:
                    c0 += 1
                elif t == 1:
                    c1 += 1
                else:
                    c2 += 1
                if t != 0 and bar_type[e] == 0:
                    ct += 1
            rec[rk, R_NNONE] = c0
            rec[rk, R_NBINDER] = c1
            rec[rk, R_NCORE] = c2
            rec[rk, R_NEWTON] = it_step
            rec[rk, R_RES] = res
            rec[rk, R_RETRI] = retries
            rec[rk, R_TENSION] = ct
            rk += 1
        if sk < nstop and stop_steps[sk] == step:
            istate[I_FAIL_ROW] = nb
            return STOP
        if chunk > 0 and steps_this_call >= chunk:
            istate[I_FAIL_ROW] = nb
            return STOP
    istate[I_FAIL_ROW] = nb
    return DONE
