"""Stage 2 (ensemble/compaction.py and the kernels it drives) on small analytic scenes.

Every scene here is built by hand (no stage 1), small enough that the whole file runs in seconds
once the kernels are compiled.
"""

from __future__ import annotations

import inspect

import numpy as np
import pandas as pd
import pytest

from ensemble.compaction import compact, step_schedule
from ensemble.config import Config, apply_overrides
from ensemble.errors import SimulationError
from ensemble.lattice import triangulate
from ensemble.particles import Packing
from kernels.assembly import assemble_lattice, constrain, materials_record, particles_record
from kernels.solve import PIVOT_RTOL, band_cholesky, band_solve, band_to_dense
from tests import naive

BASE = {
    "scene.width_mm": 10.0,
    "scene.height_mm": 10.0,
    "scene.depth_mm": 10.0,
    "grading.diameters_mm": [2.0],
    "grading.fractions": [1.0],
    "binder.thickness_ratio": 0.25,
    "materials.binder_E_MPa": 0.08,
    "materials.binder_viscosity_MPa_s": 0.0,
    "materials.core_stiffness_MPa_per_mm": 65.0,
    "materials.virtual_stiffness_N_per_mm": 2e-3,
    "compaction.displacement_mm": 0.2,
    "compaction.velocity_mm_s": 10.0,
    "compaction.dt_s": 1e-3,
    "output.record_every": 0.001,
}


def make_cfg(**over) -> Config:
    o = dict(BASE)
    o.update({k.replace("__", "."): v for k, v in over.items()})
    return apply_overrides(Config(), o)


def column(n: int, r: float, rc: float, gap: float, width: float) -> Packing:
    """``n`` equal disks stacked on the floor in the middle of the box, ``gap`` between rims."""
    y = r + np.arange(n) * (2 * r + gap)
    x = np.full(n, width / 2)
    return Packing(x, y, np.full(n, rc), np.full(n, r), width, y[-1] + r)




def assemble_dense(x, y, rc, rp, ux, uy, cfg, dt=1e-3, bar_w=None):
    tri = triangulate(x, y)
    m = cfg.materials
    ab, g, bars = assemble_lattice(
        np.column_stack([x, y]), np.column_stack([ux, uy]), tri.edge_i, tri.edge_j, tri.perm,
        tri.hb, particles_record(rc, rp),
        materials_record(m.core_stiffness_MPa_per_mm, m.binder_E_MPa, m.binder_viscosity_MPa_s,
                         m.virtual_stiffness_N_per_mm),
        dt, bar_w=bar_w,
    )  # fmt: skip
    ne = len(tri.edge_i)
    return tri, ab, g, bars.force[:ne], bars.law[:ne], bars.length[:ne]


def random_cluster(seed: int, n: int = 12):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 8, n)
    y = rng.uniform(0, 8, n)
    rp = rng.uniform(1.2, 1.6, n)
    return x, y, 0.8 * rp, rp


def test_warm_angles_leave_forces_and_stiffness_unchanged():
    """The per-bar warm start of the binder angle solve (Fig. 10) changes its cost, not its root."""
    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-3)
    x, y, rc, rp = random_cluster(4)
    n = len(x)
    ux = np.random.default_rng(0).normal(0.0, 0.01, n)
    uy = np.random.default_rng(1).normal(0.0, 0.01, n)
    cold = assemble_dense(x, y, rc, rp, ux, uy, cfg)
    assert np.sum(cold[4] == 1) >= 5, "the cluster should hold binder contacts"
    ne = len(cold[0].edge_i)
    for guess in (np.full(ne, 0.3), np.full(ne, 1e9), np.random.default_rng(2).uniform(0, 3, ne)):
        state = np.zeros((ne, 3))
        state[:, 1] = guess  # the angle; distance and slope 0: the guess is the start
        warm = assemble_dense(x, y, rc, rp, ux, uy, cfg, bar_w=state)
        # the angle is solved to ~1e-12 relative from any start (kernels.contact): forces and
        # stiffness agree to round-off of that order
        np.testing.assert_allclose(warm[2], cold[2], rtol=0, atol=1e-10 * np.abs(cold[2]).max())
        np.testing.assert_allclose(warm[1], cold[1], rtol=0, atol=1e-10 * np.abs(cold[1]).max())
        np.testing.assert_array_equal(warm[4], cold[4])


def test_stiffness_symmetric_with_rigid_modes_in_null_space():
    """Before supports, translations and the infinitesimal rotation cost nothing (Eq. 5-7)."""
    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-3)
    x, y, rc, rp = random_cluster(1)
    n = len(x)
    tri, ab, _, _, bt, _ = assemble_dense(x, y, rc, rp, np.zeros(n), np.zeros(n), cfg)
    assert np.any(bt > 0), "the cluster should hold real contacts"
    K = band_to_dense(ab, tri.hb)
    # K is stored as one triangle and mirrored, so symmetry holds by construction; what matters is
    # that the band ordering maps back to a positive semi-definite matrix with the right null space
    inv = np.empty(n, np.int64)
    inv[tri.perm] = np.arange(n)
    modes = []
    for vx, vy in ((np.ones(n), np.zeros(n)), (np.zeros(n), np.ones(n)), (-(y - 4), x - 4)):
        v = np.zeros(2 * n)
        v[2 * tri.perm] = vx
        v[2 * tri.perm + 1] = vy
        modes.append(v)
    scale = np.abs(K).max()
    for v in modes:
        # round-off of sums of O(scale) terms: 1e-12 relative
        assert np.linalg.norm(K @ v) <= 1e-12 * scale * np.linalg.norm(v)
    eig = np.linalg.eigvalsh(K)
    assert eig.min() >= -1e-12 * scale


def test_newton_correction_against_dense_solve():
    """One Newton correction through the band solver equals numpy.linalg.solve on the dense K."""
    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-3)
    x, y, rc, rp = random_cluster(2)
    n = len(x)
    ux = np.zeros(n)
    uy = np.zeros(n)
    tri, ab, g, *_ = assemble_dense(x, y, rc, rp, ux, uy, cfg)
    fixed = np.zeros(2 * n, np.bool_)
    fixed[2 * tri.perm[:3]] = True  # three x and one y support: no rigid modes left
    fixed[2 * tri.perm[0] + 1] = True
    fixed[2 * tri.perm[5] + 1] = True
    K = band_to_dense(ab, tri.hb)
    free = ~fixed
    expect = np.linalg.solve(K[np.ix_(free, free)], g[free])
    constrain(ab, tri.hb, g, fixed)
    first = np.zeros(2 * n, np.int64)
    assert band_cholesky(ab, 2 * n, tri.hb, PIVOT_RTOL, first) == -1
    du = g.copy()
    band_solve(ab, 2 * n, tri.hb, du, first)
    # both are direct solves of the same SPD system: agreement to round-off times its condition
    cond = np.linalg.cond(K[np.ix_(free, free)])
    np.testing.assert_allclose(du[free], expect, rtol=0, atol=1e-14 * cond * np.abs(expect).max())
    assert np.all(du[fixed] == 0.0)


def test_bar_in_tension_turns_virtual():
    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-2)
    x = np.array([0.0, 2.3, 1.15])  # pair 0-1 overlaps in binder (Rp = 1.25 each)
    y = np.array([0.0, 0.0, 3.0])
    rp = np.full(3, 1.25)
    rc = np.full(3, 1.0)
    _, _, _, bn, bt, bd = assemble_dense(x, y, rc, rp, np.zeros(3), np.zeros(3), cfg)
    tri = triangulate(x, y)
    e = [k for k in range(len(tri.edge_i)) if {tri.edge_i[k], tri.edge_j[k]} == {0, 1}][0]
    assert bt[e] == 1
    # pull 0 and 1 apart within the step: the dashpot would pull, so the bar is virtual
    ux = np.array([-0.01, 0.01, 0.0])
    _, _, _, bn, bt, bd = assemble_dense(x, y, rc, rp, ux, np.zeros(3), cfg)
    assert bt[e] == 0
    kv = cfg.materials.virtual_stiffness_N_per_mm
    assert bn[e] == pytest.approx(kv * (2.3 - bd[e]), rel=1e-12)


def test_two_particles_pressed_force_matches_law():
    """A pair on the floor under the piston: the piston force is the bar law at the final gap.

    The law is evaluated independently by tests/naive.py (lens and cusp areas by quadrature).
    """
    p = column(2, 1.25, 1.0, 0.0, 2.5)  # the box is one particle wide: both touch both walls
    cfg = make_cfg(materials__binder_viscosity_MPa_s=2e-3)
    cfg = apply_overrides(
        cfg, {"scene.width_mm": 2.5, "scene.height_mm": p.height_mm, "compaction.displacement_mm": 0.3}
    )
    res = compact(cfg, p)
    last = res.steps.iloc[-1]
    d = p.height_mm - 0.3 - 2 * 1.25  # both centres pinned: floor and piston
    m = cfg.materials
    _, dz, dt = step_schedule(cfg)
    expect, kind = naive.naive_bar_force(
        d, d + dz, 1.0, 1.0, 1.25, 1.25, m.core_stiffness_MPa_per_mm, m.binder_E_MPa,
        m.binder_viscosity_MPa_s, dt, m.virtual_stiffness_N_per_mm,
    )  # fmt: skip
    assert kind == 1
    # naive areas by quadrature agree to ~1e-9; the piston force is a reaction of a converged
    # step (relative residual < 1e-4), so 1e-4 is the honest bound
    assert last["top_reaction_N"] == pytest.approx(expect, rel=1e-4)
    assert last["base_reaction_N"] == pytest.approx(last["top_reaction_N"], rel=1e-3)
    assert last["n_binder"] == 1


def test_vertical_column_compresses_uniformly():
    """Equal disks in a column: every bar carries the piston force, all gaps close alike."""
    p = column(5, 1.25, 1.0, 0.0, 2.5)
    over = {
        "scene.width_mm": 2.5,
        "scene.height_mm": p.height_mm,
        "compaction.displacement_mm": 0.4,
        "output.snapshots_at": [0.4 / p.height_mm],
    }
    cfg = apply_overrides(make_cfg(), over)
    res = compact(cfg, p)
    snap = res.snapshots
    bars = snap[(snap.kind == "bar") & (snap.bar_type != "none")]
    assert len(bars) == 4
    # all four contacts close by the same amount (the column is symmetric in its bars); the
    # tolerance is the Newton displacement criterion 1e-4 times the step, far below this
    np.testing.assert_allclose(bars.length_mm, bars.length_mm.mean(), rtol=1e-6)
    last = res.steps.iloc[-1]
    assert last.top_reaction_N == pytest.approx(last.base_reaction_N, rel=1e-3)
    np.testing.assert_allclose(bars.force_N, last.top_reaction_N, rtol=1e-3)


def test_regular_lattice_compacts_without_singular_matrix():
    """Monodisperse square lattice touching the walls: co-circular centres everywhere."""
    r = 1.0
    gx, gy = np.meshgrid(np.arange(5) * 2 * r + r, np.arange(5) * 2 * r + r)
    p = Packing(gx.ravel(), gy.ravel(), np.full(25, 0.8), np.full(25, r), 10.0, 10.0)
    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-3)
    cfg = apply_overrides(cfg, {"compaction.displacement_mm": 0.5})
    res = compact(cfg, p)
    s = res.steps
    assert res.summary["retriangulations"] == 0
    assert np.isfinite(s.select_dtypes("number").to_numpy()).all()
    assert (s.residual <= cfg.compaction.tolerance).all()
    assert s.top_reaction_N.iloc[-1] > 0
    assert s.top_reaction_N.iloc[-1] == pytest.approx(s.base_reaction_N.iloc[-1], rel=1e-3)
    assert s.left_wall_reaction_N.iloc[-1] == pytest.approx(s.right_wall_reaction_N.iloc[-1], rel=1e-3)


def test_particle_pushed_into_wall_gets_support():
    """A wedge pushes its two neighbours sideways; the right one meets the wall and is held."""
    r = 1.0
    width = 4.0 + 2e-3  # right particle sits 2e-3 mm from the right wall
    x = np.array([1.0, 3.0, 2.0])
    y = np.array([1.0, 1.0, 1.0 + np.sqrt(3.0) * 0.999])  # slightly overlapping wedge
    p = Packing(x, y, np.full(3, 0.8), np.full(3, r), width, y[2] + r)
    over = {
        "scene.width_mm": width,
        "scene.height_mm": p.height_mm,
        "compaction.displacement_mm": 0.1,
        "output.snapshots_at": [0.1 / p.height_mm],
    }
    res = compact(cfg := apply_overrides(make_cfg(), over), p, progress=False)
    s = res.steps
    parts = res.snapshots[res.snapshots.kind == "particle"].set_index("i")
    # the right particle ends on the wall, not through it (crossing tolerance 1e-9 x size)
    assert parts.x_mm[1] + r == pytest.approx(width, abs=1e-9)
    # and the wall carries far more than its virtual bar could (kv times the 2e-3 mm gap)
    assert s.right_wall_reaction_N.iloc[-1] > 100 * cfg.materials.virtual_stiffness_N_per_mm * 2e-3
    assert s.left_wall_reaction_N.iloc[-1] == pytest.approx(s.right_wall_reaction_N.iloc[-1], rel=1e-3)


def test_lonely_particle_is_a_clear_mechanism_error():
    p = Packing(np.array([5.0]), np.array([1.25]), np.array([1.0]), np.array([1.25]), 10.0, 2.5)
    cfg = apply_overrides(make_cfg(), {"scene.height_mm": 2.5, "compaction.displacement_mm": 0.1})
    # one particle touching floor and piston but neither wall: free to slide sideways... unless the
    # virtual wall bars hold it; it is far from both walls, so it is a mechanism
    with pytest.raises(SimulationError, match="mechanism.*step 1"):
        compact(cfg, p)


def test_final_degree_on_target_and_fractions_sum_to_one():
    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-3)
    r = 1.0
    gx, gy = np.meshgrid(np.arange(5) * 2.05 * r + r, np.arange(4) * 1.9 * r + r)
    p = Packing(gx.ravel(), gy.ravel(), np.full(20, 0.8), np.full(20, r), 10.3, gy.max() + r)
    cfg = apply_overrides(cfg, {"scene.width_mm": 10.3, "scene.height_mm": p.height_mm, "compaction.displacement_mm": 0.3})
    res = compact(cfg, p)
    s = res.steps
    assert res.summary["final_compaction_degree"] == pytest.approx(0.3 / p.height_mm, rel=1e-12)
    np.testing.assert_allclose(s.frac_core + s.frac_binder + s.frac_none, 1.0, atol=1e-12)
    assert (s.n_core + s.n_binder + s.n_none == s.n_bars).all()
    assert s.compactness.is_monotonic_increasing


def test_predictor_candidates_are_exact_on_their_own_sequences():
    """Each predictor candidate (kernels.stepper._predict) reproduces the sequence it is made for."""
    from kernels.stepper import N_PRED_HISTORY, N_PRED_KINDS, _pred_weights, _predict

    n = 3
    base = np.array([1.0, -2.0, 0.5])
    step = np.array([0.1, 0.3, -0.2])
    # history rows: u_n, u_(n-1), u_(n-2), u_(n-3) of a sequence u_k, next is u_(n+1)
    linear = np.array([base + step * (N_PRED_HISTORY - 1 - r) for r in range(N_PRED_HISTORY)])
    nxt = base + step * N_PRED_HISTORY
    alternating = np.array([base + step * (-1.0) ** r for r in range(N_PRED_HISTORY)])
    alt_next = base - step  # the state two steps back
    drifting = np.array([alternating[r] + 0.01 * (N_PRED_HISTORY - 1 - r) for r in range(N_PRED_HISTORY)])
    wts = np.zeros((N_PRED_KINDS, 2))
    _pred_weights(np.ones(N_PRED_HISTORY), 1.0, wts)  # equal steps
    # equal steps give the weights 1 and 2, -1 exactly: the predictions of fixed steps are exact
    np.testing.assert_array_equal(wts, [[1.0, 0.0], [2.0, 1.0], [1.0, 0.0], [2.0, 1.0]])

    def h(rows):  # the kernel's history layout (H, n, D), the sequence on axis 1
        out = np.zeros((N_PRED_HISTORY, n, 2))
        out[:, :, 1] = rows
        return out

    for i in range(n):
        assert _predict(h(linear), wts, i, 1, 1) == pytest.approx(nxt[i], abs=1e-14)
        assert _predict(h(alternating), wts, i, 1, 2) == pytest.approx(alt_next[i], abs=1e-14)
        # period-2 with a linear drift: 2 u_(n-1) - u_(n-3) carries the drift over two steps
        assert _predict(h(drifting), wts, i, 1, 3) == pytest.approx(alt_next[i] + 0.01 * N_PRED_HISTORY, abs=1e-14)
        assert _predict(h(linear), wts, i, 1, 0) == linear[0, i]
        assert _predict(h(linear), wts, i, 0, 1) == 0.0


def test_predictor_scales_with_unequal_steps():
    """With steps of different sizes, candidate 0 is exact for a constant velocity and candidate 1
    for a velocity linear in time (the increment of a step is the velocity at its middle times its
    size)."""
    from kernels.stepper import N_PRED_HISTORY, N_PRED_KINDS, _pred_weights, _predict

    dts = np.array([0.5, 0.25, 1.0, 0.125])  # newest first [ticks]
    # end time of each history step, the oldest starting at 0
    ends = np.array([sum(dts[::-1][: N_PRED_HISTORY - r]) for r in range(N_PRED_HISTORY)])
    mids = ends - dts / 2
    dt = 0.75
    mid_next = ends[0] + dt / 2

    def v(t):
        return 0.3 - 0.8 * t

    wts = np.zeros((N_PRED_KINDS, 2))
    _pred_weights(dts, dt, wts)
    hist = np.zeros((N_PRED_HISTORY, 1, 2))
    hist[:, 0, 0] = 0.7 * dts  # constant velocity 0.7
    hist[:, 0, 1] = v(mids) * dts
    # round-off of a few operations on O(1) numbers
    assert _predict(hist, wts, 0, 0, 0) == pytest.approx(0.7 * dt, abs=1e-14)
    assert _predict(hist, wts, 0, 1, 1) == pytest.approx(v(mid_next) * dt, abs=1e-14)


def test_triangulation_keeps_its_predictor_history_only_while_recent():
    """A triangulation taken back soon predicts from its own steps; an old one from the current."""
    from ensemble.compaction import PRED_MEMORY, _Lattice

    x, y, _, _ = random_cluster(2)
    tri = triangulate(x, y)
    a, b = _Lattice(len(x), tri), _Lattice(len(x), tri)
    a.predictor.hist[:] = 1.0
    a.predictor.count[:] = 7
    a.predictor.kind[:] = 1
    a.predictor.dts[:] = 0.5
    b.predictor.hist[:] = 2.0
    b.last_step = 100
    b.take_history(a, 100 + PRED_MEMORY)  # recent: keeps its own
    assert np.all(b.predictor.hist == 2.0)
    b.take_history(a, 101 + PRED_MEMORY)  # too old: takes the current one's
    assert np.all(b.predictor.hist == 1.0) and b.predictor.count[0] == 7 and b.predictor.kind[0] == 1
    assert np.all(b.predictor.dts == 0.5)
    fresh = _Lattice(len(x), tri)
    fresh.take_history(a, 5)  # a new triangulation starts from the current history
    assert np.all(fresh.predictor.hist == 1.0)


def test_general_dimension_assembly_equals_the_planar_one():
    """The general D x D assembly (kernels.assembly._bars_nd) on a planar cluster embedded in 3D
    (z = 0, no z increments) gives the planar assembly's forces and x-y stiffness blocks; the z
    rows carry nothing. Both compute the same products in the same order: equal to round-off."""
    from kernels.assembly import assemble_lattice

    cfg = make_cfg(materials__binder_viscosity_MPa_s=1e-3)
    x, y, rc, rp = random_cluster(3)
    n = len(x)
    rng = np.random.default_rng(4)
    u2 = np.column_stack([rng.normal(0, 0.01, n), rng.normal(0, 0.01, n)])
    tri = triangulate(x, y)
    m = cfg.materials
    mat = materials_record(m.core_stiffness_MPa_per_mm, m.binder_E_MPa, m.binder_viscosity_MPa_s,
                           m.virtual_stiffness_N_per_mm)  # fmt: skip
    ab2, g2, b2 = assemble_lattice(np.column_stack([x, y]), u2, tri.edge_i, tri.edge_j, tri.perm,
                                   tri.hb, particles_record(rc, rp), mat, 1e-3)  # fmt: skip
    mhalf = (tri.hb - 1) // 2  # particles up to m apart in the band order
    hb3 = 3 * mhalf + 2
    part3 = particles_record(rc, rp, fext=np.zeros((n, 3)))
    ab3, g3, b3 = assemble_lattice(np.column_stack([x, y, np.zeros(n)]),
                                   np.column_stack([u2, np.zeros(n)]), tri.edge_i, tri.edge_j,
                                   tri.perm, hb3, part3, mat, 1e-3)  # fmt: skip
    ne = len(tri.edge_i)
    np.testing.assert_allclose(b3.force[:ne], b2.force[:ne], rtol=1e-14, atol=0)
    K2, K3 = band_to_dense(ab2, tri.hb), band_to_dense(ab3, hb3)
    xy = np.array([3 * k + a for k in range(n) for a in (0, 1)])
    z = np.arange(2, 3 * n, 3)
    np.testing.assert_allclose(K3[np.ix_(xy, xy)], K2, rtol=0, atol=1e-14 * np.abs(K2).max())
    np.testing.assert_allclose(g3[xy], g2, rtol=0, atol=1e-14 * np.abs(g2).max())
    assert np.all(K3[z] == 0.0) and np.all(g3[z] == 0.0)


def test_two_centres_on_one_spot_stop_with_both_named():
    """Two particles with one centre (cores passed through each other): the step stops at once,
    naming both, and the failing lattice it hands over tried no increment."""
    x = np.array([3.0, 3.0, 6.0, 4.5])
    y = np.array([1.25, 1.25, 1.25, 3.6])
    rp = np.full(4, 1.25)
    p = Packing(x, y, 0.8 * rp, rp, 10.0, 10.0)
    with pytest.raises(SimulationError, match="particles 0 and 1 share one centre") as err:
        compact(make_cfg(), p)
    snap = err.value.snapshot
    parts = snap[snap.kind == "particle"]
    assert len(parts) == 4 and (parts[["ux_mm", "uy_mm"]].to_numpy() == 0.0).all()


class _Stopped(Exception):
    pass


@pytest.mark.parametrize(
    "over, given",
    [
        ({}, set()),
        ({"walls.side": "friction", "walls.side_friction": 0.5}, {"friction"}),
        ({"walls.side": "friction", "walls.side_friction": 0.0}, set()),  # mu = 0 is smooth
        ({"walls.floor": "fixed"}, set()),  # a held wall needs no sliding contacts
        ({"compaction.sparse_min_dof": 0}, {"sparse"}),
        ({"loading.mode": "load", "loading.loads_N": [1.0], "loading.hold_s": 1.0}, {"loading"}),
        ({"compaction.adaptive": True}, {"step_tol"}),
    ],
)
def test_the_loop_gets_none_for_what_the_scene_does_without(monkeypatch, over, given):
    """compact() hands run_steps the sparse factor, the Coulomb walls' marker, the load control
    record and the adaptive steps' tolerance only for a scene that uses them, None otherwise: with None the loop is compiled
    without that code (kernels.records; docs/performance.md, Cold compile). A stand-in for
    run_steps records what it was given, so nothing here compiles the loop."""
    import kernels.stepper as S
    from kernels import records as R

    seen = {}
    params = inspect.signature(S.run_steps.py_func)

    def stand_in(*args):
        bound = params.bind(*args).arguments
        seen.update({k: bound[k] for k in ("sparse", "loading", "friction", "step_tol")})
        raise _Stopped

    monkeypatch.setattr(S, "run_steps", stand_in)
    r = 1.0
    gx, gy = np.meshgrid(np.arange(5) * 2 * r + r, np.arange(5) * 2 * r + r)
    p = Packing(gx.ravel(), gy.ravel(), np.full(25, 0.8), np.full(25, r), 10.0, 10.0)
    with pytest.raises(_Stopped):
        compact(cfg := apply_overrides(make_cfg(), over), p)
    assert {k for k, v in seen.items() if v is not None} == given
    assert seen["sparse"] is None or isinstance(seen["sparse"], R.Sparse)
    assert seen["loading"] is None or isinstance(seen["loading"], R.Loading)
    assert seen["friction"] is None or seen["friction"][R.LEFT] == 0.5
    assert seen["step_tol"] is None or seen["step_tol"] == cfg.compaction.step_tolerance


def test_the_compiled_entry_point_gives_the_dispatchers_steps(monkeypatch):
    """compact() calls run_steps' compiled entry point directly, without the dispatcher's typing of
    its 18 records, once a lattice of the same types has been run (ensemble.compaction.
    _call_run_steps): the same machine code, so the same steps bit for bit as through the
    dispatcher. A jittered grid is rebuilt often and stops for snapshots, so the entry is taken."""
    import ensemble.compaction as C
    import kernels.stepper as S

    rng = np.random.default_rng(3)
    gx, gy = np.meshgrid(np.arange(5) * 2.0 + 1.0, np.arange(5) * 2.0 + 1.0)
    x = gx.ravel() + rng.uniform(-0.05, 0.05, 25)
    y = gy.ravel() + rng.uniform(-0.05, 0.05, 25)
    p = Packing(x, y, np.full(25, 0.8), np.full(25, 1.0), 10.0, 10.0)
    cfg = apply_overrides(make_cfg(materials__binder_viscosity_MPa_s=1e-3),
                          {"compaction.displacement_mm": 1.0, "output.snapshots_at": [0.02, 0.05, 0.08]})
    entries = []
    real = C._call_run_steps

    def spy(lat, args, known):
        entries.append(lat.entry)
        return real(lat, args, known)

    monkeypatch.setattr(C, "_call_run_steps", spy)
    fast = compact(cfg, p)
    monkeypatch.setattr(C, "_call_run_steps", lambda lat, args, known: S.run_steps(*args))
    slow = compact(cfg, p)
    direct = [e for e in entries if e is not None and e is not S.run_steps]
    assert len(direct) >= 1, f"no call took the entry point ({len(entries)} calls)"
    drop = ["compaction_wall_s"]
    fs = {k: v for k, v in fast.summary.items() if k not in drop}
    ss = {k: v for k, v in slow.summary.items() if k not in drop}
    assert fs == ss
    pd.testing.assert_frame_equal(fast.steps, slow.steps, check_exact=True)
    pd.testing.assert_frame_equal(fast.snapshots, slow.snapshots, check_exact=True)
