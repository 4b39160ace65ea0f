"""Stage 2: compaction of one packing by the evolutionary lattice (paper sections 2.2, 3, 4).

Thin Python over the compiled time loop :func:`kernels.stepper.run_steps`: it prepares the arrays,
rebuilds the Delaunay triangulation when the kernel asks for it, gathers snapshots, shows progress,
turns the record buffer into the ``steps.parquet`` rows (Eq. 14-16 and Fig. 13 observables), and turns
a mechanism or a failed solve into a :class:`~ensemble.errors.SimulationError` that names the step
and the compaction degree.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from ensemble.config import MAX_STEP_RADIUS, Config, ConfigError, surface_law
from ensemble.errors import Jammed, SimulationError
from ensemble.lattice import Triangulation, repair, triangulate
from ensemble.particles import Packing
from ensemble.snapshots import snapshot_schedule
from ensemble.tables import BAR_TYPES
from ensemble.units import G_M_S2, G_MM_S2, KG_M3_TO_T_MM3
from kernels import records as R
from kernels import stepper as S
from kernels.contact import envelope_table
from kernels.lattice import delaunay_still_valid
from kernels.laws import BAR_NONE, bar_force, geometric_types
from kernels.sparse import band_pattern, ldl_etree, minimum_degree

__all__ = [
    "CompactionResult",
    "compact",
    "step_schedule",
    "particle_weights_N",
    "stiffest_contact_N_per_mm",
    "virtual_stiffness_used",
    "check_step_size",
]

# A rebuilt lattice differs from the one before by a few flipped edges: the sparse factor keeps the
# particle order of the lattice before (kernels.sparse.minimum_degree, 32 ms at 8,400 particles)
# while the entries of L stay within this factor of those of the order when it was computed
ORDER_SLACK = 1.2
# extra columns of a shared band buffer (_Bands): the half-band of a rebuilt lattice varies by a few
BAND_SLACK = 16
# recent triangulations kept for reuse when the lattice swaps back (see the REBUILD branch)
RECENT_TRIANGULATIONS = 6
# a triangulation taken back within this many steps of its last use predicts from its own history
PRED_MEMORY = 25

# Regularised virtual bars (docs/robustness.md). The banded Cholesky tells a mechanism from a soft
# degree of freedom by a pivot below PIVOT_RTOL = 1e-13 of its row's diagonal (kernels.solve); a
# virtual stiffness below ~1e-13 of the stiffest contact is numerically a mechanism. Virtual bars
# only keep the lattice solvable (section 3.3) and store no load, so kv is raised to KV_RTOL times
# the stiffest contact the scene can form: their share of any force is then below 1e-11, seven
# orders under the Newton tolerance, and a row of a few such contacts keeps a pivot ~100 x the test.
KV_RTOL = 1e-11

# Load control (docs/model.md): rows of the record buffer per call (a full buffer returns to Python,
# which keeps the rows and empties it), and the core overlap, as a share of the smallest core
# radius, past which a load is more than the cores bear (Eq. 9-10 is a small-overlap law)
LOAD_RECORD_ROWS = 4096
OVERLOAD_SHARE = 0.25
# the names of kernels.stepper's EVENT_* codes (steps.parquet, column event)
LOAD_EVENTS = ("", "seated", "ramped", "held")

DIM = 2  # stage 2 is planar (kernels.lattice); the kernels take positions as (n, DIM)


@dataclass
class CompactionResult:
    steps: pd.DataFrame
    snapshots: pd.DataFrame | None
    summary: dict


# the config surface (``walls.<surface>``) of each wall of the box: left, right, floor, piston
WALL_SURFACES = ("side", "side", "floor", "piston")


def wall_laws(cfg: Config) -> tuple[tuple[int, ...], tuple[float, ...], tuple[float, ...]]:
    """The law, Coulomb coefficient and slide drag [N s/mm] of each wall of the box (left, right,
    floor, piston).

    Coulomb friction with mu = 0 is the smooth wall, and runs as one: the same tables, bit for bit
    (its slide drag too: a wall that holds nothing along its plane has no slide).
    """
    w = cfg.walls
    laws, mus = [], []
    for surface in WALL_SURFACES:
        law = R.WALL_LAWS[surface_law(w, surface)]  # friction with mu = 0 runs as smooth
        mu = float(getattr(w, f"{surface}_friction"))
        laws.append(law)
        mus.append(mu if law == R.FRICTION else 0.0)
    drags = tuple(float(w.slide_drag_N_s_per_mm) if law == R.FRICTION else 0.0 for law in laws)
    return tuple(laws), tuple(mus), drags


def step_schedule(cfg: Config) -> tuple[int, float, float]:
    """Number of steps, piston step [mm] and the time step actually used [s].

    The piston travel is split into a whole number of equal steps ``v dt`` (section 2.2.4); when
    ``displacement / (v dt)`` is not whole, dt is adjusted by less than one step in all so that the
    final compaction degree is exactly the target.
    """
    c = cfg.compaction
    n = max(1, int(round(c.displacement_mm / (c.velocity_mm_s * c.dt_s))))
    dz = c.displacement_mm / n
    return n, dz, dz / c.velocity_mm_s


def load_levels_N(cfg: Config) -> np.ndarray:
    """The force on the model's piston after each weight [N] (docs/model.md, Load control).

    ``loading.loads_kg`` times g = 9.81 m/s^2, or ``loading.loads_N``. With
    ``loading.piston_diameter_mm`` the loads are the test's, on a circular piston of that diameter:
    the model's piston (the box width times the depth) takes the same pressure.
    """
    lo = cfg.loading
    f = np.asarray(lo.loads_kg, np.float64) * G_M_S2 if lo.loads_kg else np.asarray(lo.loads_N, np.float64)
    if lo.piston_diameter_mm is not None:
        f = f * (cfg.scene.width_mm * cfg.scene.depth_mm) / (math.pi * lo.piston_diameter_mm**2 / 4.0)
    return f


def particle_weights_N(cfg: Config, rc: np.ndarray, rp: np.ndarray) -> np.ndarray:
    """Self-weight of each particle [N] as a sphere of core and binder (docs/model.md).

    The bar laws use 3D contact areas (section 3.2.2), so a particle's weight is taken as that of
    the sphere it stands for, not of a disk of the out-of-plane depth.
    """
    m = cfg.materials
    vol_c = 4.0 / 3.0 * math.pi * rc**3
    vol_b = 4.0 / 3.0 * math.pi * (rp**3 - rc**3)
    mass_t = (vol_c * m.core_density_kg_m3 + vol_b * m.binder_density_kg_m3) * KG_M3_TO_T_MM3
    return mass_t * G_MM_S2


def stiffest_contact_N_per_mm(cfg: Config, rc: np.ndarray, rp: np.ndarray, dz: float, dt: float) -> float:
    """The largest tangent stiffness a contact of the scene can reach [N/mm] (Eq. 9-13).

    The core spring ``ks pi Rbar^2`` of the two largest cores, and the binder tangent of the two
    largest particles closing at the piston's rate, sampled over the whole binder overlap.
    """
    m = cfg.materials
    k = int(np.argmax(rp))
    r, c = float(rp[k]), float(rc[k])
    kmax = m.core_stiffness_MPa_per_mm * math.pi * c * c if c > 0.0 else 0.0
    if r > c:
        for d in np.linspace(2.0 * c, 2.0 * r, 65)[1:-1]:
            _, kt, _ = bar_force(
                d, d + dz, c, c, r, r, 0.0, m.binder_E_MPa, m.binder_viscosity_MPa_s, dt, 0.0
            )
            kmax = max(kmax, kt)
    return float(kmax)


def virtual_stiffness_used(cfg: Config, rc: np.ndarray, rp: np.ndarray, dz: float, dt: float) -> float:
    """``materials.virtual_stiffness_N_per_mm``, raised to ``KV_RTOL`` x the stiffest contact."""
    kv = cfg.materials.virtual_stiffness_N_per_mm
    return max(kv, KV_RTOL * stiffest_contact_N_per_mm(cfg, rc, rp, dz, dt))


def check_step_size(cfg: Config, rp: np.ndarray) -> None:
    """Refuse no piston travel, and a piston step ``v dt`` above ``MAX_STEP_RADIUS`` x the
    smallest particle radius (ConfigError naming the key)."""
    c = cfg.compaction
    if not c.displacement_mm > 0.0:
        raise ConfigError(
            "compaction.displacement_mm", c.displacement_mm, "must be positive: nothing to compact"
        )
    n_steps, dz, _ = step_schedule(cfg)
    rmin = float(np.min(rp))
    limit = MAX_STEP_RADIUS * rmin
    if dz > limit:
        raise ConfigError(
            "compaction.dt_s",
            c.dt_s,
            f"the piston step v dt = {dz:.4g} mm ({n_steps} step{'s' if n_steps > 1 else ''}) "
            f"exceeds {MAX_STEP_RADIUS:g} x the smallest particle radius ({rmin:.4g} mm), too "
            f"coarse for the incremental lattice; at velocity_mm_s = {c.velocity_mm_s:g} use "
            f"dt_s <= {limit / c.velocity_mm_s:.3g}",
        )


class _Lattice:
    """One triangulation with what the kernel keeps per triangulation: its bars, its linear system
    and the Newton predictor's history of the steps computed with it."""

    def __init__(self, n: int, tri: Triangulation, sparse_min_dof: int | None = None,
                 prev: _Lattice | None = None, bands: _Bands | None = None):  # fmt: skip
        ne = max(1, len(tri.edge_i))
        # each edge's last binder redistribution (distance, angle, d-derivative): the start of
        # its next angle solve (kernels.assembly.assemble)
        self.lattice = R.Lattice(
            tri.triangles, tri.quads, tri.hull, tri.edge_i, tri.edge_j, np.full((ne, 3), -1.0),
            tri.perm, int(tri.hb), bool(tri.always_rebuild),
        )  # fmt: skip
        self.tri = tri
        self.bars = R.new_bars(len(tri.edge_i))
        sparse = None
        self.order = None  # the sparse factor's particle order, and the fill it had when computed
        self.order_fill = 0
        if sparse_min_dof is not None and DIM * n >= sparse_min_dof and len(tri.edge_i):
            # a large lattice (None: the band, as for tests); a rebuilt lattice keeps the order of
            # the one before while its fill stays within ORDER_SLACK of a fresh order's
            if prev is not None and prev.order is not None:
                sparse = _sparse_structure(tri, n, prev.order)
                if sparse[6].sum() <= ORDER_SLACK * prev.order_fill:
                    self.order, self.order_fill = prev.order, prev.order_fill
                else:
                    sparse = None
            if sparse is None:
                self.order = minimum_degree(n, tri.edge_i, tri.edge_j)
                sparse = _sparse_structure(tri, n, self.order)
                self.order_fill = int(sparse[6].sum())
        shared = bands.get(DIM * n, int(tri.hb)) if sparse is not None and bands is not None else None
        self.work = R.new_work(DIM * n, tri.hb, shared)
        # None on a small lattice: run_steps is then compiled without the sparse path
        self.sparse = R.new_sparse(DIM * n, sparse) if sparse is not None else None
        # the Newton predictor's history of free increments computed with this triangulation
        # (kernels.stepper._predict), and the last step it was updated at
        self.predictor = R.new_predictor(S.N_PRED_HISTORY, n, DIM)
        self.last_step = -1
        self.entry = None  # run_steps' compiled entry for this lattice's arguments (_call_run_steps)

    def leave(self) -> None:
        """Before another lattice takes over: zero this one's entries of the band buffers, which a
        sparse lattice shares with the others (_Bands; kernels.stepper._newton clears only its own
        pattern before each assembly)."""
        w, s = self.work, self.sparse
        if s is not None:
            w.ab[s.br, s.bk] = 0.0
            w.abf[s.br, s.bk] = 0.0

    def take_history(self, other: _Lattice, step: int) -> None:
        """Start from ``other``'s predictor history unless this one's is recent (PRED_MEMORY)."""
        if self.last_step < 0 or step - self.last_step > PRED_MEMORY:
            for mine, theirs in zip(self.predictor, other.predictor, strict=True):
                mine[:] = theirs


class _Bands:
    """The two band buffers (kernels.records.Work.ab, .abf) that the sparse lattices of one
    compaction share: a lattice reads and writes only its pattern there, and zeroes it when another
    takes over (_Lattice.leave), so the rest stays zero. Without it each rebuild allocated and
    touched two bands of ``2n (hb + 1)`` doubles (144 MB at 8,400 particles) and every kept recent
    lattice held its own pair. A lattice with a wider band gets new buffers (with BAND_SLACK more
    columns); the ones before keep theirs."""

    def __init__(self) -> None:
        self.ab: np.ndarray | None = None
        self.abf: np.ndarray | None = None

    def get(self, ndof: int, hb: int) -> tuple[np.ndarray, np.ndarray]:
        if self.ab is None or self.ab.shape[0] != ndof or self.ab.shape[1] < hb + 1:
            self.ab = np.zeros((ndof, hb + 1 + BAND_SLACK))
            self.abf = np.zeros((ndof, hb + 1 + BAND_SLACK))
        return self.ab, self.abf


def _fingerprint(value) -> object:
    """What Numba's type of ``value`` depends on, for the arguments of run_steps: an array's dtype,
    dimension, layout, writeability and alignment; a record's type and its fields'; of anything
    else, its Python type."""
    if isinstance(value, np.ndarray):
        f = value.flags
        return value.dtype, value.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned
    if isinstance(value, tuple):
        return type(value), *(_fingerprint(v) for v in value)
    return type(value)


def _call_run_steps(lat: _Lattice, args: tuple, entries: dict) -> int:
    """``kernels.stepper.run_steps(*args)`` through the entry point compiled for the arguments'
    types, not through the dispatcher.

    A call of a Numba dispatcher types every argument before it runs the compiled code: for the
    18 records of arrays of ``run_steps`` about 60 us, paid at every return to Python (every
    triangulation switch: a fifth of the steps of paper-section4 at dt 1e-4, docs/performance.md).
    Within one compaction only the lattice's own records change between calls, so ``entries``
    (one dict per compaction) maps the fingerprint of a lattice's records to the entry point of
    ``run_steps`` for them: the first lattice of a kind goes through the dispatcher (which compiles
    or loads the kernel) and its entry point is looked up among the compiled signatures once; every
    later call runs the same machine code directly. Where no compiled signature matches (a plain
    function under ``NUMBA_DISABLE_JIT=1``) the dispatcher is kept."""
    if lat.entry is None:
        key = _fingerprint((lat.lattice, lat.predictor, lat.bars, lat.work, lat.sparse))
        lat.entry = entries.get(key)
        if lat.entry is None:
            run = S.run_steps
            code = run(*args)
            overloads = getattr(run, "overloads", None)
            compiled = overloads.get(tuple(run.typeof_pyval(a) for a in args)) if overloads else None
            lat.entry = entries[key] = compiled.entry_point if compiled is not None else run
            return code
    return lat.entry(*args)


def _sparse_structure(tri: Triangulation, n: int, order: np.ndarray | None = None) -> tuple:
    """The sparse factor's symbolic structure for one triangulation in the particle order ``order``
    (kernels.sparse; None: its own minimum-degree order): the pattern, its elimination tree and
    the column counts of L (``Lnz.sum()``: the order's fill). The supernodes follow in
    kernels.records.new_sparse, only for an order that is kept."""
    if order is None:
        order = minimum_degree(n, tri.edge_i, tri.edge_j)
    Ap, Ai, br, bk, q = band_pattern(tri.edge_i, tri.edge_j, tri.perm, int(tri.hb), DIM, order)
    ndof = DIM * n
    etree = np.empty(ndof, np.int64)
    Lnz = np.empty(ndof, np.int64)
    ldl_etree(ndof, Ap, Ai, etree, Lnz, np.empty(ndof, np.int64))
    return Ap, Ai, br, bk, q, etree, Lnz


def compact(cfg: Config, packing: Packing, progress: bool = False) -> CompactionResult:
    """Compact ``packing`` as ``cfg.compaction`` asks; return the recorded steps and snapshots.

    Raises
    ------
    SimulationError
        A mechanism that ``max_retriangulations`` cut-off widenings could not cure, a Newton solve
        that did not converge, or a non-finite or lost particle; the message names the step and the
        compaction degree.
    """
    t0 = time.perf_counter()
    c = cfg.compaction
    m = cfg.materials
    width = float(packing.width_mm)
    h0 = float(cfg.scene.height_mm)
    pos = np.column_stack([packing.x_mm, packing.y_mm]).astype(np.float64)  # (n, DIM), C order
    rc = np.ascontiguousarray(packing.r_core_mm, dtype=np.float64)
    rp = np.ascontiguousarray(packing.r_mm, dtype=np.float64)
    n = len(pos)
    if n == 0:
        raise SimulationError("the packing holds no particle")
    load_mode = cfg.loading.mode == "load"
    if load_mode:
        # the piston is a plate under the force schedule (docs/model.md, Load control): no piston
        # step, a tick is compaction.dt_s, and the run ends with the last hold
        levels = load_levels_N(cfg)
        dt = float(c.dt_s)
        dz = 0.0
        ramp_t = float(cfg.loading.ramp_s / dt)
        hold_t = float(cfg.loading.hold_s / dt)
        # the longest the schedule may last [ticks]: each load's ramp and hold, and one step past
        # them (a hold ends at the end of a step, which may be dt_max_s long)
        longest_step = float(c.dt_max_s / dt) if c.adaptive else 1.0
        n_steps = int(math.ceil(len(levels) * (ramp_t + hold_t + longest_step))) + 1
    else:
        check_step_size(cfg, rp)
        n_steps, dz, dt = step_schedule(cfg)
    kv = virtual_stiffness_used(cfg, rc, rp, dz, dt)
    scale = float(np.mean(rp))
    bare = bool(np.all(rp <= rc))  # rigid cores with no binder: they may jam (Jammed)
    fext = np.zeros((n, DIM))
    if c.self_weight:
        fext[:, 1] = -particle_weights_N(cfg, rc, rp)

    # Time runs in ticks of the step dt (kernels.records): the piston moves dz a tick, and a
    # compaction degree D is reached at D h0 / dz ticks, rounded to a whole step.
    # record schedule: every record_every of compaction degree, plus the first and last step
    if load_mode:  # records at the loop's events and log-spaced in time (kernels.stepper.run_steps)
        rec_steps = np.zeros(0, np.int64)
        snap_ticks = {0.0: [0.0]} if 0.0 in cfg.output.snapshots_at else {}
    else:
        degs = np.arange(0.0, c.displacement_mm / h0 + cfg.output.record_every, cfg.output.record_every)
        rec_steps = np.unique(np.clip(np.round(degs * h0 / dz).astype(np.int64), 1, n_steps))
        rec_steps = np.unique(np.concatenate([rec_steps, [1, n_steps]])).astype(np.int64)
        snap_ticks = {float(k): v for k, v in snapshot_schedule(cfg.output, h0, dz, n_steps).items()}
    stop_t = np.array(sorted(k for k in snap_ticks if k >= 1), dtype=np.float64)

    # the binder envelope peak depends on the two total radii only: once per pair of radius classes
    pcls, peak_d, peak_lc = envelope_table(rp)
    particles = R.Particles(rc, rp, fext.copy(), pcls, peak_d, peak_lc, fext)
    materials = R.Materials(
        float(m.core_stiffness_MPa_per_mm), float(m.binder_E_MPa),
        float(m.binder_viscosity_MPa_s), float(kv), float(m.wall_tensile_strength_N),
    )  # fmt: skip
    numerics = R.Numerics(
        cutoff=float(c.bar_cutoff),
        cutoff_growth=float(c.cutoff_growth),
        max_retriangulations=int(c.max_retriangulations),
        tol=float(c.tolerance),
        max_newton=int(c.max_newton_iterations),
        max_verify=int(c.max_verification_loops),
        overlap_rtol=float(c.core_overlap_tolerance),
        scale=scale,
        lscale=max(width, h0),
        min_substep_ratio=float(c.min_substep_ratio),
        min_bracing=float(c.min_bracing),
        krylov_max=int(c.krylov_iterations),
        cone_reversal=cfg.walls.slide_reversal == "cone",
    )
    walls = R.box_walls(width, h0, dz, *wall_laws(cfg),
                        side_glide_mm=float(cfg.walls.side_velocity_mm_s * dt))
    friction = R.wall_friction(walls)  # None: run_steps compiled without the sliding contacts
    # the adaptive steps' local error allowed (None: fixed steps, compiled without the estimate)
    step_tol = float(c.step_tolerance) if c.adaptive else None
    n_walls = len(walls.axis)
    schedule = R.Schedule(
        t_end=float(n_steps),
        record_t=rec_steps.astype(np.float64),
        stop_t=stop_t,
        chunk=2000,
        dt_s=float(dt),
        dt=1.0,
        ramp=float(c.gravity_ramp_s / dt),
        dt_max=float(c.dt_max_s / dt) if c.adaptive else 1.0,
    )
    rec = np.zeros((LOAD_RECORD_ROWS if load_mode else len(rec_steps), S.record_columns(n_walls)))
    rows: list[np.ndarray] = []  # load control: the record rows of the calls so far
    state = R.new_state(n)
    state.dt[0] = schedule.dt
    failure = R.new_failure(n, DIM)
    if load_mode:
        rc_min = float(np.min(rc))
        loading = R.new_loading(
            S.N_PRED_HISTORY, wall=R.PISTON, levels=levels, ramp=ramp_t, hold=hold_t,
            settle=float(cfg.loading.settle_rate_mm_s * dt),
            overlap_limit=OVERLOAD_SHARE * rc_min if rc_min > 0.0 else np.inf,
            record_dz=float(cfg.output.record_every * h0),
            offset_limit=-(h0 - float(c.displacement_mm)),
            max_speed=float(c.velocity_mm_s * dt),
        )  # fmt: skip
        loading.phase[0] = 0 if ramp_t > 0.0 else 1
    else:
        loading = None  # displacement control: run_steps is compiled without the plate's code
    held: list[dict] = []  # load control: the state at the end of each hold
    contacts = R.new_contacts(n, DIM, n_walls)  # kept across triangulation rebuilds
    snapshots: list[pd.DataFrame] = []
    tri = triangulate(pos[:, 0], pos[:, 1])
    bands = _Bands()
    lat = _Lattice(n, tri, int(c.sparse_min_dof), bands=bands)
    recent = [] if tri.always_rebuild else [lat]
    switches = 0
    qhull_rebuilds = 0  # new triangulations that Lawson flips did not give (ensemble.lattice.repair)
    entries: dict = {}  # run_steps' entry points by the types of a lattice's records (_call_run_steps)
    state.rebuilt[0] = 1
    if 0.0 in snap_ticks:
        for s in snap_ticks[0.0]:
            snapshots.append(_initial_snapshot(cfg, pos, rc, rp, tri, s))

    def degree_now() -> float:
        """The compaction degree of the piston's position at the last completed step (Eq. 14)."""
        if load_mode:
            return (h0 + float(walls.offset[R.PISTON])) / h0  # the plane -y = offset: h = -offset
        return float(state.t[0]) * dz / h0

    def where(k: int, t: float | None = None) -> str:
        """Step ``k``, and the compaction degree at its end (time ``t`` in ticks, default k)."""
        if load_mode:
            lvl = min(int(loading.level[0]), len(levels) - 1)
            return (
                f"step {k} (time {(state.t[0] if t is None else t) * dt:.6g} s, load "
                f"{lvl + 1} of {len(levels)} ({levels[lvl]:.4g} N), compaction degree "
                f"{degree_now():.4%})"
            )
        return f"step {k} (compaction degree {(k if t is None else t) * dz / h0:.4%})"

    def recorded() -> np.ndarray:
        """The record rows so far."""
        if load_mode:
            return np.concatenate([*rows, rec[: int(loading.rows[0])]])
        return rec[: int(np.searchsorted(schedule.record_t, state.t[0], side="right"))]

    def counters() -> dict:
        """The run's counters and step control so far (runs.parquet), a failed run's too."""
        return {
            "steps": int(state.step[0]),  # accepted steps (sub-steps and adaptive steps included)
            "max_residual": float(state.max_residual[0]),
            "max_core_overlap_mm": float(state.max_overlap[0]),
            "retriangulations": int(state.retriangulations[0]),
            "rebuilds": int(state.rebuilds[0]),
            "triangulation_reuses": int(switches),
            "qhull_rebuilds": int(qhull_rebuilds),  # of the rebuilds, those flips left to Qhull
            "newton_iterations": int(state.newton[0]),
            "assemblies": int(state.assemblies[0]),
            "factorisations": int(state.factorisations[0]),
            "krylov_iterations": int(state.krylov[0]),
            "krylov_fallbacks": int(state.krylov_failed[0]),
            "trust_clips": int(state.trust_clips[0]),
            # Coulomb walls: the largest |T| - mu N of a sticking contact over the accepted solves,
            # and the solves past the solver's force tolerance (docs/model.md, Wall laws)
            "max_coulomb_excess_N": float(state.coulomb_excess[0]),
            "coulomb_violations": int(state.coulomb_violations[0]),
            # and the largest motion back against a slide that an accepted solve kept [mm]
            # ("cone" lets a contact slide on after two changes in a step; docs/model.md, Wall laws)
            "max_coulomb_backslide_mm": float(state.coulomb_backslide[0]),
            "max_coulomb_backslide_work_mJ": float(state.coulomb_backslide_work[0]),
            "verification_resolves": int(state.verify[0]),
            "substeps": int(state.substeps[0]),
            "cutbacks": int(state.cutbacks[0]),
            "rejected_steps": int(state.rejected[0]),
            "rearrangements": int(state.rearrangements[0]),
            "min_dt_s": float(state.min_dt[0] * dt),
            "max_dt_s": float(state.max_dt[0] * dt),
            "braced_bars": int(state.braced[0]),
            "dt_s": float(dt),
            "virtual_stiffness_used_N_per_mm": float(kv),
            "compaction_wall_s": time.perf_counter() - t0,
            **({"capped_steps": int(loading.capped_steps[0])} if load_mode else {}),
        }

    def failed(message: str, kind: type[SimulationError] = SimulationError,
               ended_at: float | None = None) -> SimulationError:  # fmt: skip
        """The error (``kind``) with what the realization did up to the failure
        (docs/robustness.md): the steps recorded so far and the particles and bars of the failing
        step; its ``degree`` is ``ended_at``, else the one the failing step was to reach."""
        steps = _steps_frame(cfg, packing, recorded(), dt, h0, width)
        if load_mode:
            degree = degree_now()
        else:
            degree = float(failure.t[0]) * dz / h0 if np.isfinite(failure.t[0]) else float(state.t[0]) * dz / h0
        snap = _snapshot(pos, rc, rp, lat.bars, int(failure.nbars[0]), degree, degree)
        snap["ux_mm"] = np.nan
        snap["uy_mm"] = np.nan
        part = snap["kind"] == "particle"
        snap.loc[part, "ux_mm"] = failure.u[:, 0]
        snap.loc[part, "uy_mm"] = failure.u[:, 1]
        taken = pd.concat(snapshots, ignore_index=True) if snapshots else None
        return kind(message, steps=steps, snapshot=snap, snapshots=taken,
                    degree=degree if ended_at is None else ended_at, summary=counters())  # fmt: skip

    bar = None
    if progress:
        from tqdm import tqdm

        if load_mode:
            bar = tqdm(total=len(levels), unit="load", desc=cfg.scene.name, leave=False, mininterval=0.5)
        else:
            bar = tqdm(total=n_steps, unit="step", desc=cfg.scene.name, leave=False, mininterval=0.5)
    try:
        while True:
            code = _call_run_steps(lat, (
                pos, particles, lat.lattice, walls, contacts, materials, numerics, schedule,
                state, lat.predictor, lat.bars, lat.work, lat.sparse, failure, rec, loading,
                friction, step_tol,
            ), entries)  # fmt: skip
            step = int(state.step[0])
            if load_mode:
                rows.append(rec[: int(loading.rows[0])].copy())
                loading.rows[0] = 0
                if loading.held[0]:  # a hold ended: its state is a point of Fig. 17c/d
                    k = int(loading.level[0]) - 1
                    held.append({"load_N": float(levels[k]), "time_s": float(state.t[0] * dt),
                                 "compaction_degree": degree_now(),
                                 "piston_force_N": float(rows[-1][-1, S.R_WALLS + R.PISTON])})  # fmt: skip
                    if cfg.output.snapshots_at or cfg.output.snapshot_every > 0.0:
                        snapshots.append(_snapshot(pos, rc, rp, lat.bars, int(state.nbars[0]),
                                                   float(k + 1), degree_now()))  # fmt: skip
                    if bar is not None:
                        bar.update(1)
            elif bar is not None:  # in whole steps of dt_s reached (sub-steps and passes are not steps)
                bar.update(int(state.t[0] + 1e-9) - bar.n)
            if not np.all(np.isfinite(pos)):
                raise failed(f"non-finite particle position after {where(step, state.t[0])}")
            lat.last_step = step
            if code == S.REBUILD:
                # Near-co-circular centres can make the Delaunay triangulation swap back and forth
                # between a few states as the packing creeps. A recent triangulation that passes
                # the check is, by the Delaunay lemma, the triangulation now: take it back instead
                # of calling Qhull again.
                # Each triangulation keeps the predictor history of the steps computed with it:
                # a lattice that flips back starts from the increments of its own bars.
                prev = lat
                prev.leave()  # another lattice takes over, a recent one or a new one
                for k, old in enumerate(recent):
                    t_old = old.tri
                    if k > 0 and delaunay_still_valid(pos, t_old.triangles, t_old.quads, t_old.hull, scale):
                        recent.insert(0, recent.pop(k))
                        lat = old
                        switches += 1
                        break
                else:
                    # a few flips of the current one (kernels.lattice.lawson_flips), else Qhull
                    tri = repair(prev.tri, pos, scale)
                    if tri is None:
                        tri = triangulate(pos[:, 0], pos[:, 1])
                        qhull_rebuilds += 1
                    lat = _Lattice(n, tri, int(c.sparse_min_dof), prev, bands)
                    state.rebuilds[0] += 1
                    if not tri.always_rebuild:
                        recent.insert(0, lat)
                        del recent[RECENT_TRIANGULATIONS:]
                lat.take_history(prev, step)
                state.rebuilt[0] = 1
                continue
            if code == S.STOP:
                t_now = float(state.t[0])
                if t_now in snap_ticks:
                    nb = int(state.nbars[0])
                    degree = t_now * dz / h0
                    for s in snap_ticks.pop(t_now):  # listed once: a resumed call does not stop again
                        snapshots.append(_snapshot(pos, rc, rp, lat.bars, nb, s, degree))
                continue
            if code == S.DONE:
                if load_mode and len(held) < len(levels):  # pragma: no cover - a bug
                    raise RuntimeError(f"the schedule ended after {len(held)} of {len(levels)} holds")
                break
            if code == S.OVERLOADED:
                raise failed(_overload_message(cfg, failure, state, walls, levels, loading, where))
            if bare and _core_chain_spans(failure, lat.bars, contacts, rc):
                cause = _failure_message(code, failure, cfg, pos, rp, where, lat.bars, state, advice=False)
                raise failed(
                    "a chain of bare cores spans the sample from the piston to the floor, and the "
                    f"compaction cannot go on: {cause}",
                    Jammed, ended_at=float(state.t[0]) * dz / h0,  # the last step it reached
                )  # fmt: skip
            raise failed(_failure_message(code, failure, cfg, pos, rp, where, lat.bars, state))
    finally:
        if bar is not None:
            bar.close()

    h_end = -float(walls.offset[R.PISTON]) if load_mode else h0 - n_steps * dz
    outside = _outside(pos, rp, width, h_end, scale)
    if outside:
        raise failed(outside)
    steps = _steps_frame(cfg, packing, recorded(), dt, h0, width)
    summary = {**counters(), "final_compaction_degree": float((h0 - h_end) / h0)}
    if load_mode:  # the state at the end of each hold (runs.parquet; ensemble.reducer.reduce_holds)
        summary["held_load_N"] = [h["load_N"] for h in held]
        summary["held_time_s"] = [h["time_s"] for h in held]
        summary["held_compaction_degree"] = [h["compaction_degree"] for h in held]
        summary["held_piston_force_N"] = [h["piston_force_N"] for h in held]
        area = width * float(cfg.scene.depth_mm)  # the piston face: a 2D force over the depth
        summary["held_vertical_pressure_MPa"] = [h["piston_force_N"] / area for h in held]
    snaps = pd.concat(snapshots, ignore_index=True) if snapshots else None
    return CompactionResult(steps=steps, snapshots=snaps, summary=summary)


def _failure_message(code: int, failure: R.Failure, cfg: Config, pos, rp, where, bars: R.Bars,
                     state: R.State, advice: bool = True) -> str:  # fmt: skip
    """What a failure code of the kernel means, naming its cause, the step and the degree, and
    (with ``advice``) what would let the step through.

    Every failure but COINCIDENT comes after the cut-back: the step was retried in halves down to
    ``compaction.min_substep_ratio`` of ``compaction.dt_s``, so a smaller dt is not the advice.
    """
    c = cfg.compaction
    fail = int(failure.step[0])
    at = where(fail, float(failure.t[0]))
    floor = (
        f"even in sub-steps down to {c.min_substep_ratio:g} x compaction.dt_s"
        if c.min_substep_ratio < 1.0
        else "with no cut-back (compaction.min_substep_ratio = 1)"
    )
    if code == S.SINGULAR:
        p, axis = int(failure.particle[0]), int(failure.axis[0])
        text = (
            f"singular stiffness matrix (a mechanism) at {at} {floor}: particle {p} has no "
            f"{'xyz'[axis]} stiffness after {c.max_retriangulations} retriangulations with the bar "
            f"cut-off widened to {c.bar_cutoff * c.cutoff_growth**c.max_retriangulations:.3g}"
        )
        hint = "raise compaction.max_retriangulations or compaction.bar_cutoff"
    elif code == S.NO_CONVERGENCE:
        res, du = float(failure.residual[0]), float(failure.correction[0])
        if not np.isfinite(res):
            return (
                f"the Newton correction became non-finite at {at}: two particle centres coincide "
                f"or a bar law returned NaN"
            )
        text = (
            f"Newton-Raphson did not converge in {c.max_newton_iterations} iterations at {at} "
            f"{floor}: relative out-of-balance force {res:.3g} "
            f"({'>' if res > c.tolerance else '<='} tolerance {c.tolerance:g}), last "
            f"relative correction {du:.3g} ({'>' if du > c.tolerance else '<='} tolerance "
            f"{c.tolerance:g})"
        )
        if int(state.passes[0]) > 0 or int(state.relaxing[0]) != 0:
            # a solve that stalled at the floor went into rearrangement passes (docs/robustness.md,
            # item 14): they did not get it through either
            text += "; the rearrangement passes with the piston held did not get it through either"
        hint = "raise compaction.max_newton_iterations or lower compaction.min_substep_ratio"
        period = int(failure.cycle[0])
        if period > 0:
            # the last iterates repeat (kernels.stepper.CYCLE_MEMORY): more of them do not help
            text += (
                f"; its last iterates repeat with period {period}: a kink of a contact or wall "
                f"law that every iteration crosses again, which more iterations do not cure"
            )
            laws, _, drags = wall_laws(cfg)  # friction with mu = 0 is a smooth wall there
            coulomb = list(dict.fromkeys(f"walls.{surface}" for surface, law
                                         in zip(WALL_SURFACES, laws, strict=True) if law == R.FRICTION))  # fmt: skip
            if coulomb and not any(drags):
                # docs/validation.md: without the slide drag no section-6 realization ran
                hint = (
                    f"Coulomb walls ({', '.join(coulomb)} = \"friction\") without a slide drag do "
                    f"not run through this (docs/validation.md): set walls.slide_drag_N_s_per_mm "
                    f"(0.05 ran the section-6 scenes; docs/model.md, Wall laws), or use \"fixed\", "
                    f"their limit of a large mu"
                )
            else:
                hint = "the state is in the failure snapshot (runs.parquet, failure_snapshot)"
    elif code == S.TOO_FAR:
        i = int(failure.particle[0])
        nb = int(failure.nbars[0])
        touching = (bars.i[:nb] == i) | (bars.j[:nb] == i)
        contacts = int(np.sum(touching & (bars.law[:nb] != BAR_NONE)))
        held = (
            "it is held by virtual bars only (its contacts are open or in tension)"
            if contacts == 0
            else f"it has {contacts} contact bar{'s' if contacts > 1 else ''}, too soft to hold it"
        )
        passes = int(state.passes[0])
        text = (
            f"particle {i} (r = {rp[i]:.4g} mm) moved more than {S.MAX_MOVE:g} x its radius in "
            f"{at} {floor}, too far for the incremental lattice: {held}"
        )
        # no rearrangement pass was tried: the jump was at most JUMP times the walls' increment,
        # which a shorter step shrinks
        hint = (
            f"lower compaction.min_substep_ratio or compaction.dt_s (the jump is no more than "
            f"{S.JUMP:g} x the piston's increment, which shrinks with the step)"
        )
        if passes >= S.MAX_PASSES:
            text = (
                f"particle {i} (r = {rp[i]:.4g} mm) was still moving after {passes} rearrangement "
                f"passes with the piston held at {at}: it found no resting place in the lattice"
            )
            hint = "its path is in the failure snapshot (runs.parquet, failure_snapshot)"
        elif state.rested[0]:
            text = (
                f"particle {i} (r = {rp[i]:.4g} mm) moved more than {S.MAX_MOVE:g} x its radius in "
                f"{at} {floor}, after {passes} rearrangement pass{'es' if passes != 1 else ''} with "
                f"the piston held had brought the packing to rest: the jump comes with the "
                f"piston's increment"
            )
            hint = "lower compaction.min_substep_ratio"
        elif state.relaxing[0]:
            text = (
                f"particle {i} (r = {rp[i]:.4g} mm) moved more than {S.MAX_MOVE:g} x its radius in "
                f"rearrangement pass {passes + 1} of {at}, with the piston held and its tether to "
                f"the start tightened {S.MAX_TIGHTEN} times"
            )
            hint = "its path is in the failure snapshot (runs.parquet, failure_snapshot)"
    elif code == S.COINCIDENT:
        i, j = int(failure.particle[0]), int(failure.other[0])
        return (
            f"particles {i} and {j} share one centre at {at} (x = {pos[i, 0]:.6g} mm, "
            f"y = {pos[i, 1]:.6g} mm): their cores passed through each other, the bar between "
            f"them has no direction"
        )
    elif code == S.UNSETTLED:
        text = (
            f"the wall verifications did not settle at {at} {floor}: a particle still crossed a "
            f"wall after {c.max_verification_loops} re-solves"
        )
        hint = "raise compaction.max_verification_loops"
    else:  # pragma: no cover - a bug
        raise RuntimeError(f"run_steps returned an unknown code {code}")
    return f"{text}; {hint}" if advice else text


def _overload_message(cfg: Config, failure: R.Failure, state: R.State, walls: R.Walls, levels,
                      loading: R.Loading, where) -> str:  # fmt: skip
    """Why a load-controlled run stopped with OVERLOADED: a core overlap or a piston travel past
    what the packing can carry."""
    lvl = min(int(loading.level[0]), len(levels) - 1)
    at = where(int(failure.step[0]), float(failure.t[0]))
    if float(walls.offset[R.PISTON]) > loading.offset_limit:
        return (
            f"the load of {levels[lvl]:.4g} N drove the piston past compaction.displacement_mm = "
            f"{cfg.compaction.displacement_mm:g} mm at {at}: more than the packing can carry "
            f"within that travel; raise compaction.displacement_mm or lower loading.loads_N / loads_kg"
        )
    return (
        f"the load of {levels[lvl]:.4g} N is more than the cores can bear: a core overlap reached "
        f"{float(state.max_overlap[0]):.4g} mm at {at}, past {OVERLOAD_SHARE:g} x the smallest core "
        f"radius ({loading.overlap_limit:.4g} mm), where the core contact law (Eq. 9-10) no longer "
        f"holds; lower loading.loads_N / loads_kg"
    )


def _core_chain_spans(failure: R.Failure, bars: R.Bars, contacts: R.Contacts, rc) -> bool:
    """Do the core contacts of the failing step join a particle on the piston to one on the floor?

    Core contacts (Fig. 8: ``d <= Ric_i + Ric_j`` at the last iterate of the step) joined into
    clusters (union-find); the piston and the floor hold the particles whose vertical degree of
    freedom they support.
    """
    nb = int(failure.nbars[0])
    n = len(rc)
    parent = np.arange(n)

    def root(k: int) -> int:
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for e in range(nb):
        i, j = int(bars.i[e]), int(bars.j[e])
        if bars.length[e] <= rc[i] + rc[j]:
            parent[root(i)] = root(j)
    top = {root(i) for i in np.flatnonzero(contacts.support[:, 1] == R.PISTON)}
    bottom = {root(i) for i in np.flatnonzero(contacts.support[:, 1] == R.FLOOR)}
    return bool(top & bottom)


def _outside(pos, rp, width, h, scale) -> str:
    """A message naming the first particle outside the container, or ''."""
    x, y = pos[:, 0], pos[:, 1]
    tol = S.SUPPORT_RTOL * scale
    out = (x - rp < -tol) | (x + rp > width + tol) | (y - rp < -tol) | (y + rp > h + tol)
    if np.any(out):
        i = int(np.flatnonzero(out)[0])
        return (
            f"particle {i} left the container (x = {x[i]:.6g} mm, y = {y[i]:.6g} mm, "
            f"r = {rp[i]:.4g} mm; box {width:g} x {h:.6g} mm)"
        )
    return ""


def _steps_frame(cfg: Config, packing: Packing, rec, dt, h0, width) -> pd.DataFrame:
    """The steps.parquet columns from the record buffer (Eq. 14-16, Fig. 12-13)."""
    m = cfg.materials
    depth = cfg.scene.depth_mm
    rc = packing.r_core_mm
    rp = packing.r_mm
    a_core = float(np.sum(np.pi * rc**2))
    a_binder = float(np.sum(np.pi * (rp**2 - rc**2)))
    step = rec[:, S.R_STEP].astype(np.int64)
    n_walls = len(R.BOX_WALL_NAMES)
    reaction = {name: rec[:, S.R_WALLS + w] for w, name in enumerate(R.BOX_WALL_NAMES)}
    # the walls' tangential forces on the packing: vertical (+ up) on the sides, horizontal (+ x)
    # on the floor and the piston
    shear = {name: rec[:, S.R_WALLS + 2 * n_walls + w] for w, name in enumerate(R.BOX_WALL_NAMES)}
    h = -rec[:, S.R_WALLS + n_walls + R.PISTON]  # the piston's plane is -y = offset
    nb = rec[:, S.R_NBARS].astype(np.int64)
    n_none = rec[:, S.R_NNONE].astype(np.int64)
    n_binder = rec[:, S.R_NBINDER].astype(np.int64)
    n_core = rec[:, S.R_NCORE].astype(np.int64)
    safe = np.maximum(nb, 1)
    compactness = (a_core + a_binder) / (width * h)  # Eq. 15
    density = (a_core * m.core_density_kg_m3 + a_binder * m.binder_density_kg_m3) / (width * h)
    base, left, right, top = (reaction[k] for k in ("floor", "left", "right", "piston"))
    pv = top / (width * depth)
    ph = 0.5 * (left + right) / (h * depth)
    with np.errstate(divide="ignore", invalid="ignore"):
        k0 = np.where(pv > 0, ph / np.where(pv > 0, pv, 1.0), 0.0)
    frac_none = np.where(nb > 0, n_none / safe, 1.0)
    frame = pd.DataFrame(
        {
            "step": step,
            "time_s": rec[:, S.R_T] * dt,  # ticks of dt
            "displacement_mm": h0 - h,
            "compaction_degree": (h0 - h) / h0,  # Eq. 14: dh / h0 = 1 - rho0 / rho
            "compactness": compactness,
            "density_kg_m3": density,  # Eq. 16
            "porosity": 1.0 - compactness,
            "n_bars": nb,
            "n_core": n_core,
            "n_binder": n_binder,
            "n_none": n_none,
            "frac_core": n_core / safe,
            "frac_binder": n_binder / safe,
            "frac_none": frac_none,
            "base_reaction_N": base,
            "left_wall_reaction_N": left,
            "right_wall_reaction_N": right,
            "top_reaction_N": top,
            "left_wall_shear_N": shear["left"],
            "right_wall_shear_N": shear["right"],
            "base_shear_N": shear["floor"],
            "piston_shear_N": shear["piston"],
            "vertical_pressure_MPa": pv,
            "horizontal_pressure_MPa": ph,
            "base_pressure_MPa": base / (width * depth),
            "k0": k0,
            "newton_iterations": rec[:, S.R_NEWTON].astype(np.int64),
            "residual": rec[:, S.R_RES],
            "retriangulations": rec[:, S.R_RETRI].astype(np.int64),
            "n_tension": rec[:, S.R_TENSION].astype(np.int64),
            # Coulomb walls: how far a sticking contact was past mu N since the last row (docs/model.md)
            "coulomb_excess_N": rec[:, S.R_EXCESS],
        }
    )
    if cfg.loading.mode == "load":  # the creep test's columns (Fig. 17a/b)
        events = np.array(LOAD_EVENTS, dtype=object)
        frame["piston_displacement_mm"] = h0 - h
        frame["piston_force_N"] = top
        frame["applied_force_N"] = rec[:, S.R_APPLIED]
        frame["load_level"] = rec[:, S.R_LEVEL].astype(np.int64) + 1
        frame["event"] = events[rec[:, S.R_EVENT].astype(np.int64)]
    return frame


def _particle_rows(pos, rc, rp, snapshot, degree) -> pd.DataFrame:
    n = len(pos)
    return pd.DataFrame(
        {
            "snapshot": snapshot,
            "compaction_degree": degree,
            "kind": "particle",
            "i": np.arange(n, dtype=np.int64),
            "j": np.full(n, -1, np.int64),
            "x_mm": pos[:, 0].copy(),
            "y_mm": pos[:, 1].copy(),
            "r_core_mm": rc,
            "r_mm": rp,
            "length_mm": np.nan,
            "bar_type": "",
            "force_N": np.nan,
            "tension": False,
        }
    )


def _bar_rows(bi, bj, length, rc, rp, law_types, force, snapshot, degree) -> pd.DataFrame:
    """Bar rows: ``bar_type`` by length (Fig. 8), ``tension`` where the contact acts virtual."""
    names = np.array(BAR_TYPES, dtype=object)
    rcs = rc[bi] + rc[bj]
    rps = rp[bi] + rp[bj]
    types = geometric_types(length, rcs, rps, np.empty(len(length), np.int64))
    return pd.DataFrame(
        {
            "snapshot": snapshot,
            "compaction_degree": degree,
            "kind": "bar",
            "i": bi,
            "j": bj,
            "x_mm": np.nan,
            "y_mm": np.nan,
            "r_core_mm": np.nan,
            "r_mm": np.nan,
            "length_mm": length,
            "bar_type": names[types],
            "force_N": force,
            "tension": (types > 0) & (law_types == 0),
        }
    )


def _snapshot(pos, rc, rp, bars: R.Bars, nb: int, snapshot: float, degree: float) -> pd.DataFrame:
    rows = _bar_rows(
        bars.i[:nb].copy(), bars.j[:nb].copy(), bars.length[:nb].copy(), rc, rp,
        bars.law[:nb].copy(), bars.force[:nb].copy(), snapshot, degree,
    )  # fmt: skip
    return pd.concat([_particle_rows(pos, rc, rp, snapshot, degree), rows], ignore_index=True)


def _initial_snapshot(cfg: Config, pos, rc, rp, tri: Triangulation, snapshot: float):
    """The lattice before the first step (Fig. 4d): Delaunay bars below the cut-off, typed."""
    m = cfg.materials
    bi, bj = tri.edge_i, tri.edge_j
    x, y = pos[:, 0], pos[:, 1]
    d = np.hypot(x[bj] - x[bi], y[bj] - y[bi])
    keep = d < cfg.compaction.bar_cutoff * (rp[bi] + rp[bj])
    bi, bj, d = bi[keep], bj[keep], d[keep]
    forces = np.zeros(len(d))
    types = np.zeros(len(d), np.int64)
    _, dt = step_schedule(cfg)[1:]
    for e in range(len(d)):
        N, _, t = bar_force(
            d[e], d[e], rc[bi[e]], rc[bj[e]], rp[bi[e]], rp[bj[e]],
            m.core_stiffness_MPa_per_mm, m.binder_E_MPa, m.binder_viscosity_MPa_s, dt,
            m.virtual_stiffness_N_per_mm,
        )  # fmt: skip
        forces[e] = N
        types[e] = t
    bars = _bar_rows(bi, bj, d, rc, rp, types, forces, snapshot, 0.0)
    return pd.concat([_particle_rows(pos, rc, rp, snapshot, 0.0), bars], ignore_index=True)
