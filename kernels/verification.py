"""Boundary conditions and verifications of a time step (paper section 2.2.2-2.2.3, Fig. 7).

The container is a table of walls (:class:`kernels.records.Walls`): the plane of wall ``w`` is
``sign x[axis] = offset + rate t``, the inside on the side of larger ``sign x[axis]``. A particle-wall
contact (:class:`kernels.records.Contacts`) holds the wall-normal degree of freedom of the particle
(a roller, the "smooth" law): its increment is prescribed so that the rim sits on the wall (touching
particles: zero; the piston: its step). Each degree of freedom takes at most one wall, the first in
table order.

Every comparison with a wall is written on the side of the plane it stands for (``x - r <= offset +
tol`` for a wall facing +x, ``x + r >= -offset - tol`` for one facing -x), so that a box's walls at 0
and at its width give the same floating-point tests as comparisons with 0 and the width.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels.records import NO_WALL


@njit(cache=True)
def wall_offsets(walls, t, out):
    """The offset of every wall at time ``t`` [ticks], into ``out`` (the functions below take them)."""
    for w in range(out.shape[0]):
        out[w] = walls.offset[w] + walls.rate[w] * t


@njit(cache=True, inline="always")
def _touches(c, r, sign, offset, tol):
    """The rim of a disk (centre coordinate ``c``, radius ``r``) within ``tol`` of the plane."""
    if sign > 0.0:
        return c - r <= offset + tol
    return c + r >= -offset - tol


@njit(cache=True, inline="always")
def _crossed(c, r, sign, offset, tol):
    """The rim passed the plane by more than ``tol``."""
    if sign > 0.0:
        return c - r < offset - tol
    return c + r > -offset + tol


@njit(cache=True, inline="always")
def _on_wall(c, r, sign, offset):
    """The increment of ``c`` that puts the rim on the plane."""
    if sign > 0.0:
        return offset + r - c
    return -offset - r - c


@njit(cache=True, inline="always")
def _distance(c, sign, offset):
    """Distance of the centre coordinate ``c`` from the plane (positive inside)."""
    if sign > 0.0:
        return c - offset
    return -offset - c


@njit(cache=True)
def assign_supports(x0, rp, walls, off_old, off_new, stol, contacts):
    """Supports at the start of compaction: every particle whose rim touches a wall.

    Section 2.2.2: boundary conditions act on the nodes of the particles in contact with the
    container; a moving wall's nodes (the piston) get its step.
    """
    sup = contacts.support
    pre = contacts.prescribed
    for i in range(x0.shape[0]):
        for a in range(x0.shape[1]):
            sup[i, a] = NO_WALL
            pre[i, a] = 0.0
        for w in range(walls.axis.shape[0]):
            a = walls.axis[w]
            if sup[i, a] != NO_WALL:
                continue
            if _touches(x0[i, a], rp[i], walls.sign[w], off_old[w], stol):
                sup[i, a] = w
                pre[i, a] = _on_wall(x0[i, a], rp[i], walls.sign[w], off_new[w])


@njit(cache=True)
def refresh_supports(x0, rp, walls, off_new, contacts):
    """Carry the supports of the last step into the next one and set their prescribed increments.

    Supports persist from step to step: a support released for tension stays released, and a new
    one appears only where the verification of a step finds a crossing (Fig. 7a/b). Re-adding every
    touching particle at each step start would re-release the same tensile supports every step.
    """
    sup = contacts.support
    pre = contacts.prescribed
    for i in range(x0.shape[0]):
        for a in range(x0.shape[1]):
            pre[i, a] = 0.0
            w = sup[i, a]
            if w != NO_WALL:
                pre[i, a] = _on_wall(x0[i, a], rp[i], walls.sign[w], off_new[w])


@njit(cache=True)
def virtual_wall_bars(x0, rp, walls, off_old, cutoff, contacts):
    """Virtual bars to the container walls (section 3.3 applied to the walls; docs/model.md).

    A wall acts on a particle as a mirror image of it would: a free degree of freedom whose centre
    lies within ``cutoff * Rp`` of a wall gets a virtual bar of stiffness ``kv`` normal to that
    surface, with no stored load (rest length at the step start). Like the virtual bars between
    particles they only keep the lattice solvable: without them a packing that touches neither side
    wall has a free horizontal rigid-body mode. Their tiny forces are part of the wall reactions, so
    the reactions still balance.
    """
    sup = contacts.support
    vir = contacts.virtual
    for i in range(x0.shape[0]):
        for a in range(x0.shape[1]):
            vir[i, a] = NO_WALL
        lim = cutoff * rp[i]
        for w in range(walls.axis.shape[0]):
            a = walls.axis[w]
            if sup[i, a] != NO_WALL or vir[i, a] != NO_WALL:
                continue
            if _distance(x0[i, a], walls.sign[w], off_old[w]) < lim:
                vir[i, a] = w


@njit(cache=True)
def verify_supports(
    x0, u, rp, walls, off_new, t_new, g, perm, strength, ftol, ctol, allow_release, contacts,
    hold_ticks, hold_ftol,
):  # fmt: skip
    """Fig. 7a/b: release tensile supports, add supports where a particle crossed a wall.

    ``g`` is the nodal force sum at the converged step, so ``-g`` is the support reaction. A support
    is released when its reaction pulls the particle towards the wall by more than the wall's
    tensile strength (plus ``ftol``, the solver's force tolerance, so round-off never releases one).
    A free particle whose rim passed a wall (by more than ``ctol``) gets a support that puts it back
    on that surface. A particle released and then caught crossing again within the same step keeps
    its support for the rest of the step (``released`` counts its releases), so a support cannot
    flip-flop. Such a particle is touching with (almost) zero force; it would be released and caught
    again at the next steps too, at two re-solves a time, so its support is held for ``hold_ticks``
    (``hold_until``, in time) unless its tension exceeds ``hold_ftol`` (a share of the reactions that
    is no longer round-off of a zero-force contact). Returns the number of changes (0: accepted).
    """
    sup = contacts.support
    pre = contacts.prescribed
    released = contacts.released
    hold_until = contacts.hold_until
    dim = x0.shape[1]
    changes = 0
    for i in range(x0.shape[0]):
        p = dim * perm[i]
        if allow_release and released[i] < 2:
            lim = strength + ftol
            if t_new < hold_until[i]:
                lim = strength + (hold_ftol if hold_ftol > ftol else ftol)
            for a in range(dim):
                w = sup[i, a]
                if w == NO_WALL:
                    continue
                r = -g[p + a]
                if (walls.sign[w] > 0.0 and r < -lim) or (walls.sign[w] < 0.0 and r > lim):
                    sup[i, a] = NO_WALL
                    released[i] += 1
                    changes += 1
        for a in range(dim):
            if sup[i, a] != NO_WALL:
                continue
            c = x0[i, a] + u[i, a]
            for w in range(walls.axis.shape[0]):
                if walls.axis[w] != a:
                    continue
                if _crossed(c, rp[i], walls.sign[w], off_new[w], ctol):
                    sup[i, a] = w
                    pre[i, a] = _on_wall(x0[i, a], rp[i], walls.sign[w], off_new[w])
                    changes += 1
                    if released[i] > 0:  # caught again after a release: keep it, hold it a while
                        released[i] = 2
                        hold_until[i] = t_new + hold_ticks
                    break
    return changes


@njit(cache=True)
def reactions(g, perm, contacts, u, kv, walls):
    """Sum the wall reactions into ``contacts.reaction`` (compressive positive).

    Supports give ``-g``; a virtual wall bar gives ``-kv u`` (its spring force on the particle).
    """
    out = contacts.reaction
    sup = contacts.support
    vir = contacts.virtual
    dim = u.shape[1]
    for w in range(out.shape[0]):
        out[w] = 0.0
    for i in range(u.shape[0]):
        p = dim * perm[i]
        for a in range(dim):
            w = vir[i, a]
            if w != NO_WALL:
                if walls.sign[w] > 0.0:
                    out[w] -= kv * u[i, a]
                else:
                    out[w] += kv * u[i, a]
            w = sup[i, a]
            if w != NO_WALL:
                r = -g[p + a]
                if walls.sign[w] > 0.0:
                    out[w] += r
                else:
                    out[w] -= r


@njit(cache=True)
def box_bounds(walls, offsets, lo, hi):
    """The extent of the container along each axis, its walls at ``offsets``
    (for :func:`push_apart_core_overlaps`)."""
    for a in range(lo.shape[0]):
        lo[a] = -np.inf
        hi[a] = np.inf
    for w in range(walls.axis.shape[0]):
        a = walls.axis[w]
        o = offsets[w]
        if walls.sign[w] > 0.0:
            lo[a] = o
        else:
            hi[a] = -o


@njit(cache=True)
def push_apart_core_overlaps(x, rc, rp, lo, hi, bar_i, bar_j, nbars, rtol):
    """Fig. 7c: a core overlap beyond ``rtol (Ric_i + Ric_j)`` is undone in the next step.

    The overlap is geometric (Fig. 8: ``d < Ric_i + Ric_j``) whatever law the bar ended the step
    with: a core contact whose dashpot pulls harder than its core spring acts as a virtual bar
    (section 3.3) but its cores still overlap.

    The section says the overlap is not re-solved but a displacement equal to the overlap is
    introduced in the next step; here both particles are moved apart by half of it along their
    centre line before the next step starts. A push never moves a particle through the container
    (``lo``, ``hi``: its extent along each axis, :func:`box_bounds`): the centre is kept within
    ``Rp`` of every wall, and what a wall withholds is left to the core spring of the next step.
    Returns the largest core overlap seen [mm].
    """
    dim = x.shape[1]
    worst = 0.0
    for e in range(nbars):
        i = bar_i[e]
        j = bar_j[e]
        if rc[i] + rc[j] <= 0.0:
            continue
        s = 0.0
        for a in range(dim):
            da = x[j, a] - x[i, a]
            s += da * da
        d = np.sqrt(s)
        ov = rc[i] + rc[j] - d
        if ov > worst:
            worst = ov
        if ov > rtol * (rc[i] + rc[j]) and d > 0.0:
            for a in range(dim):
                sa = 0.5 * ov * (x[j, a] - x[i, a]) / d
                x[i, a] = _inside(x[i, a] - sa, rp[i], lo[a], hi[a])
                x[j, a] = _inside(x[j, a] + sa, rp[j], lo[a], hi[a])
    return worst


@njit(cache=True, inline="always")
def _inside(c, r, lo, hi):
    """Clamp a centre coordinate to ``[lo + r, hi - r]`` (the middle if the box is narrower)."""
    if hi - lo <= 2.0 * r:
        return 0.5 * (lo + hi)
    if c < lo + r:
        return lo + r
    if c > hi - r:
        return hi - r
    return c
