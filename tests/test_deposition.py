"""Stage-1 geometry kernels (paper 2.1, Fig. 1-2, Eq. 1) against analytic cases and naive twins."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from kernels import deposition as dep
from tests import naive as nv


# --- Eq. 1 --------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(f=st.floats(1e-6, 10.0), ri=st.floats(0.1, 10.0), rj=st.floats(0.1, 10.0),
       e=st.floats(0.01, 1e4))
def test_hertz_matches_closed_form(f, ri, rj, e):
    # both are the same closed form in different arithmetic: agreement to rounding
    assert dep.hertz_overlap(f, ri, rj, e) == pytest.approx(nv.naive_hertz_overlap(f, ri, rj, e),
                                                            rel=1e-12)


def test_hertz_scaling_and_zero_force():
    # delta = a^2 / R* with a ∝ F^(1/3): doubling F multiplies delta by 2^(2/3)
    d1 = dep.hertz_overlap(0.01, 2.0, 3.0, 10.0)
    d2 = dep.hertz_overlap(0.02, 2.0, 3.0, 10.0)
    assert d2 / d1 == pytest.approx(2 ** (2 / 3), rel=1e-12)
    assert dep.hertz_overlap(0.0, 2.0, 3.0, 10.0) == 0.0


# --- statics (step 4) ---------------------------------------------------------------------------
@pytest.mark.parametrize("alpha_deg", [10.0, 30.0, 60.0, 85.0])
def test_disk_on_two_symmetric_disks_is_stable(alpha_deg):
    """Supports at +-alpha from the vertical: f = W / (2 cos alpha) each (force balance in y)."""
    a = math.radians(alpha_deg)
    normals = [(math.sin(a), math.cos(a)), (-math.sin(a), math.cos(a))]
    f, stable = dep.statics_reactions(normals, weight_N=2.0)
    assert stable
    assert f == pytest.approx([1.0 / math.cos(a)] * 2, rel=1e-10)


def test_centre_outside_the_supports_is_unstable():
    # both contacts to the left of the centre: no compressive pair balances the weight
    normals = [(math.sin(0.3), math.cos(0.3)), (math.sin(0.9), math.cos(0.9))]
    _, stable = dep.statics_reactions(normals)
    assert not stable


def test_floor_alone_and_wall_alone():
    assert dep.statics_reactions([(0.0, 1.0)])[1]
    assert not dep.statics_reactions([(1.0, 0.0)])[1]
    assert not dep.statics_reactions(np.zeros((0, 2)))[1]


angles = st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=6)


@settings(max_examples=80, deadline=None)
@given(th=angles)
@example(th=[0.5, 0.5 + math.pi])  # opposite normals
@example(th=[1.0, 1.0, 2.0])  # a repeated normal
@example(th=[math.pi, 1e-13])  # two side contacts, balanced only by 1e13 x the weight
@example(th=[1e-06, -math.pi])  # the same near the kernel's threshold: it balances them
def test_statics_matches_dense_nnls(th):
    normals = np.column_stack([np.cos(th), np.sin(th)])
    f, stable = dep.statics_reactions(normals)
    f_ref, res_ref = nv.naive_statics(normals)
    assert np.all(f >= 0)
    if res_ref <= 1e-7 and f_ref.max() > 1e6:
        # balanced only by reactions a million times the weight (contacts within ~1e-6 rad of
        # horizontal, e.g. th = [pi, 1e-13], found by hypothesis): the tolerances of the kernel's
        # Lawson-Hanson solve may call that no support (a disk wedged between two side contacts
        # is not at rest), or, near 1e-6 rad (th = [1e-6, -pi], found by hypothesis), balance it;
        # when it calls it stable its reactions must balance the weight (1e-7, _STATICS_TOL)
        if stable:
            assert np.linalg.norm(normals.T @ f - [0.0, 1.0]) <= 1e-7
        return
    res = np.linalg.norm(normals.T @ f - [0.0, 1.0])
    # NNLS optimum is unique in the residual (not in f): both solvers reach it to rounding
    assert res == pytest.approx(res_ref, abs=1e-9)
    assert stable == (res_ref <= 1e-7)


# entries on a 1e-3 grid: the contact normals of the statics are unit vectors, never 1e-100
entry = st.integers(-3000, 3000).map(lambda v: v / 1000.0)


@settings(max_examples=60, deadline=None)
@given(a=st.lists(entry, min_size=6, max_size=6), b=st.lists(entry, min_size=2, max_size=2))
def test_nnls_matches_scipy(a, b):
    from scipy.optimize import nnls as scipy_nnls

    a = np.array(a).reshape(2, 3)
    b = np.array(b)
    x, res = dep.nnls(a, b)
    _, res_ref = scipy_nnls(a, b)
    assert np.all(x >= 0)
    assert res == pytest.approx(res_ref, abs=1e-9)  # optimum residual unique; rounding only


# --- fall (step 3) ------------------------------------------------------------------------------
def _bed(seed, n=25, width=20.0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, width, n)
    y = rng.uniform(0, 15.0, n)
    r = rng.uniform(0.4, 1.5, n)
    return x, y, r, width


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 10_000), px=st.floats(1.5, 18.5), rp=st.floats(0.3, 1.5))
def test_fall_matches_brute_force(seed, px, rp):
    x, y, r, w = _bed(seed)
    ev, yr = dep.first_fall_contact(px, 40.0, rp, x, y, r, w)
    ev_ref, yr_ref = nv.naive_fall(px, 40.0, rp, x, y, r)
    assert yr == pytest.approx(yr_ref, abs=1e-12)  # same formula, different search
    if ev != ev_ref:  # only a tie can differ
        assert yr == pytest.approx(yr_ref, abs=1e-12)


def test_fall_to_floor_and_onto_top():
    ev, yr = dep.first_fall_contact(5.0, 30.0, 1.0, [15.0], [1.0], [1.0], 20.0)
    assert (ev, yr) == (-2, 1.0)
    ev, yr = dep.first_fall_contact(5.0, 30.0, 1.0, [5.0], [2.0], [2.0], 20.0)
    assert ev == 0 and yr == pytest.approx(5.0)



def test_fall_starting_on_a_disk_below_stops_at_once():
    """A disk touching a disk below its centre at the start cannot fall through it (step 3)."""
    x, y, r = [5.0], [1.0], [1.0]
    # exactly on top (the start level *is* the contact level): blocked where it starts
    assert dep.first_fall_contact(5.0, 3.0, 1.0, x, y, r, 20.0) == (0, 3.0)
    # touching at 60 degrees above the horizontal: blocked too
    px, py = 5.0 + 2.0 * math.cos(math.pi / 3), 1.0 + 2.0 * math.sin(math.pi / 3)
    assert dep.first_fall_contact(px, py, 1.0, x, y, r, 20.0) == (0, py)
    # at the equator of the disk (a pivot left there, with a roll's round-off: a hair inside and
    # above it) the fall goes on, down to the floor
    assert dep.first_fall_contact(7.0 - 1e-15, 1.0 + 1e-15, 0.5, [5.0], [1.0], [1.5], 20.0) == (
        -2, 0.5)


def test_disk_rolled_to_an_equator_above_another_disk_rests_on_it():
    """Regression: radius 1 disks roll left off a radius 3 disk's equator, at (x0 - 4, 3).

    The first falls from there to the floor at (x0 - 4, 1); the second reaches the same equator
    point, which touches the first from above (distance 2), and must rest on it, not fall through
    it to the same centre (seen in paper-section4 packings, whose radii are 1, 2, 3 and 4 times
    the smallest). u = 0.5 drops the big disk at mid-width; u = 0.4 drops a small disk on its
    left flank (checked below by where the first one lands).
    """
    cls, x, y, state, hertz, _ = dep.deposit(
        [3.0, 1.0], [1e-3, 1e-4], [0, 1, 1], [0.5, 0.4, 0.4], 20.0, 1e9, 1e4, 30.0
    )
    assert list(state) == [1, 1, 1]
    assert (x[0], y[0]) == (10.0, 3.0) and (x[1], y[1]) == (6.0, 1.0)
    # on top of disk 1, sunk by its Eq. 1 overlap (floor-free statics: all weight on disk 1)
    delta = nv.naive_hertz_overlap(1e-4, 1.0, 1.0, 1e4)
    assert x[2] == pytest.approx(6.0, abs=1e-9)
    assert y[2] == pytest.approx(3.0 - delta, abs=1e-9)  # round-off of the roll and the solve
    r = np.array([3.0, 1.0])[cls]
    worst = max((o for *_, o in nv.naive_overlaps(x, y, r)), default=0.0)
    assert worst <= hertz.max() * (1 + 1e-6) + 1e-9


# --- roll (step 5) ------------------------------------------------------------------------------
def test_rolled_disk_ends_tangent_to_both_neighbours():
    """Disk of radius 1 on top of A, just right of centre, rolls right onto B."""
    x = np.array([5.0, 8.0])
    y = np.array([1.0, 1.0])
    r = np.array([1.0, 1.0])
    px, py = 5.0 + 1e-3, 1.0 + math.sqrt(4.0 - 1e-6)
    ev, nx, ny = dep.roll_to_next_contact(px, py, 1.0, 0, x, y, r, 20.0)
    assert ev == 1
    # tangent to both: distance 2 to each (analytic: the apex of the isosceles triangle, x = 6.5)
    assert math.hypot(nx - 5.0, ny - 1.0) == pytest.approx(2.0, abs=1e-12)
    assert math.hypot(nx - 8.0, ny - 1.0) == pytest.approx(2.0, abs=1e-12)
    assert nx == pytest.approx(6.5, abs=1e-12)
    assert dep.statics_reactions([((nx - 5) / 2, (ny - 1) / 2), ((nx - 8) / 2, (ny - 1) / 2)])[1]


def test_roll_reaches_equator_floor_and_wall():
    # nothing beside: the roll ends at the pivot's equator
    ev, nx, ny = dep.roll_to_next_contact(5.01, 6.9, 1.0, 0, [5.0], [5.0], [1.0], 20.0)
    assert ev == -1 and nx == pytest.approx(7.0) and ny == pytest.approx(5.0)
    # a large disk on a small one meets the floor before the equator
    ev, nx, ny = dep.roll_to_next_contact(5.01, 5.0, 2.0, 0, [5.0], [0.5], [0.5], 20.0)
    assert ev == -2 and ny == pytest.approx(2.0)
    assert math.hypot(nx - 5.0, ny - 0.5) == pytest.approx(2.5)
    # a wall first
    ev, nx, ny = dep.roll_to_next_contact(18.01, 5.0, 1.0, 0, [18.0], [3.0], [1.0], 19.5)
    assert ev == -4 and nx == pytest.approx(18.5)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), phi=st.floats(0.15, math.pi - 0.15), rp=st.floats(0.4, 1.2))
def test_roll_matches_sampled_arc(seed, phi, rp):
    rng = np.random.default_rng(seed)
    n = 12
    x = rng.uniform(0, 20, n)
    y = rng.uniform(0, 12, n)
    r = rng.uniform(0.4, 1.5, n)
    x[0], y[0], r[0] = 10.0, 6.0, 1.0
    big_l = rp + r[0]
    px, py = 10.0 + big_l * math.cos(phi), 6.0 + big_l * math.sin(phi)
    gaps = np.hypot(x[1:] - px, y[1:] - py) - r[1:] - rp
    if gaps.min() <= 1e-3 or py - rp <= 1e-3 or px - rp <= 1e-3 or 20 - px - rp <= 1e-3:
        return  # the start must be free of other contacts
    ev, nx, ny = dep.roll_to_next_contact(px, py, rp, 0, x, y, r, 20.0)
    ev_ref, rx, ry = nv.naive_roll(px, py, rp, 0, x, y, r, 20.0)
    assert ev == ev_ref
    # the sampled arc is exact to one step: pi / 2e5 * L < 3e-5 mm
    assert math.hypot(nx - rx, ny - ry) < 1e-4
    # never an overlap at the end
    assert np.all(np.hypot(x[1:] - nx, y[1:] - ny) - r[1:] - rp > -1e-9)


# --- grid contact search and stability -----------------------------------------------------------
def test_stability_and_removable_against_naive():
    # a stack: floor disks A, B; C resting on both; D resting on C and the right wall
    x = np.array([2.0, 4.0, 3.0, 0.0])
    y = np.array([1.0, 1.0, 1.0 + math.sqrt(3.0), 0.0])
    r = np.ones(4)
    # D: on C and the right wall at x = 5
    x[3] = 4.0
    dy = math.sqrt(4.0 - 1.0)
    y[3] = y[2] + dy
    width = 5.0
    st_k = dep.stability(x, y, r, width)
    st_n = [nv.naive_stable(i, x, y, r, width) for i in range(4)]
    assert list(st_k) == st_n == [True, True, True, True]
    assert not dep.removable(2, x, y, r, width)  # D rests on C
    assert dep.removable(3, x, y, r, width)
    assert not dep.removable(0, x, y, r, width)


def test_deposit_small_bed_is_stable_and_overlap_free():
    rng = np.random.default_rng(7)
    n = 120
    class_r = np.array([0.5, 0.8, 1.2])
    cls, x, y, state, hertz, status = dep.deposit(
        class_r, np.full(3, 1e-3), rng.integers(0, 3, n), rng.random(n), 12.0, 12.0, 10.0, 30.0,
        lid_mm=12.0, max_strikes=40,
    )
    keep = state == 1
    x, y, r = x[keep], y[keep], class_r[cls[keep]]
    assert status == 0 and keep.sum() > 30
    assert np.all(y + r <= 12.0 + 1e-9) and np.all(x - r >= -1e-12) and np.all(x + r <= 12 + 1e-12)
    # overlaps only from Eq. 1 (the largest Hertz overlap bounds every pair's overlap)
    worst = max((o for *_, o in nv.naive_overlaps(x, y, r)), default=0.0)
    assert worst <= hertz[keep].max() * (1 + 1e-6) + 1e-9
    assert all(nv.naive_stable(i, x, y, r, 12.0) for i in range(len(x)))
