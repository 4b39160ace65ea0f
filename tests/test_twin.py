"""Stage 2 against its dense twin (tests/naive.py, section "Stage 2: ... one compaction step, dense").

The time loop is driven only through the public entry point ``ensemble.compaction.compact`` (the
kernel signatures are free to change); the twin recomputes every step on its own: a fresh scipy
Delaunay triangulation, a dense stiffness from the scalar bar law ``kernels.laws.bar_force``,
``numpy.linalg.solve``, the verifications, the push-apart and the reactions. Per step we compare
the particle positions (from a snapshot at every step), the four reactions and the bar counts of
the steps table, the bars (ends, forces) of the snapshots, and we check the kernel's state for
equilibrium with the twin's own assembly.

Tolerances. ``compaction.tolerance`` is tightened from 1e-4 to TOL = 1e-10 in every scene so the
comparison can be tight: two solutions of a step that each pass the Newton tests (relative force
and relative correction below TOL) differ by about TOL times the step's increment, so positions
agree to ~TOL |u| per step, accumulating over the steps. Each assertion below states its bound.

``test_jit_disabled_subset`` runs the column scenes again in a subprocess with
``NUMBA_DISABLE_JIT=1`` (numba reads it at import), so that coverage sees the kernels' lines.
"""

from __future__ import annotations

import functools
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ensemble.compaction import compact, step_schedule, virtual_stiffness_used
from ensemble.config import load_config
from ensemble.particles import Packing
from tests import naive

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"
TOL = 1e-10  # compaction.tolerance of every scene here (the default is 1e-4)
EPS = float(np.finfo(float).eps)


# ---------------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------------
def scene_config(width, height, displacement, dt, eta, **extra):
    """configs/smoke.toml (so every key is there) shrunk to a box of a few particles.

    The grading is only validated against the box (compact takes the radii from the packing);
    E = 0.08 MPa (Frenning's binder) makes the binder contacts carry more than the virtual bars.
    Every step is recorded and snapshotted, so each can be compared.
    """
    over = {
        "scene.width_mm": width,
        "scene.height_mm": height,
        "grading.diameters_mm": [2.0],
        "grading.fractions": [1.0],
        "materials.binder_E_MPa": 0.08,
        "materials.binder_viscosity_MPa_s": eta,
        "compaction.displacement_mm": displacement,
        "compaction.velocity_mm_s": 10.0,
        "compaction.dt_s": dt,
        "compaction.tolerance": TOL,
        "output.snapshots_at": [],
    }
    over.update({k.replace("__", "."): v for k, v in extra.items()})
    cfg = load_config(SMOKE, over)
    n, dz, _ = step_schedule(cfg)
    every = {
        "output.record_every": dz / height,
        "output.snapshots_at": [k * dz / height for k in range(1, n + 1)],
    }
    return load_config(SMOKE, {**over, **every})


def column(rc_ratio, gap):
    """Three equal disks stacked on the floor, the top one under the piston, 0.25 mm from either
    wall: a collinear lattice (the chain of neighbours), held sideways by virtual wall bars."""
    r = 1.25
    y = r + np.arange(3) * (2 * r + gap)
    return Packing(np.full(3, 1.5), y, np.full(3, rc_ratio * r), np.full(3, r), 3.0, y[-1] + r)


def _groove(a, b, r, ga, gb):
    """Centre of a disk of radius r resting on disks a = (x, y, R) and b, rim gaps ga and gb."""
    da, db = a[2] + r + ga, b[2] + r + gb
    dx, dy = b[0] - a[0], b[1] - a[1]
    ell = math.hypot(dx, dy)
    s = (da**2 - db**2 + ell**2) / (2 * ell)
    h = math.sqrt(max(da**2 - s**2, 0.0))
    return a[0] + (s * dx - h * dy) / ell, a[1] + (s * dy + h * dx) / ell


def layered(seed, n_bottom, min_gap=-0.01):
    """A seeded stage-1-like packing: a bottom row on the floor from the left to the right wall,
    each upper row in the grooves of the one below, up to a single disk under the piston. Radii
    1.1-1.35 mm, cores 0.8 Rp; rim gaps of -0.01 to 0.04 mm (small binder overlaps, as the
    stage-1 self-weight leaves them, and small gaps)."""
    rng = np.random.default_rng(seed)
    disks = []
    row = []
    for k in range(n_bottom):
        r = rng.uniform(1.1, 1.35)
        x = r if k == 0 else disks[row[-1]][0] + disks[row[-1]][2] + r + rng.uniform(-0.01, 0.04)
        disks.append((x, r, r))
        row.append(len(disks) - 1)
    width = disks[row[-1]][0] + disks[row[-1]][2]
    while len(row) > 1:
        new = []
        for a, b in zip(row[:-1], row[1:], strict=True):
            r = rng.uniform(1.1, 1.35)
            g = rng.uniform(-0.01, 0.03, 2)
            for _ in range(50):  # shrink until it clears its neighbour in the row (min_gap)
                c = _groove(disks[a], disks[b], r, g[0], g[1])
                gap = min(math.hypot(c[0] - o[0], c[1] - o[1]) - o[2] - r for o in disks)
                if gap >= min_gap - 1e-4:
                    break
                r -= min_gap - gap
            disks.append((*c, r))
            new.append(len(disks) - 1)
        row = new
    x, y, rp = (np.array(c) for c in zip(*disks, strict=True))
    return Packing(x, y, 0.8 * rp, rp, width, float(np.max(y + rp)))


def _scene(name):
    if name == "column_selfweight":
        # binder contacts closing from 0.01 mm gaps, the dashpot, self-weight, a release at step 1
        p = column(0.8, 0.01)
        return p, scene_config(3.0, p.height_mm, 0.15, 1e-3, 2e-3, compaction__self_weight=True)
    if name == "column_cores":
        # thin binder (Ric = 0.95 Rp): the cores meet, overlap beyond 1 % and are pushed apart
        p = column(0.95, 0.013)
        return p, scene_config(3.0, p.height_mm, 0.4, 2e-3, 2e-3)
    if name == "small6":
        # 6 particles with the dashpot: contacts turning tensile, a support released
        p = layered(2, 3)
        return p, scene_config(p.width_mm, p.height_mm, 0.3, 1e-3, 1e-3)
    if name == "layered10":
        # 10 particles with the dashpot: releases, a particle caught crossing, tensile contacts
        p = layered(2, 4)
        return p, scene_config(p.width_mm, p.height_mm, 0.3, 1e-3, 1e-3)
    if name == "layered10_hold":
        # 10 particles, eta = 0, row neighbours overlapping by up to 0.05 mm: supports released
        # and caught again in one step (the hold of HOLD_STEPS)
        p = layered(6, 4, min_gap=-0.05)
        return p, scene_config(p.width_mm, p.height_mm, 0.3, 1e-3, 0.0)
    raise KeyError(name)


SCENES = ["column_selfweight", "column_cores", "small6", "layered10", "layered10_hold"]


@functools.cache
def run_both(name):
    """The kernel's result (through compact) and the twin's steps, for one scene."""
    p, cfg = _scene(name)
    t0 = time.perf_counter()
    res = compact(cfg, p)
    t_kernel = time.perf_counter() - t0
    m, c = cfg.materials, cfg.compaction
    n, dz, dt = step_schedule(cfg)
    kv = virtual_stiffness_used(cfg, p.r_core_mm, p.r_mm, dz, dt)
    weights = naive.naive_sphere_weights_N(
        p.r_core_mm, p.r_mm, m.core_density_kg_m3, m.binder_density_kg_m3
    )
    fext = -weights if c.self_weight else np.zeros(len(p))
    t0 = time.perf_counter()
    twin = naive.naive_compaction(
        p.x_mm, p.y_mm, p.r_core_mm, p.r_mm, p.width_mm, cfg.scene.height_mm, *naive.naive_step_schedule(c.displacement_mm, c.velocity_mm_s, c.dt_s),
        (m.core_stiffness_MPa_per_mm, m.binder_E_MPa, m.binder_viscosity_MPa_s, dt), kv, fext,
        m.wall_tensile_strength_N, c.bar_cutoff, c.cutoff_growth, c.max_retriangulations,
        c.tolerance, c.max_newton_iterations, c.max_verification_loops, c.core_overlap_tolerance,
    )  # fmt: skip
    t_twin = time.perf_counter() - t0
    assert len(twin) == n == res.summary["steps"]
    return p, cfg, res, twin, fext, (t_kernel, t_twin)


def kernel_particles(res, cfg, step):
    """Kernel positions and bars after ``step`` (its snapshot, taken after the push-apart)."""
    s = res.snapshots
    _, dz, _ = step_schedule(cfg)
    k = np.rint(s.compaction_degree.to_numpy() * cfg.scene.height_mm / dz).astype(int)
    part = s[(k == step) & (s.kind == "particle")].sort_values("i")
    bars = s[(k == step) & (s.kind == "bar")]
    return part.x_mm.to_numpy(), part.y_mm.to_numpy(), bars


def position_tolerance(twin, k):
    """Bound on |x_kernel - x_twin| after step k [mm].

    Each step's two solutions pass the correction test |du| <= TOL |u|, so each is within about
    TOL |u_m| of the exact solution of that step's equations; the start geometry of the next step
    carries it on with an O(1) gain over these few dozen steps. Factor 10 for that gain and for
    the force test's share; plus 16 ulps of the box size for the rounding of x0 + u.
    """
    moved = sum(np.abs(r["u"]).max() for r in twin[:k])
    return 10.0 * TOL * moved + 16 * EPS * max(twin[0]["x0"].max(), twin[0]["h"])


# ---------------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", SCENES)
def test_scene_exercises_what_it_is_for_and_is_far_from_ties(name):
    """Each scene fires the rule it was chosen for (else the comparison would test less than it
    says), and stays clear of the ties where two correct implementations may branch apart."""
    p, cfg, res, twin, _, _ = run_both(name)
    events = [e[0] for r in twin for e in r["events"]]
    assert sum(r["n_binder"] for r in twin) > 0
    want = {
        "column_selfweight": lambda: "release" in events and "catch" in events
        and sum(r["backtracked"] for r in twin) > 0,
        "column_cores": lambda: sum(r["pushes"] for r in twin) > 0
        and max(r["n_core"] for r in twin) == 2,
        "small6": lambda: "release" in events and max(r["n_tension"] for r in twin) > 0,
        "layered10": lambda: "catch" in events and max(r["n_tension"] for r in twin) > 0,
        "layered10_hold": lambda: "catch again" in events,
    }[name]
    assert want()
    assert any(r["frozen"] for r in twin)
    # Delaunay ties: the kernel keeps a triangulation while it passes its in-circle test with a
    # relative tolerance of 1e-10; a margin of 1e-6 leaves no room for the other diagonal
    assert min(r["tie_margin"] for r in twin) > 1e-6
    # Fig. 8 types: no bar within 1e-8 of its length from a type change, four orders above the
    # position tolerance (~1e-12 mm here) relative to lengths of ~2.5 mm, so the counts are exact
    assert min(r["type_margin"] for r in twin) > 1e-8
    assert all(r["retries"] == 0 for r in twin), "no mechanism in these scenes"
    # the freezing of the bar types fires (TOL = 1e-10 takes more than FREEZE_AFTER iterations)
    # but leaves the twin's accepted states in equilibrium under the bar law typed afresh, so
    # they do not depend on the Newton path. Where a frozen type does balance the step, the
    # kernel (from its predictor) and the twin (from zero) can freeze different types and both
    # follow the rule: layered(6, 4, min_gap=-10.0) with eta = 1e-3 (row neighbours 7 and 8 with
    # overlapping cores) parts by 0.02 mm at step 2, the kernel's state holding a core spring in
    # tension past Ric_7 + Ric_8; such scenes are not compared here
    assert max(r["law_res"] for r in twin) <= 2 * TOL


@pytest.mark.parametrize("name", SCENES)
def test_positions_match_twin(name):
    p, cfg, res, twin, _, _ = run_both(name)
    for r in twin:
        x, y, _ = kernel_particles(res, cfg, r["step"])
        tol = position_tolerance(twin, r["step"])
        np.testing.assert_allclose(x, r["x"], rtol=0, atol=tol, err_msg=f"step {r['step']}")
        np.testing.assert_allclose(y, r["y"], rtol=0, atol=tol, err_msg=f"step {r['step']}")


@pytest.mark.parametrize("name", SCENES)
def test_reactions_match_twin(name):
    """Base, left, right and piston reactions of the steps table against the twin's."""
    p, cfg, res, twin, _, _ = run_both(name)
    steps = res.steps.set_index("step")
    cols = ["base_reaction_N", "left_wall_reaction_N", "right_wall_reaction_N", "top_reaction_N"]
    for r in twin:
        row = steps.loc[r["step"]]
        got = row[cols].to_numpy(float)
        want = np.array([r["base"], r["left"], r["right"], r["top"]])
        # each solve leaves an out-of-balance force below TOL fref at the free degrees of
        # freedom, and the position difference (TOL |u|) changes a bar force by kt TOL |u|, at
        # most TOL times the step's force increment (<= fref); a reaction sums a few such bars:
        # 100 TOL fref
        np.testing.assert_allclose(got, want, rtol=0, atol=100 * TOL * r["fref"],
                                   err_msg=f"step {r['step']}")


@pytest.mark.parametrize("name", SCENES)
def test_bars_match_twin(name):
    """Bar counts by type (steps table) and every bar's ends and force (snapshots), per step."""
    p, cfg, res, twin, _, _ = run_both(name)
    steps = res.steps.set_index("step")
    for r in twin:
        row = steps.loc[r["step"]]
        # exact: no bar is near a type boundary (see the first test), none near a tie
        got = [int(row[c]) for c in ("n_bars", "n_none", "n_binder", "n_core", "n_tension")]
        assert got == [r["n_bars"], r["n_none"], r["n_binder"], r["n_core"], r["n_tension"]], r["step"]
        _, _, bars = kernel_particles(res, cfg, r["step"])
        kernel = {(int(a), int(b)): f for a, b, f in zip(bars.i, bars.j, bars.force_N, strict=True)}
        twin_bars = dict(zip(r["bars"], r["N"], strict=True))
        assert set(kernel) == set(twin_bars), r["step"]
        # a bar force is a term of the equilibrium the reactions come from: same bound
        for e, f in twin_bars.items():
            assert abs(kernel[e] - f) <= 100 * TOL * r["fref"], (r["step"], e)


@pytest.mark.parametrize("name", SCENES)
def test_kernel_state_is_in_equilibrium_for_the_twin(name):
    """The kernel's own positions, put into the twin's dense assembly, are in equilibrium.

    For each step without a push-apart (it moves the particles after the solve), u = x_k - x_(k-1)
    from the kernel's snapshots; the twin's bars, supports and wall bars of that step (the tests
    above show they are the kernel's). The kernel accepted that state with a relative
    out-of-balance force below TOL; rebuilding u from the stored coordinates costs one rounding
    of coordinates of size L, a force of eps L |diag K|, which is inside the round-off floor of
    the test (64 eps L |diag K| / TOL is the smallest fref); so the bound is 2 TOL.
    """
    p, cfg, res, twin, fext, _ = run_both(name)
    m = cfg.materials
    _, dz, dt = step_schedule(cfg)
    kv = virtual_stiffness_used(cfg, p.r_core_mm, p.r_mm, dz, dt)
    mat = (m.core_stiffness_MPa_per_mm, m.binder_E_MPa, m.binder_viscosity_MPa_s, dt)
    checked = 0
    x0, y0 = p.x_mm, p.y_mm
    for r in twin:
        x, y, _ = kernel_particles(res, cfg, r["step"])
        if r["pushes"] == 0:
            u = np.empty(2 * len(x))
            u[0::2], u[1::2] = x - x0, y - y0
            fixed = np.zeros(2 * len(x), bool)
            fixed[0::2], fixed[1::2] = r["fix_x"] != 0, r["fix_y"] != 0
            # the twin's law, typing each bar afresh (no frozen state): the kernel's accepted
            # state must balance under the bar law itself
            g, K, *_ = naive.naive_assemble(x0, y0, u, r["bars"], p.r_core_mm, p.r_mm, mat, kv,
                                            fext, r["wall_x"], r["wall_y"])
            floor = 64 * EPS * max(p.width_mm, cfg.scene.height_mm) * np.linalg.norm(np.diag(K)[~fixed])
            fref = max(np.linalg.norm(g[fixed]) + np.linalg.norm(fext), floor / TOL)
            assert np.linalg.norm(g[~fixed]) / fref <= 2 * TOL, r["step"]
            checked += 1
        x0, y0 = x, y
    assert checked >= len(twin) // 2


@pytest.mark.parametrize("name", SCENES)
def test_reactions_balance(name):
    """Global balance of the steps table: base = piston + weight, left = right (no friction).

    The bars are internal, so the reactions (supports and virtual wall bars) balance the loads up
    to the out-of-balance force left at the free degrees of freedom: below TOL fref each, at most
    sqrt(2n) TOL fref in a sum of 2n of them; fref >= the reactions.
    """
    p, cfg, res, twin, fext, _ = run_both(name)
    s = res.steps.set_index("step")
    for r in twin:
        row = s.loc[r["step"]]
        bound = math.sqrt(2 * len(p)) * TOL * r["fref"]
        assert abs(row.base_reaction_N - row.top_reaction_N + fext.sum()) <= bound, r["step"]
        assert abs(row.left_wall_reaction_N - row.right_wall_reaction_N) <= bound, r["step"]


# -k expression of the subset run with NUMBA_DISABLE_JIT=1: the collinear chain with self-weight,
# the core contacts and push-aparts, and a Delaunay lattice with tensile contacts (the whole file
# takes about 4 s without JIT on these tiny scenes, 2.5 s for this subset)
JIT_SUBSET = "column or small6 or nojit"


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") != "1", reason="only in the subprocess")
def test_nojit_kernels_run_as_plain_python():
    """In the subprocess numba compiles nothing: the comparisons above ran the kernels' Python."""
    import numba

    assert numba.config.DISABLE_JIT


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="already without JIT")
def test_jit_disabled_subset():
    """The column scenes again with the kernels as plain Python, so coverage sees their lines."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-n", "0", "tests/test_twin.py", "-k", JIT_SUBSET,
           "-p", "no:cacheprovider"]  # -n 0: in the subprocess itself (no workers of its own)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    elapsed = time.perf_counter() - t0
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    assert " passed" in out.stdout and "failed" not in out.stdout, out.stdout[-2000:]
    assert "skipped" not in out.stdout, out.stdout[-2000:]  # the nojit check ran
    print(f"NUMBA_DISABLE_JIT=1 subset: {elapsed:.1f} s")
