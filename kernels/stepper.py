"""The compiled time loop of stage 2 (paper Fig. 3, sections 2.2-2.2.4).

One call advances the compaction step by step until the end, a requested stop (snapshot, progress
chunk), or an event that needs Python: the triangulation stopped being Delaunay (rebuild it), a
mechanism that retriangulation could not cure, a Newton solve that did not converge. Every step is:
check the triangulation, filter the bars (``d < c (Rp_i + Rp_j)``), put supports on the particles
touching the container and the imposed step on those under a moving wall, solve equilibrium by
Newton-Raphson, run the verifications (release tensile supports, support particles that crossed a
wall, re-solve), on a singular matrix widen the cut-off and retry, then move the particles, push
apart core overlaps and record the observables.

Inputs and state are the named records of :mod:`kernels.records`; time is state (``State.t``, in
ticks of ``Schedule.dt_s``), and a step never passes a scheduled record, stop or the end.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel
from kernels.assembly import assemble, constrain
from kernels.lattice import brace_bars, delaunay_still_valid, filter_bars
from kernels.laws import BAR_NONE, geometric_type
from kernels.records import NO_WALL, Materials
from kernels.solve import PIVOT_RTOL, _cholesky_2x2, band_solve
from kernels.supernodal import supernodal_factor, supernodal_pcg, supernodal_solve
from kernels.verification import (
    assign_supports,
    box_bounds,
    coulomb_backslide,
    coulomb_excess,
    friction_loads,
    normal_force,
    push_apart_core_overlaps,
    reactions,
    refresh_supports,
    verify_supports,
    virtual_wall_bars,
    wall_offsets,
)

# return codes of run_steps (what Python does with each: ensemble.compaction.compact)
DONE = 0  # the end of the schedule was reached
REBUILD = 1  # the triangulation is no longer Delaunay: rebuild it and call again
STOP = 2  # a scheduled stop (snapshot) or the progress chunk was reached: call again to go on
SINGULAR = 3  # a mechanism the cut-off widenings could not cure (Failure.particle, .axis)
NO_CONVERGENCE = 4  # Newton did not converge (Failure.residual, .correction)
UNSETTLED = 5  # the verifications still changed supports after max_verify re-solves
COINCIDENT = 6  # two bar ends at one centre: no bar direction (Failure.particle, .other)
TOO_FAR = 7  # a particle moved more than MAX_MOVE of its radius in one step (Failure.particle)
OVERLOADED = 8  # load control: a core overlap past Loading.overlap_limit, or the plate past offset_limit
RETRY = -1  # internal: solve the same step again as a rearrangement pass

# The incremental lattice keeps each bar's start direction within a step (section 2.2.2): a particle
# that slides past its neighbours by a good part of its size in one step is no longer described by
# it (cores pass through each other, particles land on one spot). Such a step is refused.
MAX_MOVE = 0.5

# Rearrangement (docs/model.md): a particle that would jump by more than MAX_MOVE of its radius
# although halving the step did not shrink its motion (by SHRINK at least) has lost the contacts
# that held it. It is moved to its next resting place in passes with the piston held and time
# stopped, in which every particle that would jump is tied to its start by a spring sized to let it
# move about RELAX_MOVE of its radius: a per-particle trust region (the regularised step (B + lam
# I) p = -g of a trust-region method, Nocedal and Wright, Numerical Optimization, 2nd ed., 4.3),
# with the triangulation refreshed between passes. A pass in which a particle still moves more than
# MAX_MOVE tightens its tether TIGHTEN-fold, at most MAX_TIGHTEN times, and after each pass every
# tether is resized to the force it held over RELAX_MOVE Rp (one that held almost nothing, below
# REST_SHARE of its particle's load, is removed). A pass
# (with no tightening) in which no tether held more than REST_SHARE of its particle's load (the
# sum of its bar forces and its weight) has found rest: a jump left belongs to the step
# (cut-back). A jump of less than JUMP times the walls' increment is the step's too, and at most
# MAX_PASSES passes are made a step. A Newton solve that did not converge is treated as a jump
# when its last iterate moved a particle more than MAX_MOVE of its radius.
SHRINK = 0.75
JUMP = 2.0
RELAX_MOVE = 0.25
TIGHTEN = 4.0
MAX_TIGHTEN = 8
REST_SHARE = 1e-2
MAX_PASSES = 256

# A support released and caught crossing again in the same step is held for HOLD_TICKS (time, in
# ticks of the configured step), unless its tension exceeds HOLD_SHARE of the reactions
# (kernels.verification.verify_supports)
HOLD_TICKS = 25.0
HOLD_SHARE = 1e-2

# a sub-step cut back after a failure grows back (doubles) after this many successes in a row
GROW_AFTER = 2

# Adaptive steps (run_steps' step_tol not None; docs/model.md). The local error of a step is estimated by
# the difference between the Newton predictor (an explicit extrapolation of the last free
# increments, _predict) and the solution, the largest over the particles in units of each one's
# radius Rp: for smooth creep both the predictor's error and the backward-Euler dashpot rate's
# (Eq. 8) local error are O(dt^2), so the difference measures the step's local error (Milne's
# device; Hairer, Norsett and Wanner, Solving ODEs I, 2nd ed., III.5, and the step-size
# controller of II.4). A step whose estimate exceeds step_tol is refused and taken again
# at dt * max(FAC_MIN, SAFETY (tol / err)^(1/2)); an accepted one sets the next step by the same
# rule, at most FAC_MAX times longer and never past Schedule.dt_max. A refused step whose retry at
# a shorter step shrank its estimate by less than the square root of the step ratio holds a jump
# that does not belong to the step (a support released, a contact lost: the same for any step) and
# is accepted; so is the next step, whose predictor extrapolates that jump, both at the same step.
# The estimate's floor is Newton's own error in the increments (compaction.tolerance): measured on
# paper-section4, a tolerance of 1e-4 Rp drove the steps down to 1e-8 s, 1e-3 does not. Adaptive
# steps also keep the virtual bars' drag of fixed steps of Schedule.dt (run_steps, docs/model.md).
SAFETY = 0.8
FAC_MIN = 0.2
FAC_MAX = 2.0

# Newton iterations with free bar typing before the types are frozen for the step
FREEZE_AFTER = 4
# A Newton solve that did not converge is searched for a cycle: its residuals of the last
# CYCLE_MEMORY corrections repeating with some period p (two periods agreeing to CYCLE_RTOL). A cycle
# is a kink of a contact or wall law that the iterates keep crossing, which more iterations do not
# cure (the stop's advice says so, ensemble.compaction; docs/robustness.md).
CYCLE_MEMORY = 16
CYCLE_RTOL = 1e-6
# Newton iterations after which a frozen contact that snaps off in tension (its tangent below the
# virtual stiffness) is released to a virtual bar for the rest of the step (section 3.3; the bar
# law: kernels.assembly._frozen_force). Held, its negative tangent is clamped to kv in the matrix,
# and Newton crawls at a linear rate (0.89 an iteration measured on the fixed-wall PC0.25 packing
# that stopped at 11 %, docs/robustness.md). A frozen step converges in one or two more iterations
# where no contact snaps off, so the release waits FREEZE_AFTER more.
RELEASE_AFTER = 2 * FREEZE_AFTER
# backtracking: a correction that multiplies the out-of-balance force by more than BACKTRACK_GROWTH
# is halved, down to MIN_STEP_SHARE of it, before the iterate is accepted as is
BACKTRACK_GROWTH = 2.0
MIN_STEP_SHARE = 1.0 / 16.0
# Trust region on a correction: a Newton correction that would move some particle by more than
# TRUST_MOVE x its radius is scaled down as a whole until none moves more (a damped Newton step,
# Deuflhard, Newton Methods for Nonlinear Problems, 2004, section 3.1; the bound is on each
# particle's motion, as the rearrangement's tethers bound it over a pass). Such a correction comes
# from a particle held by soft bars only (virtual ones, or frozen contacts in tension): where the
# out-of-balance force already meets the tolerance, a few 1e-4 of the reactions on a virtual
# stiffness of 2e-3 N/mm is a correction of millimetres, which the step's linearised bars (their
# start directions) cannot follow, and Newton then wandered between far states until it stopped
# (fixed walls on the section 6 scenes: docs/robustness.md). A convergent solve's corrections are
# far smaller, so the bound leaves it alone; a particle that must travel further gets there in
# several corrections, re-linearised at each, or is a jump for the step control (MAX_MOVE).
TRUST_MOVE = 0.25
# A correction computed where the out-of-balance force already meets the tolerance (only the
# correction test is left) uses the factor already at hand, from an earlier iteration or step, if
# it was made with the same supports: near the solution the tangent changes little, and the residual
# and both tests are still evaluated exactly at the accepted state. At most MAX_CHEAP such
# corrections in a solve (more let a soft mode, a particle held by virtual bars only, wander
# between stale and fresh corrections: docs/robustness.md).
MAX_CHEAP = 1
# Large lattices (the sparse factor, compaction.sparse_min_dof): a correction is first solved by
# conjugate gradients on its tangent, preconditioned with the factor at hand (the tangent of an
# earlier iterate or step, kept across steps and calls: it differs by the bars whose law or
# stiffness moved and the supports that changed, a low-rank change the iterations absorb). The
# tangent is factored afresh only when Numerics.krylov_max iterations (compaction.krylov_iterations)
# do not bring the linear residual to KRYLOV_ETA of the out-of-balance force or KRYLOV_SHARE of
# Newton's tolerance: an inexact Newton method (Dembo, Eisenstat and Steihaug, SIAM J. Numer. Anal.
# 19, 1982), whose next residual is at most KRYLOV_ETA of this one plus Newton's quadratic term; the
# convergence tests are Newton's, evaluated exactly. docs/performance.md, Scale, has the counts.
KRYLOV_ETA = 1e-3
KRYLOV_SHARE = 0.1

# Round-off floor of the convergence tests, in units of machine epsilon times the box size: a
# residual force below ROUNDOFF * eps * L * |diag K| (the force of a displacement of ROUNDOFF ulps of
# the coordinates) and a correction below ROUNDOFF * eps * L * sqrt(n) count as converged whatever
# the reactions. Without it a step with no load on the lattice (the piston not yet on the packing, the
# stage-1 pre-stress relaxing) compares round-off with round-off and never converges
# (docs/robustness.md).
ROUNDOFF = 64.0
EPS = 2.220446049250313e-16

# support and coincidence tolerances, in units of the mean particle radius
SUPPORT_RTOL = 1e-6  # a rim this close to a wall at the start touches it
CROSS_RTOL = 1e-9  # a rim past a wall by more than this crossed it; centres closer coincide

# _newton's status
CONVERGED = 0
NEWTON_SINGULAR = 1
NEWTON_FAILED = 2

# columns of the record buffer: scalars, then each wall's normal reaction, its offset and its
# tangential force along the next axis ((axis + 1) mod D: the one tangential axis in 2D)
R_STEP = 0
R_T = 1  # time [ticks]
R_NBARS = 2
R_NNONE = 3
R_NBINDER = 4
R_NCORE = 5
R_NEWTON = 6
R_RES = 7
R_RETRI = 8
R_TENSION = 9
R_APPLIED = 10  # load control: the applied force [N] (0 under displacement control)
R_EVENT = 11  # load control: EVENT_* of the row
R_LEVEL = 12  # load control: the load level (index of Loading.levels)
R_EXCESS = 13  # Coulomb walls: the largest |T| - mu N of a sticking contact since the last row [N]
R_WALLS = 14  # reaction of wall w in column R_WALLS + w, offset R_WALLS + W + w, shear R_WALLS + 2W + w


# load control's record events (column R_EVENT)
EVENT_NONE = 0
EVENT_SEATED = 1  # the plate was put down on the packing's top at the start of this step
EVENT_RAMPED = 2  # the step ended a ramp: the level's full force is on
EVENT_HELD = 3  # the step ended a hold: the held state of the level


def record_columns(n_walls: int) -> int:
    """Width of the record buffer for ``n_walls`` walls."""
    return R_WALLS + 3 * n_walls


# Newton predictor candidates, from the free increments u_n (row 0 of the history), u_(n-1), ...:
# 0: u_n; 1: 2 u_n - u_(n-1) (smooth creep under the constant piston speed); 2: u_(n-1) and
# 3: 2 u_(n-1) - u_(n-3) (a lattice that alternates between two states from step to step: bars at
# the tension cut-off, Delaunay edges flipping back and forth; docs/performance.md). Each step uses
# the one that foresaw the last step best. Each candidate is a * h[p] - b * h[q] with weights that
# scale the history by the step sizes (1 and 0, or 2 and 1, for equal steps).
N_PRED_KINDS = 4
N_PRED_HISTORY = 4  # rows of Predictor.hist
PRED_NEEDS = (1, 2, 2, 4)  # steps of history each candidate needs


@kernel
def _pred_weights(dts, dt, wts):
    """The weights ``a, b`` of each candidate for a step of ``dt`` after steps ``dts`` (newest first).

    Velocities ``h[k] / dts[k]``: candidate 0 carries the last one over the new step, candidate 1
    extrapolates the last two linearly to the middle of the new step, candidates 2 and 3 do the
    same with the steps one period back.
    """
    wts[0, 0] = dt / dts[0]
    wts[0, 1] = 0.0
    c = (dts[0] + dt) / (dts[0] + dts[1])
    wts[1, 0] = dt * (1.0 + c) / dts[0]
    wts[1, 1] = dt * c / dts[1]
    wts[2, 0] = dt / dts[1]
    wts[2, 1] = 0.0
    wts[3, 0] = 2.0 * dt / dts[1]
    wts[3, 1] = dt / dts[3]


@njit(cache=True, inline="always")
def _predict(h, wts, i, a, kind):
    """Predicted free increment of axis ``a`` of particle ``i`` by candidate ``kind``."""
    if kind == 0:
        return wts[0, 0] * h[0, i, a]
    if kind == 1:
        return wts[1, 0] * h[0, i, a] - wts[1, 1] * h[1, i, a]
    if kind == 2:
        return wts[2, 0] * h[1, i, a]
    return wts[3, 0] * h[1, i, a] - wts[3, 1] * h[3, i, a]


@compiled_only
def _uses_krylov(sparse, numerics):
    """The corrections go first to conjugate gradients on a kept sparse factor (KRYLOV_ETA)."""
    return sparse is not None and numerics.krylov_max > 0


@compiled_only
def _gather(sparse, ab):
    """The band ``ab``'s entries on the sparse pattern into ``sparse.Ax``, in the factor's order."""
    for s in range(sparse.Ai.shape[0]):
        sparse.Ax[s] = ab[sparse.br[s], sparse.bk[s]]


@kernel
def _factor(work, sparse, abf, ndof, hb, dim):
    """Factor the constrained tangent in ``abf``: in place in the band, or (a ``sparse`` record,
    not None) as the supernodal L D L^T of kernels.supernodal. Returns -1, or the failing row of the
    band order."""
    if sparse is None:
        # the loop is planar (run_steps): its 2 x 2 kernel directly, so that band_cholesky's
        # dispatch does not compile the D x D one into every module of the loop (docs/performance.md,
        # Cold compile without wrappers)
        if dim != 2:
            raise ValueError("_factor: planar lattices only (dim must be 2)")
        return _cholesky_2x2(abf, ndof, hb, PIVOT_RTOL, work.first)
    _gather(sparse, abf)
    bad = supernodal_factor(sparse.sn, sparse.Ax, PIVOT_RTOL)
    return -1 if bad < 0 else sparse.qi[bad]


@kernel
def _solve(work, sparse, abf, ndof, hb, x):
    """``x = K^-1 x`` with the factor at hand (:func:`_factor`), in the band order."""
    if sparse is None:
        band_solve(abf, ndof, hb, x, work.first)
        return
    y = sparse.x
    for r in range(ndof):
        y[sparse.q[r]] = x[r]
    supernodal_solve(sparse.sn, y)
    for r in range(ndof):
        x[r] = y[sparse.q[r]]


@compiled_only
def _loose_particle(ab, hb, fixed, dim):
    """The first band row of a particle whose own diagonal block fails the factor's pivot test
    (PIVOT_RTOL): a free row with nothing on its diagonal, or in 2D a particle whose bars are all
    along one line (its block ``k n n^T`` of rank one). Every factorisation of the tangent fails
    there or earlier (eliminating more rows only lowers a pivot of a positive semi-definite
    matrix): a mechanism, found without one. Returns -1 if there is none. A rigid cluster floating
    free of the rest is a mechanism this does not see (only a factorisation does)."""
    ndof = fixed.shape[0]
    for p in range(0, ndof, dim):
        for a in range(dim):
            r = p + a
            if not fixed[r] and not ab[r, hb] > 0.0:
                return r
        if dim == 2 and not fixed[p] and not fixed[p + 1]:
            a00 = ab[p, hb]
            a11 = ab[p + 1, hb]
            a10 = ab[p + 1, hb - 1]
            if not a11 - a10 * a10 / a00 > PIVOT_RTOL * a11:
                return p + 1
    return -1


@compiled_only
def _krylov(sparse, ab, ndof, g, fixed, du, atol, max_it):
    """``du = K^-1 g`` on the free rows by conjugate gradients on the constrained tangent in ``ab``,
    preconditioned with the sparse factor at hand (KRYLOV_ETA); returns the iterations, or -1 if
    ``max_it`` did not reach ``atol`` (then ``du`` is undefined and the tangent must be factored)."""
    _gather(sparse, ab)
    b = sparse.fw
    for r in range(ndof):
        b[sparse.q[r]] = 0.0 if fixed[r] else g[r]
    y = sparse.x
    its = supernodal_pcg(ndof, sparse.Ap, sparse.Ai, sparse.Ax, sparse.sn, b, y, sparse.cg, atol,
                         max_it)  # fmt: skip
    if its < 0:
        return -1
    for r in range(ndof):
        du[r] = y[sparse.q[r]]
    return its


@compiled_only
def _woodbury(work, sparse, abf, hb, rows, wbuf, x):
    """``x = (K + U V^T)^-1 g`` from ``x = K^-1 g``: ``U`` the unit columns ``rows``, ``V^T`` the
    first m rows of ``wbuf`` (m x ndof, flat), ``abf`` the factor of ``K``
    (Sherman-Morrison-Woodbury); the rest of ``wbuf`` is work space."""
    m = rows.shape[0]
    ndof = x.shape[0]
    wv = wbuf[: m * ndof]
    wz = wbuf[m * ndof : 2 * m * ndof]
    wm = wbuf[2 * m * ndof : 2 * m * ndof + m * m]
    wr = wbuf[2 * m * ndof + m * m :]
    for k in range(m):
        z = wz[k * ndof : (k + 1) * ndof]
        for j in range(ndof):
            z[j] = 0.0
        z[rows[k]] = 1.0
        _solve(work, sparse, abf, ndof, hb, z)
    for k in range(m):
        s = 0.0
        for j in range(ndof):
            s += wv[k * ndof + j] * x[j]
        wr[k] = s
        for q in range(m):
            s = 1.0 if k == q else 0.0
            for j in range(ndof):
                s += wv[k * ndof + j] * wz[q * ndof + j]
            wm[k * m + q] = s
    # the m x m system by Gaussian elimination with partial pivoting
    for c in range(m):
        piv = c
        for r in range(c + 1, m):
            if abs(wm[r * m + c]) > abs(wm[piv * m + c]):
                piv = r
        if piv != c:
            for q in range(m):
                wm[c * m + q], wm[piv * m + q] = wm[piv * m + q], wm[c * m + q]
            wr[c], wr[piv] = wr[piv], wr[c]
        for r in range(c + 1, m):
            f = wm[r * m + c] / wm[c * m + c]
            for q in range(c, m):
                wm[r * m + q] -= f * wm[c * m + q]
            wr[r] -= f * wr[c]
    for c in range(m - 1, -1, -1):
        s = wr[c]
        for q in range(c + 1, m):
            s -= wm[c * m + q] * wr[q]
        wr[c] = s / wm[c * m + c]
    for k in range(m):
        for j in range(ndof):
            x[j] -= wz[k * ndof + j] * wr[k]


@njit(cache=True, inline="always")
def _step_factor(err):
    """The next step over this one for an error estimate ``err`` over the tolerance (II.4 of
    Hairer, Norsett and Wanner): SAFETY (1 / err)^(1/2), within [FAC_MIN, FAC_MAX]."""
    if err <= 0.0:
        return FAC_MAX
    return max(FAC_MIN, min(FAC_MAX, SAFETY / np.sqrt(err)))


@compiled_only
def _step_error(u, sup, hist, wts, kind, rp):
    """The largest difference between the solved and the predicted free increment of a particle,
    over its radius (the adaptive steps' local error estimate)."""
    worst = 0.0
    for i in range(u.shape[0]):
        s = 0.0
        for a in range(u.shape[1]):
            if sup[i, a] == NO_WALL:
                e = u[i, a] - _predict(hist, wts, i, a, kind)
                s += e * e
        q = s / (rp[i] * rp[i])
        if q > worst:
            worst = q
    return np.sqrt(worst)


@compiled_only
def _move_plate(u, contacts, pw, pax, psg, off_new, d):
    """Move the load-controlled plate ``pw`` and the particles it supports by ``d`` along its axis
    ``pax`` (``psg`` its sign): their increments, and the plate's offset ``off_new[pw]``."""
    sup = contacts.support
    for i in range(u.shape[0]):
        if sup[i, pax] == pw:
            u[i, pax] += d
            contacts.prescribed[i, pax] += d
    off_new[pw] += psg * d


@compiled_only
def _plate_reaction(g, perm, contacts, u, kv, pw, pax, psg):
    """The packing's reaction on the plate ``pw`` [N]: its supports' ``-g`` and its virtual wall
    bars' ``kv u``, compressive positive (as kernels.verification.reactions counts them)."""
    dim = u.shape[1]
    s = 0.0
    for i in range(u.shape[0]):
        if contacts.support[i, pax] == pw:
            s += g[dim * perm[i] + pax]
    for i in range(u.shape[0]):
        if contacts.virtual[i, pax] == pw:
            s += kv * u[i, pax]
    return -psg * s


@compiled_only
def _same_2d(state, saved):
    """True when the per-axis contact state ``state`` (n, D) equals ``saved``: the supports (their
    increments follow) or the slip directions."""
    for i in range(state.shape[0]):
        for a in range(state.shape[1]):
            if state[i, a] != saved[i, a]:
                return False
    return True


@compiled_only
def _newton(x0, u, bars, nb, lattice, particles, materials, numerics, dt_s, walls, contacts, work,
            sparse, state, friction, loading, plate, force, off_new):  # fmt: skip
    """Newton-Raphson on the step's increments ``u`` (n, D); returns (status, iterations or row,
    residual, fref, relative correction, period): the period of a cycle of the last iterates of a
    solve that did not converge (:func:`_cycle_period`; 0 otherwise).

    status: CONVERGED, NEWTON_SINGULAR (the failing row of the band order in the second value) or
    NEWTON_FAILED. Convergence (section 2.2.2): the relative out-of-balance force
    ``|g_free| / fref`` and the relative correction ``|du| / |u|`` both below ``tol``.
    ``fref = |reactions| + |loads|``, raised to the round-off floor ``ROUNDOFF eps lscale |diag K| /
    tol`` when the lattice carries (almost) no load, and the correction test has the floor
    ``ROUNDOFF eps lscale sqrt(n)``: below them both norms are round-off (``lscale`` is the box size
    that sets the resolution of the coordinates).

    ``work.ab`` receives the tangent of each iterate; its factor is kept in ``work.abf``
    (``has_factor``, supports ``fixed_f``) across iterations and steps, for the corrections of
    MAX_CHEAP (the two exchange roles at each factorisation: ``work.swapped``); ``sparse`` (not
    None) holds a large lattice's sparse factor instead. With ``friction`` (not None,
    kernels.records.wall_friction) the Coulomb forces of the sliding wall contacts join the nodal
    forces of each iterate (kernels.verification.friction_loads). In a rearrangement pass
    (``state.relaxing``) particle ``i`` is tied to its start by the spring ``state.tether[i]``
    [N/mm] (run_steps).

    With ``plate`` (load control, :class:`kernels.records.Loading`) the position of the wall
    ``loading.wall`` is one more unknown, ``off_new[wall]``: the particles it supports move with it,
    and its equation is the plate's balance ``R = force`` (docs/model.md, Load control). The
    tangent of the plate is eliminated by its Schur complement on the factor of the free rows.
    """
    n = x0.shape[0]
    dim = x0.shape[1]
    ndof = dim * n
    perm = lattice.perm
    hb = lattice.hb
    tol = numerics.tol
    max_it = numerics.max_newton
    fext = particles.fext
    relaxing = state.relaxing[0] != 0
    tether = state.tether
    # The tangent is factored in place and the two buffers exchange roles (no copy of the band):
    # ``ab`` receives the next assembly, ``abf`` holds the factor at hand.
    ab = work.abf if work.swapped[0] else work.ab
    abf = work.ab if work.swapped[0] else work.abf
    g = work.g
    du = work.du
    fixed = work.fixed
    fixed_f = work.fixed_f
    sup = contacts.support
    for i in range(n):
        p = dim * perm[i]
        for a in range(dim):
            fixed[p + a] = sup[i, a] != NO_WALL
            if fixed[p + a]:
                u[i, a] = contacts.prescribed[i, a]
    # Sliding wall contacts: the Coulomb force -slip mu N of axis b follows the normal reaction N of
    # axis a, so the tangent gains row b += c K[a, :] (c = slip mu sign): not symmetric. The solve
    # keeps the symmetric factor of K and adds the rank-m correction of Sherman-Morrison-Woodbury
    # (Golub and Van Loan, Matrix Computations, 4th ed., 2.1.4), m = the sliding axes, so Newton
    # keeps its quadratic convergence (docs/model.md, Wall laws).
    nslip = 0
    if friction is not None:
        for i in range(n):
            for a in range(dim):
                w = contacts.tangent[i, a]
                if w != NO_WALL and sup[i, a] != w:
                    nslip += 1
    slip_i = np.empty(nslip, np.int64)  # the sliding particle, its row, its wall, its direction
    slip_b = np.empty(nslip, np.int64)
    slip_w = np.empty(nslip, np.int64)
    slip_s = np.empty(nslip)
    # V (the coupling rows c K[a, :] over the free columns), Z = K^-1 U (U the unit columns of the
    # sliding rows), each m x ndof, and the m x m system with its right side, in one flat buffer
    wbuf = np.zeros(nslip * (2 * ndof + nslip + 1))
    if nslip > 0:
        k = 0
        for i in range(n):
            for a in range(dim):
                w = contacts.tangent[i, a]
                if w != NO_WALL and sup[i, a] != w:
                    slip_i[k] = i
                    slip_b[k] = dim * perm[i] + a
                    slip_w[k] = w
                    slip_s[k] = contacts.slip[i, a]
                    k += 1
    same = work.has_factor[0] and nslip == 0  # the factor at hand was made with these supports
    if same:
        for r in range(ndof):
            if fixed[r] != fixed_f[r]:
                same = False
                break
    # Load control (docs/model.md, Load control): the plate's displacement v along its axis moves
    # every particle it supports by v. With c = K[free, P] 1 (the free rows' coupling to the
    # plate's rows P) and kpp = 1^T K[P, P] 1, the linearised balances are
    #     K_ff du_f + c dv = g_f,      s (c^T du_f + kpp dv) = F - R,
    # R = -s (sum_P g + kv sum_V u) the packing's reaction on the plate (s its sign): its supports'
    # and the virtual wall bars' to it (rows V, counted in the wall's reaction by
    # kernels.verification.reactions; they anchor their particles to the step start, so they
    # enter the plate's equation but not its coupling: w = c - kv 1_V). With a = K_ff^-1 g_f and
    # b = K_ff^-1 c (one more solve with the factor at hand): dv = (s (F - R) - w^T a) /
    # (kpp - w^T b) (the Schur complement: the packing's stiffness under the plate), du_f = a - b dv.
    pw = loading.wall if loading is not None else 0
    pax = walls.axis[pw] if plate else 0
    psg = walls.sign[pw] if plate else 1.0
    npl = 0
    if loading is not None and plate:
        for i in range(n):
            if sup[i, pax] == pw:
                npl += 1
        if npl == 0:
            plate = False  # off the packing: run_steps seats it at the next step
    nvi = 0
    if loading is not None and plate:
        for i in range(n):
            if contacts.virtual[i, pax] == pw:
                nvi += 1
    vi_rows = np.empty(nvi, np.int64)
    pl_rows = np.empty(npl, np.int64)
    plrow = np.zeros(ndof if plate else 1, np.bool_)
    cvec = np.zeros(ndof if plate else 1)
    bvec = np.zeros(ndof if plate else 1)
    if loading is not None and plate:
        k = 0
        for i in range(n):
            if sup[i, pax] == pw:
                pl_rows[k] = dim * perm[i] + pax
                plrow[pl_rows[k]] = True
                k += 1
        k = 0
        for i in range(n):
            if contacts.virtual[i, pax] == pw:
                vi_rows[k] = dim * perm[i] + pax
                k += 1
    fcol = np.zeros(nslip)  # the plate's column in the sliding rows (friction)
    dv = 0.0  # the plate's last correction
    e_pl = 0.0  # its out-of-balance force F - R
    cheap = 0
    rhist = np.empty(CYCLE_MEMORY)  # the residuals of the last corrections (_cycle_period)
    dnorm = np.inf
    unorm = 0.0
    res = np.inf
    fref = 0.0
    ffloor = 0.0
    dfloor = ROUNDOFF * EPS * numerics.lscale * np.sqrt(ndof)
    lam = 1.0  # share of the last Newton correction applied (backtracking)
    rabs_prev = np.inf
    it = 0  # Newton corrections computed so far (backtracking halvings are not counted)
    while True:
        # A bar whose contact force crosses zero within the step switches between its contact law
        # and the virtual law (tension -> virtual, section 3.3): the force is continuous but its
        # slope jumps, and Newton can cycle across the kink. After FREEZE_AFTER iterations the
        # types are frozen for the rest of the step; they are reassigned after the step (2.2.3).
        frozen = it >= FREEZE_AFTER
        release = it >= RELEASE_AFTER
        # a sparse lattice's band is only read on the factor's pattern: zero that alone (the rest
        # stays the zeros it was allocated with), not the whole band (n hb: n^1.5)
        clear = sparse is None
        if sparse is not None:
            for s in range(sparse.Ai.shape[0]):
                ab[sparse.br[s], sparse.bk[s]] = 0.0
        # the planar assembly (run_steps: planar lattices; kernels.assembly.assemble_nd is the
        # D x D one, compiled only where a lattice of another dimension calls it)
        assemble(x0, u, bars, nb, perm, hb, particles, materials, dt_s, contacts.virtual, frozen,
                 release, True, clear, ab, g)  # fmt: skip
        state.assemblies[0] += 1
        if friction is not None:
            friction_loads(g, perm, walls, contacts, u, dt_s)
            for k in range(nslip):  # the slide drag's stiffness c / dt_s (symmetric: in the factor)
                cd = walls.drag[slip_w[k]]
                if cd > 0.0:
                    ab[slip_b[k], hb] += cd / dt_s
        if relaxing:  # the rearrangement pass's tethers to the start (run_steps)
            for i in range(n):
                c = tether[i]
                if c > 0.0:
                    p = dim * perm[i]
                    for a in range(dim):
                        if not fixed[p + a]:
                            g[p + a] -= c * u[i, a]
                            ab[p + a, hb] += c
        kpp = 0.0
        if loading is not None and plate:
            for r in range(ndof):
                cvec[r] = 0.0
            for k in range(npl):
                r = pl_rows[k]
                for j in range(max(0, r - hb), min(ndof, r + hb + 1)):
                    kj = ab[r, hb - (r - j)] if j <= r else ab[j, hb - (j - r)]
                    if plrow[j]:
                        kpp += kj
                    elif not fixed[j]:
                        cvec[j] += kj
            e_pl = force - _plate_reaction(g, perm, contacts, u, materials.kv, pw, pax, psg)
            # a sliding contact's Coulomb force follows its normal reaction, which the plate's rows
            # move: the plate's column of the non-symmetric tangent gains c sum_P K[a, P] in the
            # sliding row (as the Woodbury coupling rows of the free columns below)
            for k in range(nslip):
                fcol[k] = 0.0
                w = slip_w[k]
                p = dim * perm[slip_i[k]]
                ra = p + walls.axis[w]
                if normal_force(slip_i[k], w, walls, sup, g, p) > 0.0:
                    c = slip_s[k] * walls.mu[w] * walls.sign[w]
                    for q in range(npl):
                        r = pl_rows[q]
                        if abs(r - ra) <= hb:
                            fcol[k] += c * (ab[ra, hb - (ra - r)] if r <= ra else ab[r, hb - (r - ra)])
        kd = 0.0
        for r in range(ndof):
            if not fixed[r]:
                kd += ab[r, hb] * ab[r, hb]
        ffloor = ROUNDOFF * EPS * numerics.lscale * np.sqrt(kd)
        rfree = 0.0
        rfix = 0.0
        for r in range(ndof):
            if fixed[r]:
                rfix += g[r] * g[r]
            else:
                rfree += g[r] * g[r]
        fl = 0.0
        for i in range(n):
            for a in range(dim):
                fl += fext[i, a] * fext[i, a]
        if loading is not None and plate:
            rfree += e_pl * e_pl
            fl += force * force
        fref = np.sqrt(rfix) + np.sqrt(fl)
        if fref * tol < ffloor:
            fref = ffloor / tol
        rfree = np.sqrt(rfree)
        res = rfree / fref if fref > 0.0 else (0.0 if rfree == 0.0 else np.inf)
        if it > 0 and res <= tol and dnorm <= max(tol * unorm, dfloor):
            return CONVERGED, it, res, fref, 0.0, 0
        if it >= max_it:
            break
        if it > 0 and rfree > BACKTRACK_GROWTH * rabs_prev and lam > MIN_STEP_SHARE:
            # Backtracking: the correction made the out-of-balance force grow (a kink of a bar
            # law, e.g. the cap of the binder redistribution or a contact onset, lies in between):
            # take half of it and look again, without a new factorisation.
            half = 0.5 * lam
            for i in range(n):
                p = dim * perm[i]
                for a in range(dim):
                    if not fixed[p + a]:
                        u[i, a] -= half * du[p + a]
            if loading is not None and plate:
                _move_plate(u, contacts, pw, pax, psg, off_new, -half * dv)
            lam = half
            dnorm *= 0.5
            continue
        rabs_prev = rfree
        rhist[it % CYCLE_MEMORY] = res
        lam = 1.0
        it += 1
        solved = False  # du computed (by conjugate gradients on the factor at hand)
        refactor = True
        if same and res <= tol and cheap < MAX_CHEAP:
            cheap += 1  # only the correction test is left: the factor at hand will do
            refactor = False
        elif sparse is not None and _uses_krylov(sparse, numerics):
            # (``sparse is not None`` first: the branch is pruned for a small lattice, whose loop
            # is compiled without the conjugate gradients)
            loose = _loose_particle(ab, hb, fixed, dim)
            if loose >= 0:
                # a particle without bars, or with bars along one line: a mechanism every
                # factorisation fails on, and the conjugate gradients might not (section 2.2.3:
                # retriangulate)
                return NEWTON_SINGULAR, loose, res, fref, 0.0, 0
            if work.has_factor[0] and nslip == 0 and not plate:
                constrain(ab, hb, g, fixed)  # KRYLOV_ETA: conjugate gradients on the factor at hand
                atol = max(KRYLOV_ETA * rfree, KRYLOV_SHARE * tol * fref)
                its = _krylov(sparse, ab, ndof, g, fixed, du, atol, numerics.krylov_max)
                if its >= 0:
                    state.krylov[0] += its
                    solved = True
                    refactor = False
                else:
                    state.krylov_failed[0] += 1
        if refactor:
            for k in range(nslip):  # the coupling rows, read before the constraints clear them
                w = slip_w[k]
                p = dim * perm[slip_i[k]]
                ra = p + walls.axis[w]
                nf = normal_force(slip_i[k], w, walls, sup, g, p)
                c = slip_s[k] * walls.mu[w] * walls.sign[w] if nf > 0.0 else 0.0
                for j in range(ndof):
                    wbuf[k * ndof + j] = 0.0
                for j in range(max(0, ra - hb), min(ndof, ra + hb + 1)):
                    if not fixed[j]:
                        wbuf[k * ndof + j] = c * (ab[ra, hb - (ra - j)] if j <= ra else ab[j, hb - (j - ra)])
            constrain(ab, hb, g, fixed)
            ab, abf = abf, ab
            work.swapped[0] = not work.swapped[0]
            bad = _factor(work, sparse, abf, ndof, hb, dim)
            state.factorisations[0] += 1
            if bad >= 0:
                work.has_factor[0] = False
                return NEWTON_SINGULAR, bad, res, fref, 0.0, 0
            work.has_factor[0] = True
            same = True
            for r in range(ndof):
                fixed_f[r] = fixed[r]
        if not solved:
            for r in range(ndof):
                du[r] = 0.0 if fixed[r] else g[r]
            _solve(work, sparse, abf, ndof, hb, du)
        if nslip > 0:
            _woodbury(work, sparse, abf, hb, slip_b, wbuf, du)
        dn = 0.0
        if loading is not None and plate:
            for r in range(ndof):
                bvec[r] = 0.0 if fixed[r] else cvec[r]
            for k in range(nslip):
                bvec[slip_b[k]] += fcol[k]
            _solve(work, sparse, abf, ndof, hb, bvec)
            if nslip > 0:
                _woodbury(work, sparse, abf, hb, slip_b, wbuf, bvec)
            ca = 0.0
            cb = 0.0
            for r in range(ndof):
                if not fixed[r]:
                    ca += cvec[r] * du[r]
                    cb += cvec[r] * bvec[r]
            for k in range(nvi):
                ca -= materials.kv * du[vi_rows[k]]
                cb -= materials.kv * bvec[vi_rows[k]]
            schur = kpp - cb
            dv = (psg * e_pl - ca) / schur if schur > 0.0 else 0.0
            for r in range(ndof):
                if not fixed[r]:
                    du[r] -= bvec[r] * dv
        # TRUST_MOVE: the particles' motions in this correction. Not for a load-driven plate: its
        # solve may go far (a weight the packing cannot carry yet) and is then driven at its speed
        # limit instead (run_steps), where the bound applies as in displacement control.
        qmax = 0.0
        if not plate:
            for i in range(n):
                p = dim * perm[i]
                mv = 0.0
                for a in range(dim):
                    if not fixed[p + a]:
                        mv += du[p + a] * du[p + a]
                qi = mv / (TRUST_MOVE * particles.rp[i]) ** 2
                if qi > qmax:
                    qmax = qi
        if qmax > 1.0:
            shrink = 1.0 / np.sqrt(qmax)
            for r in range(ndof):
                du[r] *= shrink
            state.trust_clips[0] += 1
        if loading is not None and plate:
            _move_plate(u, contacts, pw, pax, psg, off_new, dv)
            dn += npl * dv * dv
        un = 0.0
        for i in range(n):
            p = dim * perm[i]
            for a in range(dim):
                if not fixed[p + a]:
                    u[i, a] += du[p + a]
                    dn += du[p + a] * du[p + a]
            s = 0.0
            for a in range(dim):
                s += u[i, a] * u[i, a]
            un += s
        dnorm = np.sqrt(dn)
        unorm = np.sqrt(un)
        if not np.isfinite(dnorm):
            work.has_factor[0] = False
            return NEWTON_FAILED, it + 1, np.inf, fref, np.inf, 0
    # (the cycle is in the residuals the corrections were computed from: the last iterate's may be
    # one a backtracking halving would have taken back)
    return NEWTON_FAILED, max_it, res, fref, dnorm / max(unorm, dfloor), _cycle_period(rhist, max_it)


@kernel
def _cycle_period(rhist, count):
    """The smallest period ``p`` with which the last ``2 p`` of ``count`` residuals, stored in the ring
    ``rhist`` (entry ``k % CYCLE_MEMORY`` for the k-th), repeat to CYCLE_RTOL; 0 if none does."""
    m = rhist.shape[0]
    have = count if count < m else m
    for p in range(1, have // 2 + 1):
        same = True
        for k in range(p):
            a = rhist[(count - 1 - k) % m]
            b = rhist[(count - 1 - k - p) % m]
            if not abs(a - b) <= CYCLE_RTOL * max(abs(a), abs(b)):
                same = False
                break
        if same:
            return p
    return 0


@compiled_only
def _count_bars(bars, nb, particles, out):
    """Bars by geometric type (Fig. 8) and the contacts in tension, into ``out`` (none, binder,
    core, tension).

    Fig. 8 classifies a bar by its length; a contact in tension acts as a virtual bar (section
    3.3) but is still counted as the contact its length makes it.
    """
    rc = particles.rc
    rp = particles.rp
    for k in range(4):
        out[k] = 0
    for e in range(nb):
        i = bars.i[e]
        j = bars.j[e]
        t = geometric_type(bars.length[e], rc[i] + rc[j], rp[i] + rp[j])
        out[t] += 1
        if t != BAR_NONE and bars.law[e] == BAR_NONE:
            out[3] += 1


@compiled_only
def _particle_loads(fext, bars, nb, out):
    """Each particle's load [N] into ``out``: the magnitude of its external load plus those of
    its bars' forces."""
    for i in range(fext.shape[0]):
        s = 0.0
        for a in range(fext.shape[1]):
            s += fext[i, a] * fext[i, a]
        out[i] = np.sqrt(s)
    for e in range(nb):
        out[bars.i[e]] += abs(bars.force[e])
        out[bars.j[e]] += abs(bars.force[e])


@compiled_only
def _tighten(u, rp, load, kv, tether, share, grow):
    """Tether each particle that moved more than ``share`` of its radius in ``u`` to its start.

    A new tether gets the stiffness that would hold the particle's ``load``
    (:func:`_particle_loads`) within ``share Rp`` [N/mm], and no less than the virtual stiffness
    ``kv``; one in place already is made ``grow`` times stiffer (TIGHTEN, or 1: kept as the last
    pass left it; a float, not a bool, so that Numba compiles one copy for both call sites instead
    of one per literal).
    """
    n = u.shape[0]
    dim = u.shape[1]
    for i in range(n):
        s = 0.0
        for a in range(dim):
            s += u[i, a] * u[i, a]
        if s <= (share * rp[i]) ** 2:
            continue
        if tether[i] > 0.0:
            tether[i] *= grow
            continue
        tether[i] = max(load[i] / (share * rp[i]), kv)


@compiled_only
def _copy_1d(dst, src, m):
    """``dst[:m] = src[:m]`` as a loop: a slice copy compiles a shape check that formats an error
    message, seconds of compile time for eight copies (docs/performance.md, Cold compile)."""
    for k in range(m):
        dst[k] = src[k]


@compiled_only
def _copy_2d(dst, src):
    """``dst[:] = src`` for (n, D) arrays of one shape, as one flat loop over views of both (a
    fraction of the slice copy's compile time, and of the nested loop's: LLVM vectorises the nest
    into some 900 LLVM instructions in each module that holds it, the flat loop into some 230). The
    arrays are C-contiguous; ``reshape`` raises on one that is not rather than copying it."""
    d = dst.reshape(dst.size)
    s = src.reshape(src.size)
    for k in range(s.shape[0]):
        d[k] = s[k]


@compiled_only
def _record_failure(failure, step, t, u, nb):
    """The step, time, increments and bar count of a failed step (the rest is per code)."""
    failure.step[0] = step
    failure.t[0] = t
    _copy_2d(failure.u, u)
    failure.nbars[0] = nb


@compiled_only
def _applied_force(loading, t):
    """The force of the load schedule at time ``t`` [N]: the level's, or on its ramp from the last
    level's (from 0 for the first)."""
    k = loading.level[0]
    f1 = loading.levels[k]
    if loading.phase[0] != 0 or loading.ramp <= 0.0:
        return f1
    f0 = loading.levels[k - 1] if k > 0 else 0.0
    share = (t - loading.t0[0]) / loading.ramp
    share = min(1.0, max(0.0, share))
    return f0 + (f1 - f0) * share


@compiled_only
def _phase_end(loading):
    """The latest end of the current ramp or hold [ticks]."""
    return loading.t0[0] + (loading.ramp if loading.phase[0] == 0 else loading.hold)


@compiled_only
def _advance_phase(loading, t):
    """After a step that ended at ``t``: end the ramp or the hold when due; returns the EVENT_*.

    A ramp ends at its length; a hold ends at ``Loading.hold`` or at the first step after its start
    at which the plate moved slower than ``Loading.settle``, whichever comes first. The next level
    starts with its ramp (or with its hold for ``ramp = 0``, a step load).
    """
    event = EVENT_NONE
    if loading.phase[0] == 0:
        te = loading.t0[0] + loading.ramp
        if t >= te - 1e-9 * (1.0 + abs(te)):
            loading.phase[0] = 1
            loading.t0[0] = t
            event = EVENT_RAMPED
    if loading.phase[0] == 1:
        te = loading.t0[0] + loading.hold
        if t >= te - 1e-9 * (1.0 + abs(te)) or (loading.speed[0] < loading.settle and t > loading.t0[0]):
            event = EVENT_HELD
            loading.level[0] += 1
            loading.phase[0] = 0 if loading.ramp > 0.0 else 1
            loading.t0[0] = t
    return event


@compiled_only
def _plate_prediction(loading, dt):
    """The plate's predicted offset increment over a step of ``dt``: its last velocity carried over,
    or the last two extrapolated linearly (candidates 0 and 1 of _pred_weights)."""
    c = loading.count[0]
    if c == 0:
        return 0.0
    h = loading.hist
    dts = loading.dts
    if c == 1:
        return dt * h[0] / dts[0]
    cc = (dts[0] + dt) / (dts[0] + dts[1])
    return dt * (1.0 + cc) * h[0] / dts[0] - dt * cc * h[1] / dts[1]


@compiled_only
def _seat_plate(x0, rp, walls, pw):
    """The offset at which the plate ``pw`` touches the packing's outermost rim, and that particle."""
    a = walls.axis[pw]
    sg = walls.sign[pw]
    best = np.inf
    k = -1
    for i in range(x0.shape[0]):
        o = sg * x0[i, a] - rp[i]
        if o < best:
            best = o
            k = i
    return best, k


@compiled_only
def _write_record(rec, row, step, t, nb, counts, newton, res, retries, contacts, off, walls, dim,
                  applied, event, level, state):  # fmt: skip
    """One row of the record buffer (the R_* columns); the Coulomb excess since the last row
    (``state.coulomb_row``) starts again."""
    n_walls = walls.axis.shape[0]
    rec[row, R_STEP] = step
    rec[row, R_T] = t
    rec[row, R_NBARS] = nb
    rec[row, R_NNONE] = counts[0]
    rec[row, R_NBINDER] = counts[1]
    rec[row, R_NCORE] = counts[2]
    rec[row, R_TENSION] = counts[3]
    rec[row, R_NEWTON] = newton
    rec[row, R_RES] = res
    rec[row, R_RETRI] = retries
    rec[row, R_APPLIED] = applied
    rec[row, R_EVENT] = event
    rec[row, R_LEVEL] = level
    rec[row, R_EXCESS] = state.coulomb_row[0]
    state.coulomb_row[0] = 0.0
    for w in range(n_walls):
        rec[row, R_WALLS + w] = contacts.reaction[w]
        rec[row, R_WALLS + n_walls + w] = off[w]
        rec[row, R_WALLS + 2 * n_walls + w] = contacts.shear[w, (walls.axis[w] + 1) % dim]


# load control: the plate's speed limit is switched on or off at most this often in one step
MAX_CAP_SWITCHES = 2


# load control: a record row at least when the time since the last one reached this share of the
# time since the phase (ramp or hold) began: about 50 rows a decade of a creep
RECORD_LOG_SHARE = 0.05


@compiled_only
def _jump_or_pass(fail_code, u, rp, dt, dt_floor, relaxing, state, failure, fext, bars, nb, fsum, kv,
                  off_old, off_new, plate, pw, cap_inc):
    """The step control's answer to an attempt that ended in ``fail_code``: TOO_FAR for a particle
    that moved more than MAX_MOVE of its radius, and RETRY for a rearrangement pass (a jump, a
    pass to tighten, or a Newton solve that stalled at the floor of the sub-steps); otherwise
    ``fail_code`` as it came. Marks the farthest particle in ``failure`` (docs/robustness.md)."""
    worst = 0.0  # the largest (motion / (MAX_MOVE Rp))^2, of the last iterate if not converged
    iworst = 0  # its particle
    if fail_code == DONE or fail_code == NO_CONVERGENCE:
        for i in range(u.shape[0]):
            s = 0.0
            for a in range(u.shape[1]):
                s += u[i, a] * u[i, a]
            q = s / (MAX_MOVE * rp[i]) ** 2
            if q > worst:
                worst = q
                iworst = i
        if worst > 1.0 and fail_code == DONE:
            fail_code = TOO_FAR
    # A Newton solve that does not converge at the floor of the sub-steps, where halving is
    # over, is heading for a jump too, if a smaller one: a loaded particle that lost a contact
    # and that the others fling across their stiff (eta / dt) dashpots, every iterate far
    # from balance (docs/robustness.md, item 14). The last resort before the stop is the
    # rearrangement passes, as for a jump, with tethers on the particles that moved more than
    # half as far as the farthest in the last iterate (at most RELAX_MOVE of a radius).
    stalled = fail_code == NO_CONVERGENCE and np.isfinite(worst) and 0.5 * dt < dt_floor
    if worst > 1.0 or stalled:
        failure.particle[0] = iworst
    tie = min(RELAX_MOVE, 0.5 * MAX_MOVE * np.sqrt(worst))  # a stalled solve's tether share
    if (fail_code == TOO_FAR or stalled) and relaxing and state.tightened[0] < MAX_TIGHTEN:
        # a pass moved a particle too far (or did not converge): tighten the tethers and solve
        # the pass again
        _particle_loads(fext, bars, nb, fsum)
        _tighten(u, rp, fsum, kv, state.tether, tie if stalled else MAX_MOVE, TIGHTEN)
        state.tightened[0] += 1
        fail_code = RETRY
    elif (fail_code == TOO_FAR or stalled or (fail_code == NO_CONVERGENCE and worst > 1.0
                                              and np.isfinite(worst))) and not relaxing:
        # a jump, or a Newton solve that did not converge because it was heading for one
        ratio = np.sqrt(worst)
        go = False
        winc = 0.0  # the walls' largest increment in the step
        for w in range(off_new.shape[0]):
            d = abs(off_new[w] - off_old[w])
            if plate and w == pw:
                # a load-controlled plate moves with a jump under it rather than driving it:
                # it counts for no more than its speed limit allows over the step
                d = min(d, cap_inc)
            winc = max(winc, d)
        if (state.rested[0] == 0 and state.passes[0] < MAX_PASSES
                and ratio * MAX_MOVE * rp[failure.particle[0]] > JUMP * winc):
            if state.relax_dt[0] > 0.0 and dt <= state.relax_dt[0] * (1.0 + 1e-12):
                go = True  # already found not to shrink at this sub-step
            elif state.far_ratio[0] > 0.0 and ratio > SHRINK * state.far_ratio[0]:
                go = True  # halving the step did not shrink the jump
            elif 0.5 * dt < dt_floor:
                go = True  # the last resort below the cut-back floor
        state.far_ratio[0] = ratio
        if go:
            if dt > state.relax_dt[0]:
                state.relax_dt[0] = dt
            _particle_loads(fext, bars, nb, fsum)
            _tighten(u, rp, fsum, kv, state.tether, tie if stalled else RELAX_MOVE, 1.0)
            state.relaxing[0] = 1
            state.tightened[0] = 0
            fail_code = RETRY
    elif fail_code != DONE:
        state.far_ratio[0] = 0.0
    return fail_code


@compiled_only
def _relax_tethers(fext, bars, nb, fsum, state, pos, x0, u, rp):
    """Accept a rearrangement pass: the particles move to ``x0 + u`` and each tether is resized
    (RELAX_MOVE, REST_SHARE). Returns whether the packing is at rest."""
    # Each tether is resized to the force it held over RELAX_MOVE Rp, so that the next
    # pass moves its particle about that far again; the packing is at rest when no tether
    # holds more than REST_SHARE of its particle's load (the bars hold them all).
    _particle_loads(fext, bars, nb, fsum)
    rest = state.tightened[0] == 0
    for i in range(u.shape[0]):
        s = 0.0
        for a in range(u.shape[1]):
            pos[i, a] = x0[i, a] + u[i, a]
            s += u[i, a] * u[i, a]
        c = state.tether[i]
        if c > 0.0:
            held = c * np.sqrt(s)
            if held > REST_SHARE * fsum[i]:
                rest = False
                state.tether[i] = held / (RELAX_MOVE * rp[i])
            else:
                state.tether[i] = 0.0  # it holds almost nothing: untie
    return rest


@compiled_only
def _next_dt(state, schedule, predictor, dt, dt_floor, adaptive, err):
    """Count an accepted step of ``dt`` [ticks] and set the next one in ``state.dt``: from the
    error estimate ``err`` (over the tolerance) for adaptive steps, else grown back towards
    ``schedule.dt`` after GROW_AFTER successes of a cut-back's sub-step."""
    if dt < schedule.dt * (1.0 - 1e-12):
        state.substeps[0] += 1
    if dt < state.min_dt[0]:
        state.min_dt[0] = dt
    if dt > state.max_dt[0]:
        state.max_dt[0] = dt
    if adaptive:
        # the next step from this one's error estimate; a step cut short by a record or a
        # stop does not shrink the next one on its own account
        if state.jumped[0] != 0 or (err > 1.0 and state.err_rej[0] > 0.0):
            fac = 1.0  # a jump's step, or the step after it: the same step again
            state.jumped[0] = 1 - state.jumped[0]
        elif predictor.count[0] >= PRED_NEEDS[1]:
            fac = _step_factor(err)
        else:
            fac = 1.0  # no estimate yet
        new_dt = dt * fac
        if dt < state.dt[0] * (1.0 - 1e-12):
            new_dt = min(state.dt[0], new_dt)
        state.successes[0] += 1
        if state.successes[0] < GROW_AFTER and new_dt > dt:
            new_dt = dt  # no growth right after a cut-back or a refusal
        state.dt[0] = min(max(new_dt, dt_floor), schedule.dt_max)
        state.err_rej[0] = 0.0
    elif state.dt[0] < schedule.dt:
        # the sub-step grows back after GROW_AFTER successes in a row
        state.successes[0] += 1
        if state.successes[0] >= GROW_AFTER:
            state.dt[0] = min(2.0 * state.dt[0], schedule.dt)
            state.successes[0] = 0


@compiled_only
def _learn_predictor(predictor, wts, perr, u, sup, pos, x0, dt):
    """After an accepted step: pick the predictor that foresaw its free increments best, move the
    particles to ``x0 + u`` and add the step to the predictor's history."""
    hist = predictor.hist
    # score the predictor candidates on this step's free increments, then add it to the history
    for k in range(N_PRED_KINDS):
        perr[k] = 0.0
    for i in range(u.shape[0]):
        for k in range(N_PRED_KINDS):
            s = 0.0
            for a in range(u.shape[1]):
                free = u[i, a] if sup[i, a] == NO_WALL else 0.0
                ea = free - _predict(hist, wts, i, a, k)
                s += ea * ea
            perr[k] += s
    best = 0
    for k in range(1, N_PRED_KINDS):
        if predictor.count[0] >= PRED_NEEDS[k] and perr[k] < perr[best]:
            best = k
    predictor.kind[0] = best
    for i in range(u.shape[0]):
        for a in range(u.shape[1]):
            pos[i, a] = x0[i, a] + u[i, a]
            for k in range(hist.shape[0] - 1, 0, -1):
                hist[k, i, a] = hist[k - 1, i, a]
            hist[0, i, a] = u[i, a] if sup[i, a] == NO_WALL else 0.0
    for k in range(hist.shape[0] - 1, 0, -1):
        predictor.dts[k] = predictor.dts[k - 1]
    predictor.dts[0] = dt
    predictor.count[0] += 1


@compiled_only
def _coulomb_stats(state, work, lattice, walls, contacts, u, ctol, tol_f):
    """Coulomb's cone at an accepted solve: the largest excess and back-slide, and the violations
    of more than ``tol_f`` [N] (kernels.verification.coulomb_excess, coulomb_backslide)."""
    excess = coulomb_excess(work.g, lattice.perm, walls, contacts)
    if excess > state.coulomb_excess[0]:
        state.coulomb_excess[0] = excess
    if excess > state.coulomb_row[0]:
        state.coulomb_row[0] = excess
    if excess > tol_f:
        state.coulomb_violations[0] += 1
    back, back_w = coulomb_backslide(u, work.g, lattice.perm, walls, contacts, ctol)
    if back > state.coulomb_backslide[0]:
        state.coulomb_backslide[0] = back
    if back_w > state.coulomb_backslide_work[0]:
        state.coulomb_backslide_work[0] = back_w


@compiled_only
def _plate_accept(loading, walls, off_new, off_old, pw, dt, force, capped):
    """Load control: the plate stays where the accepted step left it, and its history (the
    prediction of the next step) and counters learn the step."""
    inc = off_new[pw] - off_old[pw]
    walls.offset[pw] = off_new[pw]
    for k in range(loading.hist.shape[0] - 1, 0, -1):
        loading.hist[k] = loading.hist[k - 1]
        loading.dts[k] = loading.dts[k - 1]
    loading.hist[0] = inc
    loading.dts[0] = dt
    loading.count[0] += 1
    loading.speed[0] = abs(inc) / dt
    loading.applied[0] = force
    loading.capped[0] = 1 if capped else 0
    if capped:
        loading.capped_steps[0] += 1


@kernel
def run_steps(
    pos, particles, lattice, walls, contacts, materials, numerics, schedule, state, predictor,
    bars, work, sparse, failure, rec, loading, friction, step_tol,
):  # fmt: skip
    """Advance the compaction; returns one of the codes DONE, REBUILD, STOP, SINGULAR,
    NO_CONVERGENCE, UNSETTLED, COINCIDENT, TOO_FAR, OVERLOADED.

    ``pos`` (n, D) is updated in place. ``state.t`` [ticks] is the time of the last completed step;
    a call resumes after it. ``rec`` receives one row per time in ``schedule.record_t`` (at the row
    of its index). The bars of the last step are left in ``bars`` (``state.nbars`` of them) for
    snapshots. A failure fills ``failure``.

    Under load control (``loading`` not None, :class:`kernels.records.Loading`) its wall is a plate
    whose position is solved for, under the force schedule of ``loading``; the records are written
    at ``loading.rows`` (at events, log-spaced in time within each phase, and each
    ``loading.record_dz`` of plate travel) instead of at ``schedule.record_t``, a full buffer and the
    end of each hold return STOP (``loading.held``), and the end of the last hold returns DONE.

    ``sparse`` (:class:`kernels.records.Sparse`) holds the sparse factor of a large lattice,
    ``friction`` (kernels.records.wall_friction) marks a table with a Coulomb wall, and
    ``step_tol`` is the adaptive steps' local error allowed (a share of each particle's radius,
    compaction.step_tolerance). Each is None when the scene does without it, and the loop is then
    compiled without that code: a Numba function is compiled for the types of its arguments, and a
    branch on ``x is None`` of an argument is pruned before typing (docs/performance.md, Cold
    compile).

    The lattice is planar (``pos`` is ``(n, 2)``): the triangulation checks of kernels.lattice and
    the assembly the loop calls are those of the plane. The ``D x D`` assembly
    (kernels.assembly.assemble_nd, tested against the planar one) joins a 3D lattice's own checks.
    """
    n = pos.shape[0]
    dim = pos.shape[1]
    if dim != 2:
        raise ValueError("run_steps: planar lattices only, pos must be (n, 2)")
    rc = particles.rc
    rp = particles.rp
    sup = contacts.support
    x0 = np.empty((n, dim))
    u = np.empty((n, dim))
    saved_sup = np.empty((n, dim), np.int64)
    saved_tan = np.empty((n, dim), np.int64)
    saved_slip = np.empty((n, dim))
    lo = np.empty(dim)
    hi = np.empty(dim)
    counts = np.zeros(4, np.int64)
    n_walls = walls.axis.shape[0]
    off_old = np.empty(n_walls)  # the walls at the start and the end of the step
    off_new = np.empty(n_walls)
    edge_w = lattice.edge_w
    # the factor of the tangent is kept across iterations and steps of this call (kernels.records.Work);
    # a sparse factor across calls too, as the preconditioner of the conjugate gradients (KRYLOV_ETA)
    krylov = _uses_krylov(sparse, numerics)
    if not krylov:
        work.has_factor[0] = False
        work.fixed_f[:] = False
    # the first solution of a step and its supports (taken back when the verifications return to
    # them)
    u1 = np.empty((n, dim))
    sup1 = np.empty((n, dim), np.int64)
    slip1 = np.empty((n, dim))
    g1 = np.empty(dim * n)
    ne = lattice.edge_i.shape[0]
    bn1 = np.empty(ne)
    bt1 = np.empty(ne, np.int64)
    bd1 = np.empty(ne)
    res1 = 0.0
    fref1 = 0.0
    perr = np.zeros(N_PRED_KINDS)
    wts = np.zeros((N_PRED_KINDS, 2))
    hist = predictor.hist
    stol = SUPPORT_RTOL * numerics.scale
    ctol = CROSS_RTOL * numerics.scale
    nrec = schedule.record_t.shape[0]
    nstop = schedule.stop_t.shape[0]
    # position in the schedules: the first time after the last completed step
    rk = np.searchsorted(schedule.record_t, state.t[0], side="right")
    sk = np.searchsorted(schedule.stop_t, state.t[0], side="right")
    steps_this_call = 0
    nb = 0
    nb_lattice = 0
    saved_hold = np.empty(n)
    fsum = np.empty(n)  # each particle's load in a rearrangement pass [N]
    brace_m = np.empty((n, 3))
    brace_poor = np.empty(n, np.bool_)
    brace_kept = np.empty(ne, np.bool_)
    # the smallest sub-step a cut-back may take [ticks]; ROUNDOFF-proof against halvings of dt
    dt_floor = schedule.dt * numerics.min_substep_ratio * (1.0 - 1e-12)
    adaptive = step_tol is not None
    # load control (None: displacement control, and the loop is compiled without the plate's code;
    # each branch that reads ``loading`` tests ``loading is not None`` first, which Numba prunes)
    load_on = loading is not None
    pw = loading.wall if loading is not None else 0
    pax = walls.axis[pw]
    psg = walls.sign[pw]
    n_levels = loading.levels.shape[0] if loading is not None else 0
    if loading is not None:
        loading.held[0] = 0
    off1 = 0.0
    while state.t[0] < schedule.t_end:
        step = state.step[0] + 1
        t_old = state.t[0]
        # the step (the current sub-step after a cut-back) never passes the end, a record or a stop
        dt = state.dt[0]
        t_next = schedule.t_end
        if rk < nrec and schedule.record_t[rk] < t_next:
            t_next = schedule.record_t[rk]
        if sk < nstop and schedule.stop_t[sk] < t_next:
            t_next = schedule.stop_t[sk]
        if loading is not None:
            te = _phase_end(loading)
            if t_old < te < t_next:
                t_next = te
        if t_old + dt > t_next:
            dt = t_next - t_old
        t_new = t_old + dt
        dt_s = dt * schedule.dt_s  # a rearrangement pass keeps the sub-step's dashpot rate (Eq. 8)
        hold_ticks = HOLD_TICKS * max(1.0, dt)  # at least HOLD_TICKS of the step of fixed steps
        mat = materials
        if (adaptive and dt > schedule.dt) or (load_on and dt != schedule.dt):
            # A virtual bar resists only the step's increment, kv (d_start - d) (section 3.3): a
            # drag of coefficient kv dt_s. A step longer than Schedule.dt keeps that of steps of
            # Schedule.dt, so that the equations are those of fixed steps of compaction.dt_s
            # (docs/model.md); a shorter one keeps kv, as the sub-steps of a cut-back do, except
            # under load control: a plate whose load the contacts cannot yet carry moves against
            # that drag, at a speed no step size may change (with kv kept, a plate held by
            # virtual bars moves F / kv in any step, and a shorter step cannot shrink it).
            mat = Materials(materials.ks, materials.E, materials.eta,
                            materials.kv * schedule.dt / dt, materials.wall_strength)
        if state.relaxing[0] != 0:
            t_new = t_old  # a rearrangement pass: the walls stand still
        if schedule.ramp > 0.0:  # the self-weight switched on over schedule.ramp (a pass
            share = min(1.0, (t_old + dt) / schedule.ramp)  # carries the load of its step)
            for i in range(n):
                for a in range(dim):
                    particles.fext[i, a] = share * particles.fext_full[i, a]
        wall_offsets(walls, t_old, off_old)
        wall_offsets(walls, t_new, off_new)
        if lattice.always_rebuild and state.rebuilt[0] == 0:
            return REBUILD
        if state.rebuilt[0] == 0:
            if not delaunay_still_valid(pos, lattice.triangles, lattice.quads, lattice.hull,
                                        numerics.scale):
                return REBUILD
        state.rebuilt[0] = 0
        for i in range(n):
            for a in range(dim):
                x0[i, a] = pos[i, a]
        plate = load_on and state.relaxing[0] == 0  # in a rearrangement pass the plate is held
        force = 0.0
        pl_pred = 0.0
        if loading is not None and plate:
            force = _applied_force(loading, t_new)
            on = False
            for i in range(n):
                if sup[i, pax] == pw:
                    on = True
                    break
            if not on:  # off the packing (the start, or its supports released): put it down
                o, k = _seat_plate(x0, rp, walls, pw)
                walls.offset[pw] = o
                off_old[pw] = o
                if step > 1:
                    sup[k, pax] = pw
                loading.count[0] = 0  # the seat is no velocity to extrapolate
                loading.seat_step[0] = step
            pl_pred = _plate_prediction(loading, dt)
            off_new[pw] = off_old[pw] + pl_pred
        # seated in this attempt or an earlier one of the same step (in this call or the last)
        seated = loading is not None and loading.seat_step[0] == step
        cap_inc = 0.0  # the plate's largest inward increment of the step
        capped = False
        if loading is not None:
            cap_inc = loading.max_speed * dt
            capped = plate and loading.capped[0] != 0
        switches = 0
        if step == 1:
            assign_supports(x0, rp, walls, off_old, off_new, t_new - t_old, stol, contacts)
        _copy_2d(saved_sup, sup)
        _copy_2d(saved_tan, contacts.tangent)
        _copy_2d(saved_slip, contacts.slip)
        for i in range(n):
            saved_hold[i] = contacts.hold_until[i]
        cutoff = numerics.cutoff
        retries = 0
        it_step = 0
        res = 0.0
        fref = 0.0
        fail_code = DONE  # DONE: the step went through
        _pred_weights(predictor.dts, dt, wts)
        while True:
            nb = filter_bars(x0, rp, lattice.edge_i, lattice.edge_j, cutoff, bars.keep)
            nb_lattice = nb
            if numerics.min_bracing > 0.0:
                nb = brace_bars(x0, lattice.edge_i, lattice.edge_j, bars.keep, nb,
                                numerics.min_bracing, brace_m, brace_poor, brace_kept)
                state.braced[0] += nb - nb_lattice
            for e in range(nb):
                bars.i[e] = lattice.edge_i[bars.keep[e]]
                bars.j[e] = lattice.edge_j[bars.keep[e]]
                for c in range(3):
                    bars.w[e, c] = edge_w[bars.keep[e], c]
                bi = bars.i[e]
                bj = bars.j[e]
                sep = 0.0
                for a in range(dim):
                    sep += abs(x0[bi, a] - x0[bj, a])
                if sep <= ctol:
                    failure.particle[0] = bi
                    failure.other[0] = bj
                    for i in range(n):  # no increment was tried
                        for a in range(dim):
                            u[i, a] = 0.0
                    _record_failure(failure, step, t_new, u, nb)
                    return COINCIDENT  # the state at the step start: no sub-step mends it
            _copy_2d(sup, saved_sup)
            _copy_2d(contacts.tangent, saved_tan)
            _copy_2d(contacts.slip, saved_slip)
            if plate:
                off_new[pw] = off_old[pw] + (cap_inc if capped else pl_pred)
            refresh_supports(x0, rp, walls, off_new, t_new - t_old, contacts)
            status = CONVERGED
            changes = 0
            # predictor (docs/model.md): the candidate of _predict that foresaw the last step best
            kind = predictor.kind[0]
            for i in range(n):
                for a in range(dim):
                    u[i, a] = _predict(hist, wts, i, a, kind)
                contacts.released[i] = 0
                for a in range(dim):
                    contacts.flips[i, a] = 0
            have_first = False
            its = 0
            for vl in range(numerics.max_verify + 1):
                virtual_wall_bars(x0, rp, walls, off_old, cutoff, contacts)
                if have_first and _same_2d(sup, sup1) and _same_2d(contacts.slip, slip1):
                    # The verifications put back the supports of the first solve (a support
                    # released for tension and caught crossing again): the first solution is the
                    # solution of this problem, already converged. Take it back instead of
                    # re-solving; the released particle keeps its support (released = 2).
                    _copy_2d(u, u1)
                    if plate:  # the plate and the particles on it as the first solve left them
                        off_new[pw] = off1
                        for i in range(n):
                            if sup[i, pax] == pw:
                                contacts.prescribed[i, pax] = u[i, pax]
                    _copy_1d(work.g, g1, g1.shape[0])
                    _copy_1d(bars.force, bn1, nb)
                    _copy_1d(bars.law, bt1, nb)
                    _copy_1d(bars.length, bd1, nb)
                    res = res1
                    fref = fref1
                else:
                    # a re-solve after a support change starts from the last solution
                    status, its, res, fref, drel, period = _newton(
                        x0, u, bars, nb, lattice, particles, mat, numerics, dt_s, walls,
                        contacts, work, sparse, state, friction, loading, plate and not capped, force,
                        off_new,
                    )
                    if status == NEWTON_SINGULAR:
                        break
                    it_step += its
                    if status == NEWTON_FAILED:
                        failure.residual[0] = res
                        failure.correction[0] = drel
                        failure.cycle[0] = period
                        fail_code = NO_CONVERGENCE
                        break
                    if not have_first:
                        have_first = True
                        _copy_2d(u1, u)
                        _copy_2d(sup1, sup)
                        _copy_2d(slip1, contacts.slip)
                        _copy_1d(g1, work.g, g1.shape[0])
                        _copy_1d(bn1, bars.force, nb)
                        _copy_1d(bt1, bars.law, nb)
                        _copy_1d(bd1, bars.length, nb)
                        res1 = res
                        fref1 = fref
                        off1 = off_new[pw]
                changes = verify_supports(
                    x0, u, rp, walls, off_new, t_new, work.g, lattice.perm, materials.wall_strength,
                    numerics.tol * fref, ctol, vl < numerics.max_verify, contacts, hold_ticks,
                    HOLD_SHARE * fref, friction, numerics.cone_reversal,
                )
                if changes == 0:
                    break
                state.verify[0] += 1
            if fail_code != DONE:
                break
            if status != NEWTON_SINGULAR:
                if changes != 0:
                    # the last re-solve still left a particle through a wall: never accept it
                    fail_code = UNSETTLED
                elif loading is not None and plate and switches < MAX_CAP_SWITCHES:
                    # the plate's speed limit (docs/model.md, Load control): a plate that would move
                    # inward faster than Loading.max_speed moves at it, driven like the piston of
                    # displacement control; a capped plate on which the packing pushes back more
                    # than the load is solved for again
                    if not capped and off_new[pw] - off_old[pw] > cap_inc * (1.0 + 1e-9):
                        capped = True
                        switches += 1
                        continue
                    if capped and _plate_reaction(work.g, lattice.perm, contacts, u, mat.kv, pw,
                                                  pax, psg) > force:  # fmt: skip
                        capped = False
                        switches += 1
                        continue
                break
            # section 2.2.3: a singular matrix (mechanism) -> retriangulate with a larger cut-off
            # (a sparse factor left by an earlier solve stays the preconditioner of KRYLOV_ETA)
            if not krylov:
                work.has_factor[0] = False
            retries += 1
            state.retriangulations[0] += 1
            if retries > numerics.max_retriangulations:
                row = its  # the failing row of the band order
                for i in range(n):
                    if lattice.perm[i] == row // dim:
                        failure.particle[0] = i
                failure.axis[0] = row % dim
                fail_code = SINGULAR
                break
            cutoff *= numerics.cutoff_growth
        state.newton[0] += it_step
        relaxing = state.relaxing[0] != 0
        fail_code = _jump_or_pass(fail_code, u, rp, dt, dt_floor, relaxing, state, failure,
                                  particles.fext, bars, nb, fsum, mat.kv, off_old, off_new,
                                  plate, pw, cap_inc)
        cut = fail_code != DONE and fail_code != RETRY and 0.5 * dt >= dt_floor
        reject = False
        err = 0.0  # the step's error estimate over the tolerance (adaptive steps)
        if step_tol is not None and fail_code == DONE and not relaxing:
            if predictor.count[0] >= PRED_NEEDS[1]:
                err = _step_error(u, sup, hist, wts, predictor.kind[0], rp) / step_tol
            if loading is not None and plate and loading.count[0] >= 2 and not seated:  # its own error
                e = abs(off_new[pw] - off_old[pw] - pl_pred) / (numerics.scale * step_tol)
                err = max(err, e)
            if err > 1.0 and state.jumped[0] == 0 and 0.5 * dt >= dt_floor:
                reject = not (state.err_rej[0] > 0.0
                              and err > state.err_rej[0] * np.sqrt(dt / state.dt_rej[0]))
        if fail_code == RETRY or cut or reject:
            # the same step (or pass) again from the same state (positions, supports, holds,
            # predictor and bar states are as they were): as a rearrangement pass (RETRY), or as a
            # sub-step of half the size (cut-back)
            _copy_2d(sup, saved_sup)
            _copy_2d(contacts.tangent, saved_tan)
            _copy_2d(contacts.slip, saved_slip)
            for i in range(n):
                contacts.hold_until[i] = saved_hold[i]
            work.has_factor[0] = False
            if cut:
                state.dt[0] = 0.5 * dt
                state.successes[0] = 0
                state.cutbacks[0] += 1
            if reject:
                state.dt[0] = max(dt * _step_factor(err), dt_floor)
                state.err_rej[0] = err
                state.dt_rej[0] = dt
                state.rejected[0] += 1
                state.successes[0] = 0  # no growth at the next accepted step
            state.rebuilt[0] = 1  # the positions did not move: the triangulation still holds
            continue
        if fail_code != DONE:
            _record_failure(failure, step, t_new, u, nb)
            return fail_code
        # accept the step, or the rearrangement pass (the particles move, time and the walls
        # stand still)
        for e in range(nb):
            for c in range(3):  # the start of each bar's angle solve in the next step
                edge_w[bars.keep[e], c] = bars.w[e, c]
        state.far_ratio[0] = 0.0
        rest = False
        if relaxing:
            rest = _relax_tethers(particles.fext, bars, nb, fsum, state, pos, x0, u, rp)
        else:
            _next_dt(state, schedule, predictor, dt, dt_floor, adaptive, err)
            _learn_predictor(predictor, wts, perr, u, sup, pos, x0, dt)
            if state.passes[0] > 0 or state.relax_dt[0] > 0.0:  # the step is through: untie
                for i in range(n):
                    state.tether[i] = 0.0
                state.passes[0] = 0
                state.relax_dt[0] = 0.0
                state.rested[0] = 0
            if res > state.max_residual[0]:
                state.max_residual[0] = res
            state.last_residual[0] = res
            if friction is not None:  # Coulomb's cone at the accepted solve (passes included)
                _coulomb_stats(state, work, lattice, walls, contacts, u, ctol, numerics.tol * fref)
            if loading is not None and plate:  # the plate stays where the step left it
                _plate_accept(loading, walls, off_new, off_old, pw, dt, force, capped)
        box_bounds(walls, off_new, lo, hi)
        worst = push_apart_core_overlaps(pos, rc, rp, lo, hi, bars.i, bars.j, nb,
                                         numerics.overlap_rtol)
        if worst > state.max_overlap[0]:
            state.max_overlap[0] = worst
        if loading is not None and (worst > loading.overlap_limit
                                    or walls.offset[pw] > loading.offset_limit):
            _record_failure(failure, step, t_new, u, nb)
            return OVERLOADED
        if relaxing:
            state.relaxing[0] = 0
            state.passes[0] += 1
            state.rearrangements[0] += 1
            if rest:
                state.rested[0] = 1  # at rest: a jump left belongs to the step (cut-back)
                state.relax_dt[0] = 0.0
            work.has_factor[0] = False
            continue
        state.t[0] = t_new
        state.step[0] = step
        state.nbars[0] = nb_lattice
        steps_this_call += 1
        if loading is not None:
            ph_t0 = loading.t0[0]
            level = loading.level[0]
            event = _advance_phase(loading, t_new)
            if seated and event == EVENT_NONE:
                event = EVENT_SEATED
            if (event != EVENT_NONE or step == 1
                    or t_new - loading.last_t[0] >= RECORD_LOG_SHARE * (t_new - ph_t0)
                    or abs(off_new[pw] - loading.last_off[0]) >= loading.record_dz):
                reactions(work.g, lattice.perm, contacts, u, mat.kv, walls, dt_s)
                _count_bars(bars, nb_lattice, particles, counts)
                _write_record(rec, loading.rows[0], step, t_new, nb_lattice, counts, it_step, res,
                              retries, contacts, off_new, walls, dim, force, event, level, state)
                loading.rows[0] += 1
                loading.last_t[0] = t_new
                loading.last_off[0] = off_new[pw]
            if event == EVENT_HELD:
                loading.held[0] = 1
                return DONE if loading.level[0] >= n_levels else STOP
            if loading.rows[0] >= rec.shape[0]:
                return STOP
        elif rk < nrec and schedule.record_t[rk] <= t_new:
            reactions(work.g, lattice.perm, contacts, u, mat.kv, walls, dt_s)
            _count_bars(bars, nb_lattice, particles, counts)
            _write_record(rec, rk, step, t_new, nb_lattice, counts, it_step, res, retries, contacts,
                          off_new, walls, dim, 0.0, EVENT_NONE, 0, state)
            rk += 1
        if sk < nstop and schedule.stop_t[sk] <= t_new:
            return STOP
        if schedule.chunk > 0 and steps_this_call >= schedule.chunk:
            return STOP
    return DONE
