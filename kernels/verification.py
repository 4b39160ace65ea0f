"""Boundary conditions and verifications of a time step (paper section 2.2.2-2.2.3, Fig. 7).

The container is a table of walls (:class:`kernels.records.Walls`): the plane of wall ``w`` is
``sign x[axis] = offset + rate t``, the inside on the side of larger ``sign x[axis]``. A particle-wall
contact (:class:`kernels.records.Contacts`) holds the wall-normal degree of freedom of the particle
(a roller, the "smooth" law): its increment is prescribed so that the rim sits on the wall (touching
particles: zero; the piston: its step). Each degree of freedom takes at most one wall, the first in
table order. On a "fixed" or "friction" wall (``Walls.law``) the contact also holds the particle's
other axes (tangential contacts: ``Contacts.tangent``): a sticking axis is a support with the wall's
tangential motion over the step (``Walls.glide``, none but where a config moves the side walls)
prescribed; on a friction wall an axis whose holding force passes ``mu N`` slides instead, pushed
back by ``mu N`` (docs/model.md, Wall laws).

Every comparison with a wall is written on the side of the plane it stands for (``x - r <= offset +
tol`` for a wall facing +x, ``x + r >= -offset - tol`` for one facing -x), so that a box's walls at 0
and at its width give the same floating-point tests as comparisons with 0 and the width.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel
from kernels.records import FRICTION, NO_WALL, SMOOTH


@kernel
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


@kernel
def assign_supports(x0, rp, walls, off_old, off_new, dt, stol, contacts):
    """Supports at the start of compaction: every particle whose rim touches a wall.

    Section 2.2.2: boundary conditions act on the nodes of the particles in contact with the
    container; a moving wall's nodes (the piston) get its step. ``dt`` [ticks]: the step's length.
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
        for a in range(x0.shape[1]):
            contacts.tangent[i, a] = NO_WALL
            contacts.slip[i, a] = 0.0
        for a in range(x0.shape[1]):
            w = sup[i, a]
            if w != NO_WALL and walls.axis[w] == a:
                _add_tangents(i, w, walls, contacts, dt)


@compiled_only
def _add_tangents(i, w, walls, contacts, dt):
    """A contact of particle ``i`` with wall ``w`` of a FIXED or FRICTION law: it sticks on each
    other axis that is free, carried along by the wall's motion along its plane over the step of
    ``dt`` ticks (``Walls.glide``: 0 but where a config moves the side walls). Returns the axes
    added."""
    if walls.law[w] == SMOOTH:
        return 0
    added = 0
    for b in range(contacts.support.shape[1]):
        if b == walls.axis[w] or contacts.support[i, b] != NO_WALL or contacts.tangent[i, b] != NO_WALL:
            continue
        contacts.support[i, b] = w
        contacts.prescribed[i, b] = walls.glide[w, b] * dt
        contacts.tangent[i, b] = w
        contacts.slip[i, b] = 0.0
        added += 1
    return added


@compiled_only
def _release_tangents(i, w, contacts):
    """Particle ``i`` left wall ``w``: its tangential contacts with it go too."""
    for b in range(contacts.support.shape[1]):
        if contacts.tangent[i, b] == w:
            contacts.tangent[i, b] = NO_WALL
            contacts.slip[i, b] = 0.0
            if contacts.support[i, b] == w:
                contacts.support[i, b] = NO_WALL


@njit(cache=True, inline="always")
def normal_force(i, w, walls, sup, g, p):
    """The compressive force of wall ``w`` on particle ``i`` (its normal support's reaction
    ``-g``, rows from ``p``), or 0 where ``w`` does not hold ``i`` or pulls on it."""
    a = walls.axis[w]
    if sup[i, a] != w:
        return 0.0
    nf = -g[p + a] if walls.sign[w] > 0.0 else g[p + a]
    return nf if nf > 0.0 else 0.0


@njit(cache=True, inline="always")
def _subtract_slide(target, k, i, b, w, walls, contacts, g, p, u, dt_s):
    """Subtract the force ``slip mu N + c u / dt_s`` (``u`` the slide's increment) of the sliding
    contact of particle ``i`` with wall ``w`` along axis ``b`` from ``target[k]``: Coulomb's part
    first, then the slide drag's (the regularised slide of docs/model.md, Wall laws), in the order
    both callers round in."""
    target[k] -= contacts.slip[i, b] * walls.mu[w] * normal_force(i, w, walls, contacts.support, g, p)
    if walls.drag[w] > 0.0:  # the slide's increment: from where it began (contacts.prescribed)
        target[k] -= walls.drag[w] / dt_s * (u[i, b] - contacts.prescribed[i, b])


@kernel
def friction_loads(g, perm, walls, contacts, u, dt_s):
    """Add the force ``-slip mu N - c u / dt_s`` of every sliding tangential contact to ``g``.

    ``N`` is the normal reaction of the same contact in the same iterate, so a Newton solve meets
    ``|T| = mu N + c |v|`` at convergence (kernels.stepper._newton adds the coupling to the
    tangent). ``c`` is the wall's slide drag ``walls.drag`` [N s/mm] and ``u / dt_s`` the slide's
    speed over the step (``u`` from where it began to slide, ``contacts.prescribed``): the
    regularised slide of docs/model.md (Wall laws), 0 for Coulomb alone.
    """
    sup = contacts.support
    tan = contacts.tangent
    dim = sup.shape[1]
    for i in range(sup.shape[0]):
        p = dim * perm[i]
        for b in range(dim):
            w = tan[i, b]
            if w == NO_WALL or sup[i, b] == w:
                continue
            _subtract_slide(g, p + b, i, b, w, walls, contacts, g, p, u, dt_s)


@kernel
def refresh_supports(x0, rp, walls, off_new, dt, contacts):
    """Carry the supports of the last step into the next one and set their prescribed increments.

    Supports persist from step to step: a support released for tension stays released, and a new
    one appears only where the verification of a step finds a crossing (Fig. 7a/b). Re-adding every
    touching particle at each step start would re-release the same tensile supports every step.
    A tangential contact, sticking or sliding, starts the step of ``dt`` ticks where its wall carries
    its start position (``Walls.glide``): a sticking one is held there, a sliding one sticks there
    again if it goes back.
    """
    sup = contacts.support
    pre = contacts.prescribed
    tan = contacts.tangent
    dim = x0.shape[1]
    for i in range(x0.shape[0]):
        for a in range(dim):
            pre[i, a] = 0.0
            w = sup[i, a]
            if w != NO_WALL and walls.axis[w] == a:
                pre[i, a] = _on_wall(x0[i, a], rp[i], walls.sign[w], off_new[w])
            elif tan[i, a] != NO_WALL:
                pre[i, a] = walls.glide[tan[i, a], a] * dt
        # a touching particle of a FIXED or FRICTION wall sticks on the axes that came free (a
        # corner's other support released); a sliding axis goes on sliding. Tangential contacts
        # never outlive their normal support: verify_supports releases them together.
        for a in range(dim):
            w = sup[i, a]
            if w != NO_WALL and walls.axis[w] == a:
                _add_tangents(i, w, walls, contacts, dt)


@kernel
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


# Stick/slip changes of one tangential contact within a step after which it stays held: a contact
# that slides and goes back (slide, stick) does not slide again until the next step. Measured on
# pervious-pc025 (side walls mu 0.5): a contact whose normal reaction falls as it slides, faster
# than its bars and the slide drag hold it (k + c / dt + mu dN/du < 0), has no sliding solution
# near its start: the solve that lets it slide puts it back against its sliding direction, the
# held one pushes it past mu N again, and the verifications alternate until the last loop
# (docs/model.md, Wall laws: 34,948 of the 36,091 changes in one realization's loops past the
# eighth).
MAX_FLIPS = 2


@kernel
def verify_supports(
    x0, u, rp, walls, off_new, t_new, g, perm, strength, ftol, ctol, allow_release, contacts,
    hold_ticks, hold_ftol, friction, cone,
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
    is no longer round-off of a zero-force contact). A released support takes its tangential
    contacts with it, a new one adds them (:func:`_add_tangents`, holding the axes where the particle
    was caught), except on a particle caught again after a release: that one is held normal to the
    wall only until the step ends.

    With ``friction`` (not None: a FRICTION wall in the table, kernels.records.wall_friction),
    Coulomb's law is verified on each tangential contact of a friction wall: a sticking axis whose
    holding force ``|T|`` passes ``mu N`` (plus ``ftol``) slides, in the direction of the force that
    the hold resisted; a sliding axis that moved back against its sliding direction (by more than
    ``ctol``) from where it began to slide sticks there. That place is the axis's ``prescribed``
    increment, which a slide leaves as the hold had it: 0 for a contact of the step's start, the
    increment where it was caught for one caught in the step (measured from the step's start
    instead, a caught contact that slid on from its catch read as gone back, and stuck at the step's
    start, up to 25 x ``mu N`` past the cone on the smoke scene). A contact that slid and went
    back stays held for the rest of the step (:data:`MAX_FLIPS`); with ``cone``
    (``walls.slide_reversal = "cone"``) one held so that is past ``mu N`` again slides once more,
    and then to the step's end even if it goes back. On the last loop (``allow_release`` false)
    only crossings are acted on.
    Returns the number of changes (0: accepted).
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
                if w == NO_WALL or walls.axis[w] != a:
                    continue
                r = -g[p + a]
                if (walls.sign[w] > 0.0 and r < -lim) or (walls.sign[w] < 0.0 and r > lim):
                    sup[i, a] = NO_WALL
                    released[i] += 1
                    changes += 1
                    _release_tangents(i, w, contacts)
        if friction is not None and allow_release:
            tan = contacts.tangent
            slip = contacts.slip
            for b in range(dim):
                w = tan[i, b]
                if w == NO_WALL or walls.law[w] != FRICTION:
                    continue
                if sup[i, b] == w:  # sticking: the hold's force T against mu N
                    f = contacts.flips[i, b]
                    if f >= MAX_FLIPS and not (cone and f == MAX_FLIPS):
                        continue  # it slid and went back in this step: it stays held
                    t = -g[p + b]
                    if abs(t) > walls.mu[w] * normal_force(i, w, walls, sup, g, p) + ftol:
                        sup[i, b] = NO_WALL
                        slip[i, b] = -1.0 if t > 0.0 else 1.0
                        contacts.flips[i, b] += 1
                        changes += 1
                elif slip[i, b] * (u[i, b] - pre[i, b]) < -ctol and not (cone and contacts.flips[i, b] >= MAX_FLIPS):
                    # sliding, but it went back from where it began to slide (``pre`` kept that
                    # increment: 0 for a contact of the step's start, the catch for one caught in
                    # the step): it sticks there. Under ``cone``, a slide after two changes in the
                    # step (stick-slide-stick, or slide-stick for one that began the step sliding)
                    # slides on.
                    sup[i, b] = w
                    slip[i, b] = 0.0
                    contacts.flips[i, b] += 1
                    changes += 1
        for a in range(dim):
            # a free axis, or one held by another wall's tangential law (a particle sticking to a
            # side wall meets the piston): a wall normal to the axis that it crossed takes it over
            if sup[i, a] != NO_WALL and walls.axis[sup[i, a]] == a:
                continue
            c = x0[i, a] + u[i, a]
            for w in range(walls.axis.shape[0]):
                if walls.axis[w] != a:
                    continue
                if _crossed(c, rp[i], walls.sign[w], off_new[w], ctol):
                    if contacts.tangent[i, a] != NO_WALL:  # the normal support wins the axis
                        contacts.tangent[i, a] = NO_WALL
                        contacts.slip[i, a] = 0.0
                    sup[i, a] = w
                    pre[i, a] = _on_wall(x0[i, a], rp[i], walls.sign[w], off_new[w])
                    changes += 1
                    # a particle released earlier in this step and caught again is a contact with
                    # (almost) no normal force: a roller for the rest of the step (its tangential
                    # contacts return at the next step, refresh_supports). Held in both directions
                    # it pulled on the wall, and free it crossed it: the tensile hold stood, and such
                    # holds glued a load-controlled packing to fixed walls (docs/model.md).
                    if released[i] == 0 and _add_tangents(i, w, walls, contacts, 0.0) > 0:
                        for b in range(dim):  # held where it was caught
                            if contacts.tangent[i, b] == w and sup[i, b] == w:
                                pre[i, b] = u[i, b]
                    if released[i] > 0:  # caught again after a release: keep it, hold it a while
                        released[i] = 2
                        hold_until[i] = t_new + hold_ticks
                    break
    return changes


@kernel
def coulomb_excess(g, perm, walls, contacts):
    """How far the sticking contacts of the FRICTION walls are past Coulomb's cone at a converged
    solve: the largest ``|T| - mu N`` [N] (0 when every one holds at most ``mu N``).

    The verifications make a sticking contact past ``mu N`` (plus the solver's force tolerance)
    slide, except on the last verification loop (only crossings are acted on) and for a contact
    held after it slid and went back within the step (:data:`MAX_FLIPS`, docs/model.md, Wall laws):
    an accepted step may hold more than ``mu N`` there, and this says by how much.
    """
    sup = contacts.support
    tan = contacts.tangent
    dim = sup.shape[1]
    worst = 0.0
    for i in range(sup.shape[0]):
        p = dim * perm[i]
        for b in range(dim):
            w = tan[i, b]
            if w == NO_WALL or sup[i, b] != w or walls.law[w] != FRICTION:
                continue
            ex = abs(g[p + b]) - walls.mu[w] * normal_force(i, w, walls, sup, g, p)
            if ex > worst:
                worst = ex
    return worst


@kernel
def coulomb_backslide(u, g, perm, walls, contacts, ctol):
    """How far the sliding contacts of the FRICTION walls moved back against their sliding
    direction at a converged solve, and what that cost: the largest ``back = -slip (u -
    prescribed)`` [mm] (0 when every one moved with its slide or not at all), and the largest work
    ``mu N back`` [N mm = mJ] that a wall's Coulomb force did along such a motion (a force against
    the slide, on a motion against the slide: work put in where friction takes it out), over the
    contacts that moved back by more than ``ctol``.

    The verifications make a sliding contact that went back by more than ``ctol`` (the crossing
    tolerance) stick where its slide began, except under ``walls.slide_reversal = "cone"`` for a
    contact that already changed twice in the step (:data:`MAX_FLIPS`): it slides on to the step's
    end with its force at ``mu N``, and an accepted step may carry it back against that force.
    These say by how much, and whether the force was anything (``mu N`` near 0: a free motion,
    which Coulomb's law allows) (docs/model.md, Wall laws). ``u`` is the step's increment and
    ``g`` the nodal force sum, as in :func:`verify_supports`.
    """
    sup = contacts.support
    tan = contacts.tangent
    slip = contacts.slip
    pre = contacts.prescribed
    dim = sup.shape[1]
    back_mm = 0.0
    work_mJ = 0.0
    for i in range(sup.shape[0]):
        p = dim * perm[i]
        for b in range(dim):
            w = tan[i, b]
            if w == NO_WALL or sup[i, b] == w or walls.law[w] != FRICTION or slip[i, b] == 0.0:
                continue
            back = -slip[i, b] * (u[i, b] - pre[i, b])
            if back > back_mm:
                back_mm = back
            if back > ctol:
                work = walls.mu[w] * normal_force(i, w, walls, sup, g, p) * back
                if work > work_mJ:
                    work_mJ = work
    return back_mm, work_mJ


@kernel
def reactions(g, perm, contacts, u, kv, walls, dt_s):
    """Sum the wall reactions into ``contacts.reaction`` (compressive positive).

    Supports give ``-g``; a virtual wall bar gives ``-kv u`` (its spring force on the particle).
    The tangential forces of the walls on the particles go into ``contacts.shear`` (W, D), by axis
    (+ along the axis): a sticking contact's ``-g``, a sliding one's ``-slip mu N - c u / dt_s``
    (:func:`friction_loads`; ``dt_s`` the last step's length).
    """
    out = contacts.reaction
    shear = contacts.shear
    sup = contacts.support
    vir = contacts.virtual
    tan = contacts.tangent
    dim = u.shape[1]
    for w in range(out.shape[0]):
        out[w] = 0.0
        for a in range(dim):
            shear[w, a] = 0.0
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
                if walls.axis[w] != a:
                    shear[w, a] += r
                elif walls.sign[w] > 0.0:
                    out[w] += r
                else:
                    out[w] -= r
            w = tan[i, a]
            if w != NO_WALL and sup[i, a] != w:
                _subtract_slide(shear[w], a, i, a, w, walls, contacts, g, p, u, dt_s)


@kernel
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


@kernel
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
