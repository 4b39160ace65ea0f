"""Named records of the stage-2 kernels: what the compiled time loop reads, keeps and reports.

Each record is a ``NamedTuple`` of NumPy arrays and numbers, which Numba compiles as a struct: a
field read costs what a positional argument costs, and a kernel signature names its concerns
(``run_steps(pos, particles, lattice, walls, contacts, ...)``) instead of listing 60 arrays in an
order that two swapped floats break silently. Fields that a kernel updates are arrays (scalars of a
tuple are immutable): a one-element array for a scalar of state.

The layout is dimension-generic: positions are ``(n, D)`` arrays, particle ``i`` owns the degrees of
freedom ``D perm[i] + a`` (``a`` the axis), and the container is a table of walls. Stage 2 runs with
``D = 2``; the planar geometry (Delaunay checks, bar filter) lives in :mod:`kernels.lattice`.

Time is state: the clock counts **ticks**, one tick being the configured step ``compaction.dt_s``
(``Schedule.dt_s`` seconds). A fixed-step run advances one tick a step, so its times are exact integers
and the piston position ``offset + rate t`` is the same product as the step count times the piston
step; a step cut in halves would land on exact binary fractions of a tick.

What a scene may do without is an argument of its own that is None when it does: the sparse
factor (:class:`Sparse`), load control (:class:`Loading`), the Coulomb walls
(:func:`wall_friction`) and the adaptive steps' tolerance (kernels.stepper.run_steps). Numba
compiles a kernel for the types of its arguments and prunes a branch on ``x is None`` of an
argument before typing, so a scene's loop is compiled without the code it does not run
(docs/performance.md, Cold compile).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from kernels.supernodal import supernodal_symbolic

# no wall: a free degree of freedom (Contacts.support, Contacts.virtual)
NO_WALL = -1

# wall laws (Walls.law, docs/model.md "Wall laws"): what a wall does along its plane
SMOOTH = 0  # a roller: the wall holds the normal degree of freedom only
FIXED = 1  # the touching node is also held along the wall, while it touches (section 2.2.2)
FRICTION = 2  # Coulomb: held along the wall while |T| <= mu N, sliding with |T| = mu N otherwise
WALL_LAWS = {"smooth": SMOOTH, "fixed": FIXED, "friction": FRICTION}

# the walls of the 2D box, in table order (Walls rows, reaction columns of the record buffer)
LEFT = 0
RIGHT = 1
FLOOR = 2
PISTON = 3
BOX_WALL_NAMES = ("left", "right", "floor", "piston")


class Particles(NamedTuple):
    """The disks and what their bar laws need per particle (fixed over stage 2)."""

    rc: np.ndarray  # (n,) core radius Ric [mm]
    rp: np.ndarray  # (n,) total radius Rp = Ric + t [mm]
    fext: np.ndarray  # (n, D) external load (self-weight) of the current step [N]
    pcls: np.ndarray  # (n,) int64 radius class (kernels.contact.envelope_table)
    peak_d: np.ndarray  # (c, c) binder envelope peak distance of each class pair [mm]
    peak_lc: np.ndarray  # (c, c) contact length there [mm]
    fext_full: np.ndarray  # (n, D) the full external load [N]: fext ramps up to it (Schedule.ramp)


class Materials(NamedTuple):
    """The bar laws' constants (section 3)."""

    ks: float  # core surficial stiffness [MPa/mm] (Eq. 9-10)
    E: float  # Kelvin-Voigt spring [MPa] (Eq. 12)
    eta: float  # Kelvin-Voigt dashpot [MPa s]; 0 skips it
    kv: float  # virtual bar stiffness used [N/mm] (section 3.3, regularised)
    wall_strength: float  # tensile strength of a wall support [N] (section 2.2.3)


class Numerics(NamedTuple):
    """Solver settings and the length scales of the tolerances."""

    cutoff: float  # bar cut-off c of d < c (Rp_i + Rp_j) (section 2.2.1)
    cutoff_growth: float  # factor on c at each retriangulation of a singular step (2.2.3)
    max_retriangulations: int
    tol: float  # Newton: relative out-of-balance force and correction (2.2.2)
    max_newton: int
    max_verify: int  # verification re-solves of a step (2.2.3)
    overlap_rtol: float  # core overlap share before a push-apart (Fig. 7c)
    scale: float  # mean particle radius [mm]: support and predicate tolerances
    lscale: float  # box size [mm]: the round-off floor of the convergence tests
    min_substep_ratio: float  # cut-back floor: the smallest sub-step over the step
    min_bracing: float  # kernels.lattice.brace_bars (0: none)
    krylov_max: int  # conjugate-gradient iterations on a kept sparse factor (kernels.stepper; 0: none)
    # a Coulomb contact that slid, went back, stuck and is past mu N again slides to the step's end
    # (walls.slide_reversal = "cone") instead of staying held (kernels.verification.MAX_FLIPS)
    cone_reversal: bool = False


class Walls(NamedTuple):
    """The container as a table of planes ``sign x[axis] = offset + rate t`` (inside: larger).

    A wall's inward normal is ``sign`` times the unit vector of ``axis``; a particle touches it
    when its rim reaches the plane. ``rate`` [mm per tick] moves the plane (the piston).
    """

    axis: np.ndarray  # (W,) int64
    sign: np.ndarray  # (W,) float64, +1 or -1
    offset: np.ndarray  # (W,) float64 [mm] at t = 0
    rate: np.ndarray  # (W,) float64 [mm per tick]
    law: np.ndarray  # (W,) int64: SMOOTH, FIXED or FRICTION
    mu: np.ndarray  # (W,) float64: the Coulomb coefficient of a FRICTION wall
    # (W,) float64: the viscous drag of a FRICTION wall's sliding contacts [N s/mm] (docs/model.md,
    # Wall laws: the regularised slide; 0: Coulomb's law alone)
    drag: np.ndarray
    # (W, D) float64 [mm per tick]: the wall's motion along its plane, by axis (0 on its normal
    # axis): what its sticking contacts are carried along with (docs/model.md, Wall laws)
    glide: np.ndarray


class Lattice(NamedTuple):
    """One Delaunay triangulation (kernels.lattice) and the band ordering of its stiffness."""

    triangles: np.ndarray  # (m, 3) int64, counter-clockwise
    quads: np.ndarray  # (q, 4) int64: each interior edge and its two opposite vertices
    hull: np.ndarray  # (h,) int64
    edge_i: np.ndarray  # (e,) int64
    edge_j: np.ndarray  # (e,) int64
    edge_w: np.ndarray  # (e, 3) each edge's last binder angle solve (distance, angle, slope)
    perm: np.ndarray  # (n,) particle -> position in the band order
    hb: int  # half-bandwidth in degrees of freedom
    always_rebuild: bool  # degenerate input: no triangulation to check, rebuild every step


class Contacts(NamedTuple):
    """Particle-wall contacts: the state of the boundary conditions (section 2.2.2-2.2.3).

    A supported degree of freedom follows its wall's normal law: its increment is prescribed so that
    the rim sits on the wall. On a FIXED or FRICTION wall the touching particle also has a
    tangential contact on each other axis: held (``support`` names the wall, the increment is
    prescribed: it sticks) or, on a FRICTION wall, sliding (``slip`` is its direction, and the wall
    pushes back with ``mu N``). Contacts persist from step to step; the verifications add and release
    them (kernels.verification).
    """

    support: np.ndarray  # (n, D) int64: the wall holding axis a of particle i, or NO_WALL
    # (n, D) float64: the step's increment of a supported axis [mm]; on a sliding tangential axis,
    # the increment at which it began to slide (where it sticks again if it goes back)
    prescribed: np.ndarray
    tangent: np.ndarray  # (n, D) int64: the wall whose tangential law acts on axis a, or NO_WALL
    slip: np.ndarray  # (n, D) float64: 0 sticking, +1 / -1 sliding along +a / -a
    virtual: np.ndarray  # (n, D) int64: the wall of a virtual wall bar on axis a, or NO_WALL
    hold_until: np.ndarray  # (n,) float64: time [ticks] until which a caught support is held
    released: np.ndarray  # (n,) int64: releases of particle i within the current step
    # (n, D) int64: stick/slip changes of axis a of particle i within the current step: a contact
    # that slid and went back may not slide again in the step (kernels.verification.MAX_FLIPS)
    flips: np.ndarray
    reaction: np.ndarray  # (W,) float64: each wall's normal reaction at the last record [N]
    shear: np.ndarray  # (W, D) float64: each wall's tangential force on the particles, by axis [N]


class Bars(NamedTuple):
    """The bars of the current step (the kept edges of the lattice), sized by its edge count."""

    keep: np.ndarray  # (e,) int64: lattice edge of bar b
    i: np.ndarray  # (e,) int64
    j: np.ndarray  # (e,) int64
    force: np.ndarray  # (e,) axial force N, compressive positive [N]
    law: np.ndarray  # (e,) int64: the law the bar follows (BAR_* of kernels.laws)
    length: np.ndarray  # (e,) [mm]
    w: np.ndarray  # (e, 3) binder angle solve state (kernels.assembly.assemble)


class Work(NamedTuple):
    """The linear system of the Newton solve, sized by the lattice's band."""

    ab: np.ndarray  # (ndof, hb + 1) lower band of the tangent (kernels.solve)
    abf: np.ndarray  # (ndof, hb + 1) its factor, kept across iterations and steps
    first: np.ndarray  # (ndof,) int64 profile of the factor
    g: np.ndarray  # (ndof,) nodal force sum
    du: np.ndarray  # (ndof,) Newton correction
    fixed: np.ndarray  # (ndof,) bool: prescribed degrees of freedom
    fixed_f: np.ndarray  # (ndof,) bool: the ones the factor was made with
    has_factor: np.ndarray  # (1,) bool: the factor buffer holds a factor
    swapped: np.ndarray  # (1,) bool: ab and abf exchanged roles (the factor is in ab)


class Sparse(NamedTuple):
    """The sparse L D L^T of a large lattice (kernels.supernodal, compaction.sparse_min_dof).

    A small lattice passes ``None`` instead, and the kernels that take it are compiled without the
    sparse path (docs/performance.md, Cold compile): the band factor in ``Work.abf`` is then the
    only one.
    """

    Ap: np.ndarray  # (ndof + 1,) the upper triangle's pattern in the sparse order (CSC)
    Ai: np.ndarray
    br: np.ndarray  # each entry's place in the band: ab[br, bk]
    bk: np.ndarray
    q: np.ndarray  # (ndof,) band row -> sparse row
    qi: np.ndarray  # (ndof,) sparse row -> band row
    Ax: np.ndarray
    sn: Any  # kernels.supernodal.Supernodes: the supernodal factor's structure, blocks and work
    fw: np.ndarray  # (ndof,) float work (a right side of the conjugate gradients)
    x: np.ndarray  # (ndof,) a right side in the sparse order
    cg: np.ndarray  # (4, ndof) the preconditioned conjugate gradients' vectors (kernels.supernodal)


class Predictor(NamedTuple):
    """The Newton predictor's history of free increments computed with one triangulation."""

    hist: np.ndarray  # (H, n, D): the free increments of the last H steps, newest first [mm]
    dts: np.ndarray  # (H,): their step sizes [ticks]
    count: np.ndarray  # (1,) int64: accepted steps in the history
    kind: np.ndarray  # (1,) int64: the candidate in use (kernels.stepper._predict)


class Schedule(NamedTuple):
    """When the loop ends, records and stops, in ticks."""

    t_end: float
    record_t: np.ndarray  # (r,) sorted
    stop_t: np.ndarray  # (s,) sorted: stops for snapshots
    chunk: int  # steps per call before control returns to Python (progress), 0 = none
    dt_s: float  # seconds per tick
    dt: float  # the step [ticks]
    ramp: float  # the external load grows linearly to Particles.fext_full over this time [ticks]
    # adaptive steps (kernels.stepper, docs/model.md): the largest step [ticks]; the local error
    # allowed is run_steps' argument step_tol (None: fixed steps of dt)
    dt_max: float


class Loading(NamedTuple):
    """Load control (docs/model.md, Load control): a wall that is a rigid plate under a force schedule.

    The wall ``wall`` does not follow ``offset + rate t``: its position along its axis is
    one more unknown of the Newton solve, tied to the particles it supports, and its equation is
    the balance of the plate, ``R = F(t)`` (the packing's reaction ``R`` against the applied force
    ``F``). ``F`` climbs from one level to the next over ``ramp`` and is then held until the plate's
    speed falls below ``settle`` or for ``hold``, whichever comes first (the dead-weight test of
    section 6). Under displacement control the kernels take None instead of a Loading record, and
    are then compiled without the plate's code (kernels.stepper.run_steps).
    """

    wall: int  # the loaded wall (the piston)
    levels: np.ndarray  # (L,) the applied force after each weight is placed [N]
    ramp: float  # the time over which each weight is applied [ticks]
    hold: float  # the longest hold of a level [ticks]
    settle: float  # a hold ends when the plate is slower than this [mm per tick]
    overlap_limit: float  # a core overlap past this stops the run: more than the cores bear [mm]
    record_dz: float  # a record row at least each time the plate moved this far [mm]
    offset_limit: float  # the plate's offset past which the run stops: more than it can carry [mm]
    max_speed: float  # the plate moves inward no faster than this [mm per tick] (docs/model.md)
    # state
    level: np.ndarray  # (1,) int64: the level being applied or held
    phase: np.ndarray  # (1,) int64: 0 ramp, 1 hold
    t0: np.ndarray  # (1,) the phase's start [ticks]
    applied: np.ndarray  # (1,) the applied force of the last completed step [N]
    speed: np.ndarray  # (1,) the plate's speed over the last completed step [mm per tick]
    hist: np.ndarray  # (H,) the plate's last offset increments, newest first [mm]
    dts: np.ndarray  # (H,) their steps [ticks]
    count: np.ndarray  # (1,) int64: increments in the history
    rows: np.ndarray  # (1,) int64: record rows written since the buffer was last emptied
    last_t: np.ndarray  # (1,) time of the last record row [ticks]
    last_off: np.ndarray  # (1,) the plate's offset at the last record row [mm]
    held: np.ndarray  # (1,) int64: 1 when the last call returned at the end of a hold
    capped: np.ndarray  # (1,) int64: 1 while the plate moves at max_speed (the load not carried)
    capped_steps: np.ndarray  # (1,) int64: steps taken so, summed
    # (1,) int64: the step at which the plate was last put down on the packing (-1: not yet); kept
    # across calls, so that a step seated in an attempt before the call returned (a triangulation
    # rebuilt in a rearrangement pass) still records the event when it is accepted
    seat_step: np.ndarray


class State(NamedTuple):
    """The loop's state and counters (one-element arrays)."""

    t: np.ndarray  # time [ticks] at the end of the last completed step
    step: np.ndarray  # completed steps
    rebuilt: np.ndarray  # 1: the triangulation was just rebuilt (skip its check once)
    nbars: np.ndarray  # bars of the last step
    retriangulations: np.ndarray  # cut-off widenings so far
    newton: np.ndarray  # Newton corrections so far
    rebuilds: np.ndarray  # full triangulation rebuilds so far
    verify: np.ndarray  # verification re-solves so far
    assemblies: np.ndarray  # force-and-stiffness assemblies so far
    factorisations: np.ndarray  # factorisations so far
    max_residual: np.ndarray  # largest relative out-of-balance force of an accepted step
    max_overlap: np.ndarray  # largest core overlap seen [mm]
    last_residual: np.ndarray  # of the last accepted step
    dt: np.ndarray  # the current step [ticks]: Schedule.dt, or a sub-step after a cut-back
    successes: np.ndarray  # steps accepted in a row at the current sub-step
    cutbacks: np.ndarray  # steps retried as a sub-step of half the size
    substeps: np.ndarray  # accepted steps shorter than Schedule.dt
    min_dt: np.ndarray  # the shortest and longest accepted step [ticks]
    max_dt: np.ndarray
    braced: np.ndarray  # bars added by kernels.lattice.brace_bars, summed over solves
    # rearrangement (kernels.stepper, docs/model.md): passes with the piston held in which the
    # particles that would jump are tethered to their start (a per-particle trust region)
    relaxing: np.ndarray  # 1: the next solve is a rearrangement pass
    passes: np.ndarray  # rearrangement passes of the step being attempted
    rearrangements: np.ndarray  # rearrangement passes so far
    relax_dt: np.ndarray  # the sub-step [ticks] at which the jump did not shrink (0: none)
    far_ratio: np.ndarray  # the worst motion over its limit at the last attempt that moved too far
    rested: np.ndarray  # 1: the last pass found rest, the jump left belongs to the step
    tightened: np.ndarray  # tether tightenings of the current pass
    tether: np.ndarray  # (n,) each particle's tether stiffness in a pass [N/mm] (0: none)
    # adaptive steps: steps refused for their error estimate, and the estimate (over the tolerance)
    # and the step [ticks] of the last refusal (0: the last attempt was not refused)
    rejected: np.ndarray
    err_rej: np.ndarray
    dt_rej: np.ndarray
    jumped: np.ndarray  # 1: the last step was accepted with an error that halving did not shrink
    krylov: np.ndarray  # conjugate-gradient iterations on a kept sparse factor so far (_newton)
    krylov_failed: np.ndarray  # conjugate-gradient solves that fell back to a factorisation
    trust_clips: np.ndarray  # Newton corrections shortened to kernels.stepper.TRUST_MOVE
    # Coulomb walls (kernels.verification.coulomb_excess): the largest |T| - mu N of a sticking
    # contact over the accepted solves [N], and the accepted solves in which it passed the solver's
    # force tolerance (the contacts held after a slide that went back, or the last verification loop)
    coulomb_excess: np.ndarray
    coulomb_violations: np.ndarray
    coulomb_row: np.ndarray  # the largest |T| - mu N since the last record row [N] (R_EXCESS)
    # the largest motion back against its slide of a sliding contact at an accepted solve [mm]
    # (kernels.verification.coulomb_backslide: at most the crossing tolerance unless "cone")
    coulomb_backslide: np.ndarray
    # and the largest work mu N x that motion [mJ] of a contact that moved back past that tolerance
    coulomb_backslide_work: np.ndarray


class Failure(NamedTuple):
    """Why the loop stopped early: one field per meaning (-1 / NaN where it does not apply)."""

    step: np.ndarray  # the step that failed
    t: np.ndarray  # the time [ticks] the failed step was to reach
    particle: np.ndarray  # the particle concerned (TOO_FAR, SINGULAR, COINCIDENT)
    other: np.ndarray  # the second particle (COINCIDENT)
    axis: np.ndarray  # the axis without stiffness (SINGULAR)
    residual: np.ndarray  # relative out-of-balance force (NO_CONVERGENCE)
    correction: np.ndarray  # relative correction (NO_CONVERGENCE)
    cycle: np.ndarray  # the period of a cycle of Newton's last iterates (NO_CONVERGENCE; 0: none)
    u: np.ndarray  # (n, D) the failed step's last increments [mm] (NaN before one is tried)
    nbars: np.ndarray  # the bars of the failed step (Bars holds them)


def box_walls(width_mm: float, height_mm: float, piston_rate_mm: float,
              laws=(SMOOTH, SMOOTH, SMOOTH, SMOOTH), mu=(0.0, 0.0, 0.0, 0.0),
              drag=(0.0, 0.0, 0.0, 0.0), side_glide_mm: float = 0.0) -> Walls:  # fmt: skip
    """The 2D box: side walls at 0 and ``width``, the floor at 0, the piston at ``height``.

    The piston moves down by ``piston_rate_mm`` each tick, and both side walls up along their
    planes by ``side_glide_mm``. ``laws``, ``mu`` and ``drag`` [N s/mm]: per wall, in table order
    (left, right, floor, piston).
    """
    glide = np.zeros((4, 2))
    glide[0, 1] = glide[1, 1] = float(side_glide_mm)
    return Walls(
        axis=np.array([0, 0, 1, 1], np.int64),
        sign=np.array([1.0, -1.0, 1.0, -1.0]),
        offset=np.array([0.0, -float(width_mm), 0.0, -float(height_mm)]),
        rate=np.array([0.0, 0.0, 0.0, float(piston_rate_mm)]),
        law=np.array(laws, np.int64),
        mu=np.array(mu, np.float64),
        drag=np.array(drag, np.float64),
        glide=glide,
    )


def wall_friction(walls: Walls):
    """The kernels' ``friction`` argument: ``walls.mu`` when a wall has the FRICTION law with mu > 0,
    else None. With None the kernels are compiled without the sliding contacts' code
    (docs/performance.md, Cold compile); the values are read from ``walls.mu`` either way."""
    if any(law == FRICTION and mu > 0.0 for law, mu in zip(walls.law, walls.mu, strict=True)):
        return walls.mu
    return None


def new_contacts(n: int, dim: int, n_walls: int) -> Contacts:
    return Contacts(
        support=np.full((n, dim), NO_WALL, np.int64),
        prescribed=np.zeros((n, dim)),
        virtual=np.full((n, dim), NO_WALL, np.int64),
        hold_until=np.zeros(n),
        released=np.zeros(n, np.int64),
        flips=np.zeros((n, dim), np.int64),
        reaction=np.zeros(n_walls),
        shear=np.zeros((n_walls, dim)),
        tangent=np.full((n, dim), NO_WALL, np.int64),
        slip=np.zeros((n, dim)),
    )


def new_bars(n_edges: int) -> Bars:
    ne = max(1, n_edges)
    return Bars(
        keep=np.zeros(ne, np.int64),
        i=np.zeros(ne, np.int64),
        j=np.zeros(ne, np.int64),
        force=np.zeros(ne),
        law=np.zeros(ne, np.int64),
        length=np.zeros(ne),
        w=np.empty((ne, 3)),
    )


def new_work(ndof: int, hb: int, bands=None) -> Work:
    """The linear system's buffers; ``bands``: ``(ab, abf)``, zero band buffers of at least
    ``hb + 1`` columns to use instead of new ones (the kernels index them with the lattice's
    ``hb``)."""
    if bands is None:  # zeros: a sparse lattice's band is cleared on its pattern only
        bands = (np.zeros((ndof, hb + 1)), np.zeros((ndof, hb + 1)))
    return Work(
        ab=bands[0],
        abf=bands[1],
        first=np.zeros(ndof, np.int64),
        g=np.zeros(ndof),
        du=np.zeros(ndof),
        fixed=np.zeros(ndof, np.bool_),
        fixed_f=np.zeros(ndof, np.bool_),
        has_factor=np.zeros(1, np.bool_),
        swapped=np.zeros(1, np.bool_),
    )


def new_sparse(ndof: int, structure) -> Sparse:
    """The sparse factor's buffers for a large lattice; ``structure``: ``(Ap, Ai, br, bk, q, etree,
    Lnz)``, the pattern of kernels.sparse.band_pattern with its elimination tree and column counts
    (ensemble.compaction._sparse_structure), from which the supernodes are built
    (kernels.supernodal.supernodal_symbolic)."""
    Ap, Ai, br, bk, q, etree, Lnz = structure
    sn = supernodal_symbolic(ndof, Ap, Ai, etree=etree, Lnz=Lnz)
    qi = np.empty_like(q)
    qi[q] = np.arange(ndof)
    return Sparse(
        Ap=Ap, Ai=Ai, br=br, bk=bk, q=q, qi=qi, Ax=np.zeros(len(Ai)), sn=sn, fw=np.zeros(ndof),
        x=np.zeros(ndof), cg=np.zeros((4, ndof)),
    )  # fmt: skip


def new_predictor(history: int, n: int, dim: int) -> Predictor:
    return Predictor(
        hist=np.zeros((history, n, dim)),
        dts=np.ones(history),
        count=np.zeros(1, np.int64),
        kind=np.zeros(1, np.int64),
    )


def new_state(n: int) -> State:
    def i1():
        return np.zeros(1, np.int64)

    def f1():
        return np.zeros(1)

    return State(
        t=f1(), step=i1(), rebuilt=i1(), nbars=i1(), retriangulations=i1(), newton=i1(),
        rebuilds=i1(), verify=i1(), assemblies=i1(), factorisations=i1(), max_residual=f1(),
        max_overlap=f1(), last_residual=f1(), dt=np.ones(1), successes=i1(), cutbacks=i1(),
        substeps=i1(), min_dt=np.full(1, np.inf), max_dt=f1(), braced=i1(), relaxing=i1(),
        passes=i1(), rearrangements=i1(), relax_dt=f1(), far_ratio=f1(), rested=i1(),
        tightened=i1(), tether=np.zeros(n), rejected=i1(), err_rej=f1(), dt_rej=f1(),
        jumped=i1(), krylov=i1(), krylov_failed=i1(), trust_clips=i1(),
        coulomb_excess=f1(), coulomb_violations=i1(), coulomb_row=f1(), coulomb_backslide=f1(),
        coulomb_backslide_work=f1(),
    )  # fmt: skip


def new_failure(n: int, dim: int) -> Failure:
    return Failure(
        step=np.full(1, -1, np.int64),
        t=np.full(1, np.nan),
        particle=np.full(1, -1, np.int64),
        other=np.full(1, -1, np.int64),
        axis=np.full(1, -1, np.int64),
        residual=np.full(1, np.nan),
        correction=np.full(1, np.nan),
        cycle=np.zeros(1, np.int64),
        u=np.full((n, dim), np.nan),
        nbars=np.zeros(1, np.int64),
    )


def new_loading(history: int, wall: int, levels=(), ramp: float = 0.0, hold: float = 0.0,
                settle: float = 0.0, overlap_limit: float = np.inf,
                record_dz: float = np.inf, offset_limit: float = np.inf,
                max_speed: float = np.inf) -> Loading:  # fmt: skip
    """A Loading record: load control on ``wall`` (displacement control passes None instead)."""
    return Loading(
        wall=int(wall),
        levels=np.asarray(levels, np.float64).reshape(-1) if len(levels) else np.zeros(1),
        ramp=float(ramp),
        hold=float(hold),
        settle=float(settle),
        overlap_limit=float(overlap_limit),
        record_dz=float(record_dz),
        offset_limit=float(offset_limit),
        max_speed=float(max_speed),
        level=np.zeros(1, np.int64),
        phase=np.zeros(1, np.int64),
        t0=np.zeros(1),
        applied=np.zeros(1),
        speed=np.zeros(1),
        hist=np.zeros(history),
        dts=np.ones(history),
        count=np.zeros(1, np.int64),
        rows=np.zeros(1, np.int64),
        last_t=np.full(1, -np.inf),
        last_off=np.zeros(1),
        held=np.zeros(1, np.int64),
        capped=np.zeros(1, np.int64),
        capped_steps=np.zeros(1, np.int64),
        seat_step=np.full(1, -1, np.int64),
    )
