"""Step control (docs/robustness.md): cut-back into sub-steps, bracing of under-braced particles,
and what a failed realization leaves behind."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.lattice import triangulate
from kernels.lattice import brace_bars, filter_bars

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "smoke.toml"
# a short smoke compaction: 20 steps of the smoke scene (the first 1.2 mm)
SHORT = ("compaction.displacement_mm=1.2",)


def simulate(out: Path, *sets: str):
    args = ["simulate", str(SMOKE), "--no-progress", "--out", str(out)]
    for s in (*SHORT, *sets):
        args += ["--set", s]
    res = CliRunner().invoke(main, args)
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    read = lambda name: pd.read_parquet(out / name) if (out / name).exists() else None  # noqa: E731
    return res, read("runs.parquet"), read("steps.parquet"), read("failures.parquet")


# --- bracing -------------------------------------------------------------------------------------
def _brace(pos, rp, cutoff, min_bracing):
    tri = triangulate(pos[:, 0], pos[:, 1])
    ne = len(tri.edge_i)
    keep = np.zeros(ne, np.int64)
    nb = filter_bars(pos, rp, tri.edge_i, tri.edge_j, cutoff, keep)
    n = len(pos)
    total = brace_bars(pos, tri.edge_i, tri.edge_j, keep, nb, min_bracing, np.empty((n, 3)),
                       np.empty(n, np.bool_), np.empty(ne, np.bool_))  # fmt: skip
    return tri, keep, nb, total


def _naive_poor(pos, bars, n, min_bracing):
    """Particles whose bars' directions leave lambda_min(sum n n^T) below min_bracing x count."""
    poor = set()
    for p in range(n):
        dirs = [pos[j] - pos[i] for i, j in bars if p in (i, j)]
        m = sum((np.outer(d, d) / (d @ d) for d in dirs), np.zeros((2, 2)))
        if not dirs or np.linalg.eigvalsh(m)[0] < min_bracing * len(dirs):
            poor.add(p)
    return poor


def test_a_particle_on_two_collinear_bars_keeps_its_delaunay_edges():
    """Particle 0 between two close neighbours on a line, the others far: the cut-off leaves it two
    collinear bars (no stiffness across the line); bracing gives it back every Delaunay edge, and
    the bars added are exactly the Delaunay edges of the under-braced particles (numpy twin)."""
    pos = np.array([[5.0, 5.0], [3.0, 5.01], [7.0, 4.99], [5.0, 9.0], [5.0, 1.0], [1.0, 1.0],
                    [9.0, 9.0]])  # fmt: skip
    rp = np.full(len(pos), 1.0)
    tri, keep, nb, total = _brace(pos, rp, 1.5, 0.01)
    edges = [(int(tri.edge_i[e]), int(tri.edge_j[e])) for e in range(len(tri.edge_i))]
    kept = [edges[e] for e in keep[:nb]]
    assert {(0, 1), (0, 2)} <= set(kept) and sum(0 in k for k in kept) == 2
    poor = _naive_poor(pos, kept, len(pos), 0.01)
    assert 0 in poor
    expect = [e for e in range(len(edges)) if e not in set(keep[:nb]) and set(edges[e]) & poor]
    # in edge order after the cut-off's bars: a deterministic lattice
    assert list(keep[nb:total]) == expect
    assert {k for k in edges if 0 in k} <= {edges[e] for e in keep[:total]}


def test_a_well_braced_lattice_is_left_alone():
    """A triangular lattice of touching disks: every particle is braced; nothing is added."""
    g = np.array([[i + 0.5 * (j % 2), j * np.sqrt(3) / 2] for j in range(5) for i in range(5)]) * 2.0
    rp = np.full(len(g), 1.0)
    _, _, nb, total = _brace(g, rp, 1.5, 0.01)
    assert total == nb


# --- cut-back ------------------------------------------------------------------------------------
def test_cut_back_completes_what_a_full_step_cannot(tmp_path):
    """The smoke scene in ten steps of 0.6 mm (dt 0.02 s, the coarsest that the piston step allows):
    without cut-back (min_substep_ratio = 1) a particle moves more than half its radius in one
    step and the realization fails; with it that step is retried in halves and the compaction
    ends. The records stay on the grid of output.record_every and sub-steps count as steps."""
    coarse = ("compaction.displacement_mm=6.0", "compaction.dt_s=0.02")
    res, runs, _, _ = simulate(tmp_path / "none", *coarse, "compaction.min_substep_ratio=1")
    assert res.exit_code == 1 and runs.status.iloc[0] == "failed"
    assert "moved more than 0.5 x its radius" in runs.error.iloc[0]
    # the particle rides on the piston (its jump is the piston's increment, no rearrangement pass
    # helps): the advice is the one that works, a cut-back
    assert "lower compaction.min_substep_ratio" in runs.error.iloc[0]
    res, runs, steps, _ = simulate(tmp_path / "cut", *coarse)
    assert res.exit_code == 0, res.output
    r = runs.iloc[0]
    # the sub-steps count as steps: more steps than the ten of the schedule
    assert r.cutbacks > 0 and r.substeps > 0 and r.steps > 10
    assert r.min_dt_s < r.dt_s and r.max_dt_s == pytest.approx(r.dt_s, rel=1e-12)
    # ten records at 3, 6, ..., 30 %: record_every = 0.01 rounded to whole steps of 3 %; the
    # degrees are those of whole steps (1e-12: the round-off of dz k / h0)
    np.testing.assert_allclose(steps.compaction_degree, 0.03 * np.arange(1, 11), rtol=1e-12)
    np.testing.assert_allclose(steps.time_s, 0.02 * np.arange(1, 11), rtol=1e-12)
    # the kernel's step counter counts the sub-steps too: more steps than the ten of the schedule
    assert np.all(np.diff(steps.step) >= 1) and steps.step.iloc[-1] == r.steps
    assert (steps.residual <= 1e-4).all()  # compaction.tolerance of the smoke scene


@pytest.mark.parametrize(
    "key, value",
    [("compaction.min_substep_ratio", "0"), ("compaction.min_substep_ratio", "-0.5"),
     ("compaction.min_substep_ratio", "2"), ("compaction.min_bracing", "-0.1"),
     ("compaction.min_bracing", "0.5"), ("compaction.step_tolerance", "0"),
     ("compaction.step_tolerance", "1.5"), ("compaction.dt_max_s", "-0.001"),
     ("compaction.dt_max_s", "0.0001"), ("compaction.dt_max_s", "1.0"), ("compaction.adaptive", "1")],
)  # fmt: skip
def test_bad_step_control_values_exit_2(tmp_path, key, value):
    # the adaptive keys are checked against each other with the adaptive steps on: dt_max_s below
    # dt_s (2e-3 in the smoke scene), or a largest piston step past half the smallest radius
    adaptive_key = key in ("compaction.step_tolerance", "compaction.dt_max_s")
    on = ["--set", "compaction.adaptive=true"] if adaptive_key else []
    res = CliRunner().invoke(main, ["check", str(SMOKE), *on, "--set", f"{key}={value}"])
    assert res.exit_code == 2
    assert key in res.output and value in res.output


# --- failure artefacts ---------------------------------------------------------------------------
def test_a_failed_realization_keeps_its_steps_and_the_failing_lattice(tmp_path):
    """One Newton iteration a step and no cut-back: the first loaded step fails. Its steps up to
    the failure are kept, failures.parquet holds the particles (with the increments the step tried)
    and bars of the failing step, and runs.parquet points at it."""
    res, runs, steps, failures = simulate(
        tmp_path, "compaction.max_newton_iterations=1", "compaction.min_substep_ratio=1",
    )  # fmt: skip
    assert res.exit_code == 1
    r = runs.iloc[0]
    assert r.status == "failed" and r.failure_snapshot == "failures.parquet"
    parts = failures[failures.kind == "particle"]
    assert len(parts) == r.n_particles and np.isfinite(parts[["ux_mm", "uy_mm"]].to_numpy()).all()
    assert (failures.kind == "bar").sum() > 0
    assert (failures.compaction_degree == r.failure_degree).all()
    # the steps recorded before the failing one (none after it)
    if steps is not None:
        assert steps.compaction_degree.max() < r.failure_degree
    # the counters of what it did up to there, as for a finished run (one Newton iteration a
    # step, no cut-back with min_substep_ratio = 1); the final degree is not one it reached
    assert r.cutbacks == 0 and r.rejected_steps == 0
    assert r.newton_iterations >= r.steps and r.compaction_wall_s > 0
    assert pd.isna(r.final_compaction_degree)
    # ensemble plot draws it: the lattice with the tried increments as arrows
    from ensemble.plots import load_tables
    from ensemble.plots.failure import failure_figure

    fig = failure_figure(load_tables(tmp_path))
    ax = fig.axes[0]
    arrows = [c for c in ax.collections if c.get_gid() == "increments"]
    assert len(arrows) == 1 and len(arrows[0].get_offsets()) == r.n_particles
    assert "failed" in fig._suptitle.get_text()


# --- jammed --------------------------------------------------------------------------------------
def test_bare_cores_end_jammed_and_are_counted_up_to_there(tmp_path):
    """Bare rigid cores (thickness 0) of the smoke ensemble at seed 4 and dt 1e-3: in realization 1
    a chain of cores spans the sample, and neither sub-steps nor rearrangement passes go on (the
    other three get through; jams are rare with the passes and the trust region of a Newton
    correction: 1 of 24 such realizations tried, seeds 2-4 at dt 5e-4 and 1e-3). It ends jammed
    (not failed) with its steps and the lattice of the
    last step tried, the command succeeds, and the summary counts it up to its last record (n
    falls from 4 to 3 past it)."""
    out = tmp_path / "ens"
    res = CliRunner().invoke(main, ["run", str(SMOKE), "--out", str(out), "--jobs", "1",
                                    "--seed", "4", "--set", "binder.thickness_ratio=0.0",
                                    "--set", "compaction.dt_s=1e-3"])  # fmt: skip
    assert res.exit_code == 0, res.output  # jammed is a result: the command succeeds
    runs = pd.read_parquet(out / "runs.parquet")
    summary = pd.read_parquet(out / "summary.parquet")
    steps = pd.read_parquet(out / "steps.parquet")
    failures = pd.read_parquet(out / "failures.parquet")
    jammed = runs[runs.status == "jammed"]
    ok = runs[runs.status == "ok"]
    assert len(jammed) >= 1 and len(jammed) + len(ok) == len(runs)
    j = jammed.iloc[0]
    assert "chain of bare cores" in j.error and 0.0 < j.final_compaction_degree < 0.3
    assert j.failure_snapshot == "failures.parquet"
    assert (failures[failures.realization == j.realization].kind == "particle").sum() == j.n_particles
    # n at a degree is the number of realizations that recorded it (a jammed one up to its last
    # record before the jam; 1e-9: the grid's slack on degrees reached to round-off)
    last = steps.groupby("realization").compaction_degree.max()
    assert (last[jammed.realization] <= jammed.set_index("realization").final_compaction_degree).all()
    assert summary.n.iloc[0] == len(runs) and summary.n.iloc[-1] == len(ok)
    for degree, n in zip(summary.compaction_degree, summary.n, strict=True):
        assert n == (last >= degree - 1e-9).sum()


def test_a_binder_scene_that_cannot_go_on_fails_not_jams(tmp_path):
    """The same stop with binder (no cut-back, ten coarse steps): failed, not jammed."""
    res, runs, _, _ = simulate(tmp_path, "compaction.displacement_mm=6.0", "compaction.dt_s=0.02",
                               "compaction.min_substep_ratio=1")  # fmt: skip
    assert res.exit_code == 1 and runs.status.iloc[0] == "failed"


def test_two_centres_almost_on_one_spot_get_the_clamped_contact():
    """Equal disks at d = 5.6e-17 (a Newton iterate of a pervious-pc025 run drove two centres
    together; Heron's lens height rounded to 0 and 1/h raised ZeroDivisionError): the contact is
    the clamp at the internal tangency, as for any d inside it (docs/model-contact.md)."""
    from kernels.contact import binder_contact_warm

    r = 3.9375
    clamp = binder_contact_warm(0.0, r, r, -1.0, 0.0, -1.0)
    for d in (5.551115123125783e-17, 1e-12, 1e-9 * r):
        got = binder_contact_warm(d, r, r, -1.0, 0.0, -1.0)
        assert np.isfinite(got[:2]).all()
        assert got[0] == clamp[0] and got[1] == 0.0


# --- rearrangement -------------------------------------------------------------------------------
def _resting_place(cfg, weight_N):
    """The equilibrium of the fallen disk (naive twin): disk 4 on disks 1 and 2, which the bars
    push apart against 0 and 3 at the walls; by symmetry the unknowns are disk 1's shift and disk
    4's height. The creep has died out (rates 0), so each bar carries its law at ``d_start = d``."""
    from scipy.optimize import fsolve

    from kernels.laws import bar_force

    m = cfg.materials

    def force(d):
        return bar_force(d, d, 0.8, 0.8, 1.0, 1.0, m.core_stiffness_MPa_per_mm, m.binder_E_MPa,
                         m.binder_viscosity_MPa_s, cfg.compaction.dt_s, 0.0)[0]  # fmt: skip

    def out_of_balance(z):
        shift, y4 = z
        x1 = 3.0 - shift
        d14 = np.hypot(4.0 - x1, y4 - 1.0)
        return [2.0 * force(d14) * (y4 - 1.0) / d14 - weight_N,
                force(d14) * (4.0 - x1) / d14 - force(x1 - 1.0)]  # fmt: skip

    return fsolve(out_of_balance, [0.01, 2.7], xtol=1e-13)


@pytest.mark.parametrize("kv", [1e-7, 1.5e-4, 2e-3], ids=["rearranged", "clipped", "crept"])
def test_a_disk_with_no_support_comes_to_rest_on_the_row_below(kv):
    """A disk hung 1 mm (its radius) above a row of four, under its own weight, the piston far
    above. With kv = 1e-7 N/mm its virtual bars would let it jump ~1000 mm in one solve: the
    rearrangement moves it down in passes with the piston held. With kv = 1.5e-4 it falls
    W / (1.76 kv) = 0.36 mm a step on its two bars to the row (at 70 degrees from the horizontal):
    more than the trust region of a Newton correction (0.25 mm) and less than the motion limit of
    a step (0.5 mm), so each step's first correction is shortened and the next one completes it.
    With kv = 2e-3 it creeps down by W / kv a step. All must end at the resting place of the naive
    twin: the creep has died out
    after 16 relaxation times eta / E (e^-16 of the rate left), and the 1e-4 force tolerance moves
    a centre by about 1e-4 W / (contact stiffness), far below the 1e-6 mm asserted."""
    from ensemble.compaction import compact, particle_weights_N
    from ensemble.config import Config, apply_overrides
    from ensemble.packing import Packing

    x = np.array([1.0, 3.0, 5.0, 7.0, 4.0])
    y = np.array([1.0, 1.0, 1.0, 1.0, 2.0 + np.sqrt(3.0)])  # 1 mm above touching 1 and 2
    p = Packing(x, y, np.full(5, 0.8), np.full(5, 1.0), 8.0, 8.0)
    cfg = apply_overrides(Config(), {
        "grading.diameters_mm": [2.0], "grading.fractions": [1.0], "binder.thickness_ratio": 0.25,
        "materials.binder_E_MPa": 0.08, "materials.binder_viscosity_MPa_s": 1e-3,
        "materials.virtual_stiffness_N_per_mm": kv, "compaction.velocity_mm_s": 10.0,
        "compaction.dt_s": 1e-3, "compaction.displacement_mm": 2.0, "compaction.self_weight": True,
        "scene.width_mm": 8.0, "scene.height_mm": 8.0, "scene.depth_mm": 8.0,
        "output.record_every": 0.01, "output.snapshots_at": [0.25],
    })  # fmt: skip
    res = compact(cfg, p)
    assert (res.summary["rearrangements"] > 0) == (kv < 1e-5)
    if kv == 1.5e-4:
        assert res.summary["trust_clips"] > 0
    s = res.steps
    assert (s.residual <= cfg.compaction.tolerance).all()
    weight = particle_weights_N(cfg, p.r_core_mm, p.r_mm)
    # the piston never touches: the floor carries the five weights (tolerance 1e-4 of Newton)
    assert s.base_reaction_N.iloc[-1] == pytest.approx(weight.sum(), rel=1e-4)
    assert (s.top_reaction_N == 0.0).all()
    snap = res.snapshots
    disks = snap[snap.kind == "particle"].set_index("i")
    shift, y4 = _resting_place(cfg, weight[4])
    assert disks.y_mm[4] == pytest.approx(y4, abs=1e-6)
    assert disks.x_mm[4] == pytest.approx(4.0, abs=1e-9)
    assert disks.x_mm[1] == pytest.approx(3.0 - shift, abs=1e-6)


def test_the_gravity_ramp_loads_the_floor_in_proportion_to_time():
    """compaction.gravity_ramp_s = 0.1 s: the self-weight grows linearly from 0 (a gravity
    turn-on). A 2 x 2 square of touching disks (each on the floor or on the disk below, both
    walls touched) under its own weight, the piston 0.5 mm above it: floor and piston carry t / ramp
    of the weight until the ramp ends, then all of it (1e-4: the Newton tolerance on the forces)."""
    from ensemble.compaction import compact, particle_weights_N
    from ensemble.config import Config, apply_overrides
    from ensemble.packing import Packing

    p = Packing(np.array([1.0, 3.0, 1.0, 3.0]), np.array([1.0, 1.0, 3.0, 3.0]), np.full(4, 0.8),
                np.full(4, 1.0), 4.0, 4.5)  # fmt: skip
    cfg = apply_overrides(Config(), {
        "grading.diameters_mm": [2.0], "grading.fractions": [1.0], "binder.thickness_ratio": 0.25,
        "materials.binder_E_MPa": 0.08, "materials.binder_viscosity_MPa_s": 1e-3,
        "compaction.velocity_mm_s": 1.0, "compaction.dt_s": 0.01, "compaction.displacement_mm": 0.2,
        "compaction.self_weight": True, "compaction.gravity_ramp_s": 0.1, "scene.width_mm": 4.0,
        "scene.height_mm": 4.5, "scene.depth_mm": 4.0, "output.record_every": 0.002,
    })  # fmt: skip
    s = compact(cfg, p).steps
    weight = particle_weights_N(cfg, p.r_core_mm, p.r_mm).sum()
    share = np.minimum(1.0, s.time_s.to_numpy() / 0.1)
    # the vertical balance: the piston (a virtual wall bar within the cut-off, kv u, no contact)
    # and the floor carry the weight switched on so far
    np.testing.assert_allclose(s.base_reaction_N - s.top_reaction_N, share * weight, rtol=1e-4)
    assert (abs(s.top_reaction_N) < 0.05 * weight).all()
    assert s.time_s.iloc[-1] > 0.1  # past the ramp's end


def test_a_newton_cycle_is_found_and_its_advice_is_not_more_iterations():
    """kernels.stepper._cycle_period on residual histories, and the stop it changes.

    A solve whose residuals repeat with a period (a kink of a contact or wall law crossed again at
    every iteration, as the Coulomb walls on pervious-pc025 did: docs/validation.md) must not be
    told to raise compaction.max_newton_iterations; one that crawls towards convergence may be.
    """
    from ensemble.compaction import _failure_message
    from ensemble.config import apply_overrides, load_config
    from kernels import records as R
    from kernels import stepper as S

    def period(values):
        ring = np.empty(S.CYCLE_MEMORY)
        for k, v in enumerate(values):
            ring[k % S.CYCLE_MEMORY] = v
        return S._cycle_period(ring, len(values))

    # the period-2 cycle measured (docs/robustness.md), its values agreeing to ~3e-7 between passes
    noise = np.random.default_rng(0).uniform(-3e-7, 3e-7, 48)
    cycle = [v * (1 + e) for v, e in zip([0.0356182221, 0.0509638718] * 24, noise, strict=True)]
    assert period([1.0, 0.5] + cycle) == 2
    seven = [1.54, 0.382, 0.0957, 0.0245, 0.0089, 26.6, 6.32]  # a period-7 one
    assert period([3.0] + seven * 7) == 7
    assert period([2e-4] * 30) == 1  # stalled
    assert period([0.89**k for k in range(50)]) == 0  # crawling: converges, slowly
    assert period([0.1, 0.2, 0.1]) == 0  # one period is not a cycle

    cfg = load_config(SMOKE)
    failure = R.new_failure(2, 2)
    failure.step[0], failure.t[0] = 7, 7.0
    failure.residual[0], failure.correction[0] = 0.1, 0.03
    state = R.new_state(2)

    def message(cfg, cycle):
        failure.cycle[0] = cycle
        return _failure_message(S.NO_CONVERGENCE, failure, cfg, None, None, lambda k, t: f"step {k}",
                                None, state)  # fmt: skip

    assert "raise compaction.max_newton_iterations" in message(cfg, 0)
    assert "rearrangement passes" not in message(cfg, 0)
    state.relaxing[0] = 1  # the solve stalled in a pass (docs/robustness.md, item 14)
    assert "rearrangement passes with the piston held did not get it through" in message(cfg, 0)
    state.relaxing[0] = 0
    text = message(cfg, 2)
    assert "repeat with period 2" in text and "max_newton_iterations" not in text
    coulomb = apply_overrides(cfg, {"walls.side": "friction", "walls.side_friction": 0.5})
    assert 'walls.side = "friction"' in message(coulomb, 2)
    assert "set walls.slide_drag_N_s_per_mm" in message(coulomb, 2)
    # with a drag already set, that advice would not be true: the generic pointer instead
    dragged = apply_overrides(coulomb, {"walls.slide_drag_N_s_per_mm": 0.05})
    assert "slide_drag" not in message(dragged, 2) and "failure snapshot" in message(dragged, 2)
    # friction with mu = 0 runs as a smooth wall (ensemble.compaction.wall_laws): no Coulomb advice
    smooth = apply_overrides(cfg, {"walls.side": "friction", "walls.side_friction": 0.0})
    assert "Coulomb" not in message(smooth, 2)


@pytest.mark.slow
def test_a_stalled_solve_at_the_sub_step_floor_is_rearranged():
    """docs/robustness.md, item 14: PC0.30 realization 6 with every wall fixed, at the settings of
    benchmarks/pervious_walls.py, stopped at 11.8 % with a Newton solve far from balance at the
    floor of the sub-steps (no particle past half its radius, so no rearrangement pass was tried).
    Such a solve now goes into the passes as their last resort: the realization runs its full 16 mm
    clean, every recorded step within the solver tolerance (about 2 min)."""
    from ensemble.config import apply_overrides, load_config
    from ensemble.realization import simulate_realization
    from ensemble.runner import realization_seed

    cfg = load_config(SMOKE.parent / "pervious-pc030.toml")
    cfg = apply_overrides(cfg, {
        "compaction.dt_s": 0.05, "compaction.adaptive": True, "compaction.dt_max_s": 1.0,
        "compaction.max_verification_loops": 60,
        "walls.side": "fixed", "walls.floor": "fixed", "walls.piston": "fixed",
    })  # fmt: skip
    res = simulate_realization(cfg, realization_seed(cfg.ensemble.seed, "", 6), "", 6)
    assert res.run["status"] == "ok", res.run["error"]
    assert res.run["rearrangements"] > 0  # the passes were what got it through
    # the end of the stroke (0.16 of the 100 mm fill, to the round-off of the piston's position)
    assert res.steps.compaction_degree.iloc[-1] == pytest.approx(0.16, rel=1e-9)
    tol = cfg.compaction.tolerance
    assert (res.steps.residual <= tol).all()
    assert np.isfinite(res.steps.select_dtypes("number").to_numpy()).all()
