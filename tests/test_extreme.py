"""Robustness suite: stiff and extreme variants of the smoke scene (docs/robustness.md).

Every case runs through ``ensemble simulate configs/smoke.toml --set ...`` as a user would (click's
CliRunner, in process so the kernels compile once) and must either

* finish (exit 0) with finite numbers in every table, no particle outside the box, the recorded
  residual within ``compaction.tolerance`` and piston and base reactions balanced, or
* stop with one line on stderr that names the cause (exit 1 for a physical or numerical failure,
  2 for bad input), never a traceback.

The cases and what each does are tabulated in docs/robustness.md. Hand-built packings (regular
lattices, one and two particles, walls touched exactly) go through ``compact`` directly, with the
same checks.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from ensemble.cli import main
from ensemble.compaction import KV_RTOL, compact, stiffest_contact_N_per_mm
from ensemble.config import Config, apply_overrides
from ensemble.errors import SimulationError
from ensemble.lattice import triangulate
from ensemble.particles import Packing
from kernels.assembly import assemble_lattice, constrain, materials_record, particles_record
from kernels.solve import PIVOT_RTOL, band_cholesky

SMOKE = Path(__file__).resolve().parents[1] / "configs" / "smoke.toml"


def simulate(tmp_path: Path, *sets: str):
    """Run ``ensemble simulate`` on the smoke scene; return (result, runs, steps, particles)."""
    out = tmp_path / "out"
    args = ["simulate", str(SMOKE), "--no-progress", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    res = CliRunner().invoke(main, args)
    # a bug escaping as an exception would be a traceback for the user
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    assert "Traceback" not in res.output
    read = lambda name: pd.read_parquet(out / name) if (out / name).exists() else None  # noqa: E731
    return res, read("runs.parquet"), read("steps.parquet"), out


def assert_clean(res, runs, steps, out, sets):
    """The run finished: finite tables, particles inside, residual within tolerance, balance."""
    assert res.exit_code == 0, res.output
    tol = float(pd.read_parquet(out / "runs.parquet").max_residual.iloc[0])
    num = steps.select_dtypes("number").to_numpy()
    assert np.isfinite(num).all()
    tolerance = 1e-4  # compaction.tolerance of the smoke scene (none of the cases changes it)
    assert (steps.residual <= tolerance).all() and tol <= tolerance
    assert runs.status.iloc[0] == "ok"
    assert runs.final_compaction_degree.iloc[0] == pytest.approx(steps.compaction_degree.iloc[-1])
    # reactions balance to the solver tolerance (1e-4 relative) plus the virtual wall bars'
    # share; 1e-3 relative leaves room for both (design: within 5 %)
    last = steps.iloc[-1]
    assert last.top_reaction_N == pytest.approx(last.base_reaction_N, rel=1e-3, abs=1e-12)
    assert last.left_wall_reaction_N == pytest.approx(last.right_wall_reaction_N, rel=1e-3, abs=1e-12)
    # no lost particle: the last snapshot (smoke asks for one at 0.3) holds every particle inside
    snap = pd.read_parquet(out / "snapshots.parquet")
    parts = snap[(snap.kind == "particle") & (snap.snapshot == snap.snapshot.max())]
    width, h = 20.0, 20.0 * (1.0 - parts.compaction_degree.iloc[0])
    eps = 1e-6 * parts.r_mm.mean()  # the support tolerance of kernels.stepper
    assert len(parts) == runs.n_particles.iloc[0]
    assert (parts.x_mm - parts.r_mm >= -eps).all() and (parts.x_mm + parts.r_mm <= width + eps).all()
    assert (parts.y_mm - parts.r_mm >= -eps).all() and (parts.y_mm + parts.r_mm <= h + eps).all()


def assert_clear_failure(res, status: int, *words: str):
    assert res.exit_code == status, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("error: ")
    for w in words:
        assert w in lines[0], lines[0]


# --- cases that must run clean -----------------------------------------------------------------
CLEAN = {
    # bare rigid cores: the skeleton gives way by particles moving past each other, which the
    # cut-back follows in sub-steps (it stopped at ~16 % before; realization 3 of the smoke
    # ensemble jams instead, tests/test_stepctl.py)
    "bare_cores": ["binder.thickness_ratio=0.0"],
    # a virtual stiffness 1e12 below the binder's: rattlers held by virtual bars only, which flew
    # across the box in one step before the cut-back; in sub-steps they stay in it
    "kv_1e-12": ["materials.virtual_stiffness_N_per_mm=2e-12"],
    "reference": [],
    # core : virtual 1e9 and 1e17 with real core contacts (a massless binder, E = eta = 0, lets the
    # cores meet: 26 % core bars at the end): ks pi Ric^2 = 3.2e6 N/mm against kv = 2e-3 N/mm,
    # then 4.6e8 N/mm against 2e-9 N/mm (kv regularised to 1e-11 of the core spring)
    "core_virtual_1e9": ["materials.binder_E_MPa=0.0", "materials.binder_viscosity_MPa_s=0.0",
                          "materials.core_stiffness_MPa_per_mm=6.5e5"],
    "core_virtual_1e17": ["materials.binder_E_MPa=0.0", "materials.binder_viscosity_MPa_s=0.0",
                           "materials.core_stiffness_MPa_per_mm=6.5e7",
                           "materials.virtual_stiffness_N_per_mm=2e-9"],
    # stiff cores under the default soft binder (no core contact forms in 40 % compaction)
    "stiff_cores_soft_binder": ["materials.core_stiffness_MPa_per_mm=6.5e7",
                                 "materials.virtual_stiffness_N_per_mm=2e-9",
                                 "binder.thickness_ratio=0.5", "compaction.displacement_mm=8.0"],
    "binder_half_core": ["binder.thickness_ratio=0.5"],
    "porosity_50": ["packing.target_porosity=0.5"],
    "eta_zero": ["materials.binder_viscosity_MPa_s=0.0"],
    "elastic_nothing": ["materials.binder_E_MPa=0.0", "materials.binder_viscosity_MPa_s=0.0"],
    "dt_1e-2": ["compaction.dt_s=1e-2"],
    "dt_1e-6": ["compaction.dt_s=1e-6", "compaction.displacement_mm=0.03"],
    "piston_x10": ["compaction.velocity_mm_s=300", "compaction.dt_s=2e-4"],
}


@pytest.mark.parametrize("name", list(CLEAN))
def test_runs_clean(tmp_path, name):
    res, runs, steps, out = simulate(tmp_path, *CLEAN[name])
    assert_clean(res, runs, steps, out, CLEAN[name])
    if name.startswith("core_virtual"):
        assert steps.n_core.iloc[-1] > 0  # the stiff contacts are really in the lattice


# --- cases that must stop with the cause named -------------------------------------------------
FAIL = {
    # 6 mm in one step: refused before any work, naming the key and the largest dt that works
    "piston_one_step": (["compaction.velocity_mm_s=3e4"], 2, ["compaction.dt_s", "piston step"]),
    "no_travel": (["compaction.displacement_mm=0"], 2, ["compaction.displacement_mm"]),
    # 20 : 1 at the smoke target porosity: stage 1 cannot remove enough particles
    "size_ratio_20": (["grading.diameters_mm=[6.0,0.3]", "grading.fractions=[0.5,0.5]"], 2,
                      ["packing.target_porosity"]),
    # nonsense refused by validation, the key and value named
    "negative_dt": (["compaction.dt_s=-1e-3"], 2, ["compaction.dt_s", "positive"]),
    "zero_velocity": (["compaction.velocity_mm_s=0"], 2, ["compaction.velocity_mm_s"]),
    "nan_kv": (["materials.virtual_stiffness_N_per_mm=nan"], 2, ["virtual_stiffness", "finite"]),
    "inf_ks": (["materials.core_stiffness_MPa_per_mm=inf"], 2, ["core_stiffness", "finite"]),
    "zero_kv": (["materials.virtual_stiffness_N_per_mm=0"], 2, ["virtual_stiffness", "positive"]),
    "negative_binder": (["binder.thickness_ratio=-0.1"], 2, ["binder.thickness_ratio"]),
    "porosity_1": (["packing.target_porosity=1.0"], 2, ["packing.target_porosity"]),
    "negative_eta": (["materials.binder_viscosity_MPa_s=-1"], 2, ["binder_viscosity"]),
    "text_dt": (["compaction.dt_s=abc"], 2, ["compaction.dt_s", "number"]),
    "zero_tolerance": (["compaction.tolerance=0"], 2, ["compaction.tolerance"]),
}


@pytest.mark.parametrize("name", list(FAIL))
def test_stops_with_the_cause_named(tmp_path, name):
    sets, status, words = FAIL[name]
    res, runs, steps, out = simulate(tmp_path, *sets)
    assert_clear_failure(res, status, *words)
    if runs is not None:  # a failed realization still leaves its runs row
        assert runs.status.iloc[0] == "failed"


@pytest.mark.parametrize("eta", [0.174, 1e3], ids=["eta_x100", "eta_x1e6"])
def test_large_eta_is_clean_or_names_the_cause(tmp_path, eta):
    """eta x 100 and x 1e6: the dashpot dominates every bar; the run is clean or says why not."""
    res, runs, steps, out = simulate(tmp_path, f"materials.binder_viscosity_MPa_s={eta}")
    if res.exit_code == 0:
        assert_clean(res, runs, steps, out, [])
    else:
        line = res.output.strip()
        assert res.exit_code == 1 and line.startswith("error: ") and "\n" not in line
        assert ("Newton-Raphson did not converge" in line) or ("moved more than" in line)


# --- hand-built packings -----------------------------------------------------------------------
BASE = {
    "grading.diameters_mm": [2.0],
    "grading.fractions": [1.0],
    "binder.thickness_ratio": 0.25,
    "materials.binder_E_MPa": 0.08,
    "materials.binder_viscosity_MPa_s": 1e-3,
    "compaction.velocity_mm_s": 10.0,
    "compaction.dt_s": 1e-3,
    "output.record_every": 0.01,
}


def cfg_for(p: Packing, disp: float, **over) -> Config:
    o = dict(BASE)
    o.update({"scene.width_mm": p.width_mm, "scene.height_mm": p.height_mm,
              "scene.depth_mm": p.width_mm, "compaction.displacement_mm": disp})
    o.update({k.replace("__", "."): v for k, v in over.items()})
    return apply_overrides(Config(), o)


def check_compacted(res, p: Packing, cfg: Config):
    s = res.steps
    assert np.isfinite(s.select_dtypes("number").to_numpy()).all()
    assert (s.residual <= cfg.compaction.tolerance).all()
    last = s.iloc[-1]
    assert last.top_reaction_N > 0
    # balance to the 1e-4 solver tolerance plus virtual wall bars: 1e-3 relative
    assert last.top_reaction_N == pytest.approx(last.base_reaction_N, rel=1e-3)
    assert last.left_wall_reaction_N == pytest.approx(last.right_wall_reaction_N, rel=1e-3, abs=1e-12)


def square(nx, ny, r=1.0, rc=0.8):
    gx, gy = np.meshgrid(np.arange(nx) * 2 * r + r, np.arange(ny) * 2 * r + r)
    return Packing(gx.ravel(), gy.ravel(), np.full(nx * ny, rc), np.full(nx * ny, r),
                   2 * r * nx, 2 * r * ny)


def hexagonal(nx, rows, r=1.0, rc=0.8):
    """Rows of touching disks, odd rows shifted by r (one disk fewer): walls touched exactly."""
    xs, ys = [], []
    for k in range(rows):
        n = nx if k % 2 == 0 else nx - 1
        off = r if k % 2 == 0 else 2 * r
        xs += list(off + 2 * r * np.arange(n))
        ys += [r + k * math.sqrt(3.0) * r] * n
    x, y = np.array(xs), np.array(ys)
    return Packing(x, y, np.full(len(x), rc), np.full(len(x), r), 2 * r * nx, y.max() + r)


@pytest.mark.parametrize("build", [lambda: square(5, 5), lambda: hexagonal(5, 5)],
                         ids=["square", "hexagonal"])
def test_regular_lattices_touching_walls(build):
    """Degenerate Delaunay (co-circular centres) and every wall touched exactly."""
    p = build()
    cfg = cfg_for(p, 0.4)
    res = compact(cfg, p)
    check_compacted(res, p, cfg)
    assert res.summary["retriangulations"] == 0


def test_bare_square_lattice_core_contacts():
    """Bare rigid cores (t = 0) in a square lattice: pure core contacts with ks / kv = 1e5."""
    r = 1.0
    p = square(4, 4, r=r, rc=r)
    cfg = cfg_for(p, 0.01, binder__thickness_ratio=0.0, compaction__dt_s=1e-4)
    res = compact(cfg, p)
    check_compacted(res, p, cfg)
    assert (res.steps.n_core.iloc[-1]) > 0


def test_one_particle_pinched_between_floor_and_piston_is_named():
    """A lone disk touching floor and piston: walls have no contact law, so the piston can only
    push it through the floor; the run stops naming the particle that left the box."""
    p = Packing(np.array([1.25]), np.array([1.25]), np.array([1.0]), np.array([1.25]), 2.5, 2.5)
    with pytest.raises(SimulationError, match="particle 0 left the container"):
        compact(cfg_for(p, 0.1), p)


def test_one_particle_in_open_box_is_named_mechanism():
    p = Packing(np.array([5.0]), np.array([1.25]), np.array([1.0]), np.array([1.25]), 10.0, 2.5)
    with pytest.raises(SimulationError, match="mechanism.*particle 0"):
        compact(cfg_for(p, 0.1), p)


def test_two_particles_size_ratio_20_on_an_apex_is_named_mechanism():
    """A 20 x smaller disk on the apex of a large one under the piston: frictionless, nothing
    holds it sideways (far from both walls), a true mechanism, named with the particle."""
    R, r = 2.5, 0.125
    x = np.array([R, R])
    y = np.array([R, 2 * R + r])
    p = Packing(x, y, 0.8 * np.array([R, r]), np.array([R, r]), 2 * R, 2 * R + 2 * r)
    cfg = cfg_for(p, 0.02, grading__diameters_mm=[4.0, 0.2], grading__fractions=[0.5, 0.5],
                  compaction__dt_s=1e-4)
    with pytest.raises(SimulationError, match="mechanism.*particle 1 has no x stiffness"):
        compact(cfg, p)


@pytest.mark.slow
def test_size_ratio_20_in_the_smoke_box_is_clean_or_named(tmp_path):
    """6 mm and 0.3 mm cores (1300 disks, ~20 s): runs clean or stops naming the cause."""
    res, runs, steps, out = simulate(
        tmp_path, "grading.diameters_mm=[6.0,0.3]", "grading.fractions=[0.5,0.5]",
        "packing.target_porosity=0.31",
    )
    if res.exit_code == 0:
        assert_clean(res, runs, steps, out, [])
    else:
        assert_clear_failure(res, 1, "step")


# --- the linear solve on stiff lattices --------------------------------------------------------
def stiff_lattice(ks: float, kv: float):
    """Assembled, constrained K of a bare square lattice pressed into core contact."""
    p = square(3, 3, r=1.0, rc=1.0)
    x = p.x_mm * 0.999  # every neighbour pair in core overlap
    y = p.y_mm * 0.999
    n = len(x)
    tri = triangulate(x, y)
    ab, g, _ = assemble_lattice(
        np.column_stack([x, y]), np.zeros((n, 2)), tri.edge_i, tri.edge_j, tri.perm, tri.hb,
        particles_record(p.r_core_mm, p.r_mm, envelope=False),
        materials_record(ks, 0.0, 0.0, kv), 1e-3,
    )  # fmt: skip
    fixed = np.zeros(2 * n, np.bool_)
    fixed[2 * tri.perm[0]] = fixed[2 * tri.perm[0] + 1] = fixed[2 * tri.perm[1] + 1] = True
    constrain(ab, tri.hb, g, fixed)
    return ab, tri.hb, n


@pytest.mark.parametrize("ratio", [1e5, 1e9, 1e11])
def test_cholesky_accepts_stiff_but_solvable_lattices(ratio):
    """Core : virtual ratios up to 1e11 factor without a false mechanism (relative pivots)."""
    ks = 65.0
    kv = ks * math.pi / ratio
    ab, hb, n = stiff_lattice(ks, kv)
    assert band_cholesky(ab, 2 * n, hb, PIVOT_RTOL, np.zeros(2 * n, np.int64)) == -1


def test_virtual_stiffness_regularised_below_the_pivot_test():
    """kv is raised to KV_RTOL x the stiffest contact: 1e-11, a factor 100 above the pivot test."""
    cfg = apply_overrides(Config(), {"materials.virtual_stiffness_N_per_mm": 1e-30})
    rc = np.array([1.0, 1.0])
    rp = np.array([1.25, 1.25])
    k = stiffest_contact_N_per_mm(cfg, rc, rp, 1e-3, 1e-3)
    # the core spring ks pi Ric^2 (Eq. 9-10) is a lower bound of the stiffest contact
    assert k >= cfg.materials.core_stiffness_MPa_per_mm * math.pi
    assert KV_RTOL >= 10 * PIVOT_RTOL
