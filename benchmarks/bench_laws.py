"""Cost of one ``bar_force`` call (kernels/laws.py): median over repeats of 1e6 jitted calls.

Run: ``python benchmarks/bench_laws.py``. Prints ns per call for each regime (the binder geometry
solve dominates; virtual bars cost almost nothing). The envelope regime (past the redistribution
cap, near core contact) is ~50x slower than a plain binder bar, so it is timed on 2e4 calls.

A second table times the binder geometry alone (``kernels.contact.binder_contact_warm``, with the
pair's envelope peak given, as the assembly does): a cold angle solve against one started from the
angle solved at a distance 1e-4 (one time step) or 1e-7 (one Newton iteration) relative away,
and ``binder_contact_predicted`` started from the state (d, w, dw/dd) solved there.

Measured (2 shared cores, ns a call; small overlap / large overlap below the cap / 20:1 capped):
before 62fb445: cold 256/260/220, warm 1e-4 195/184/156, warm 1e-7 158/164/130;
after: cold 217/223/183, warm 1e-4 154/134/115, warm 1e-7 123/116/94,
predicted 1e-4 124/118/118, predicted 1e-7 94/88/85.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from kernels.contact import binder_contact_predicted, binder_contact_warm, envelope_peak
from kernels.laws import bar_force

N_CALLS = 1_000_000
N_CALLS_SLOW = 20_000
REPEATS = 5


@njit(cache=True)
def _loop(n, d0, spread, rc_i, rc_j, rp_i, rp_j):
    acc = 0.0
    for k in range(n):
        # vary d a little so the compiler cannot hoist the call
        d = d0 + spread * ((k % 1000) / 1000.0 - 0.5)
        nf, kt, t = bar_force(d, d + 1e-6, rc_i, rc_j, rp_i, rp_j, 65.0, 50.0, 25.0, 1e-5, 2e-3)
        acc += nf + kt + t
    return acc


CASES = {
    # name: (calls, d0, spread, rc_i, rc_j, rp_i, rp_j); PC0.30-like radii 4 and 3.15 mm,
    # t = 0.3 Ric (core contact at d = 7.15 mm, envelope below d ~ 7.34 mm)
    "virtual": (N_CALLS, 12.0, 0.1, 4.0, 3.15, 5.2, 4.095),
    "binder, small overlap": (N_CALLS, 9.1, 0.05, 4.0, 3.15, 5.2, 4.095),
    "binder, large overlap below the cap": (N_CALLS, 7.5, 0.05, 4.0, 3.15, 5.2, 4.095),
    "binder, size ratio 20:1 (capped)": (N_CALLS, 20.5, 0.05, 15.0, 0.75, 20.0, 1.0),
    "binder, near core contact (envelope)": (N_CALLS_SLOW, 7.25, 0.05, 4.0, 3.15, 5.2, 4.095),
    "core (binder part in the envelope)": (N_CALLS_SLOW, 7.0, 0.05, 4.0, 3.15, 5.2, 4.095),
}


# distances per regime in the geometry loop; the guesses are solved beforehand, outside the timing
N_POINTS = 1000
GEOMETRY_CALLS = 200_000
PERTURBATIONS = (1e-4, 1e-7)


@njit(cache=True)
def _guesses(d, r1, r2, d_peak, lc_peak):
    """The angles at d and their d-derivatives (the per-bar state of the predicted start)."""
    w = np.empty(d.shape[0])
    dw = np.empty(d.shape[0])
    for k in range(d.shape[0]):
        _, _, _, w[k], dw[k] = binder_contact_predicted(d[k], r1, r2, d_peak, lc_peak, 0.0, -1.0, 0.0)
    return w, dw


@njit(cache=True)
def _geometry_loop(n, d, w_guess, rel, r1, r2, d_peak, lc_peak):
    """n calls at d (1 + rel), started from w_guess (the angles at d; all -1 for a cold solve)."""
    acc = 0.0
    m = d.shape[0]
    for k in range(n):
        i = k % m
        lc, dlc, _, w, _ = binder_contact_warm(
            d[i] * (1.0 + rel), r1, r2, d_peak, lc_peak, w_guess[i]
        )
        acc += lc + dlc + w
    return acc


@njit(cache=True)
def _predicted_loop(n, d, w_prev, dw_prev, rel, r1, r2, d_peak, lc_peak):
    """n calls of binder_contact_predicted at d (1 + rel) from the state (d, w, dw/dd) at d."""
    acc = 0.0
    m = d.shape[0]
    for k in range(n):
        i = k % m
        lc, dlc, _, w, dw = binder_contact_predicted(
            d[i] * (1.0 + rel), r1, r2, d_peak, lc_peak, d[i], w_prev[i], dw_prev[i]
        )
        acc += lc + dlc + w + dw
    return acc


def _median_ns(calls, *args, loop=_geometry_loop):
    """Median ns per call of ``loop(calls, *args)`` over REPEATS runs."""
    loop(10, *args)  # compile / warm
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        loop(calls, *args)
        times.append(time.perf_counter() - t0)
    return np.median(times) / calls * 1e9


def geometry_table():
    """Median ns per call: cold, warm (``binder_contact_warm``) and predicted
    (``binder_contact_predicted``) from the state at d, evaluated at d perturbed by 1e-4, 1e-7."""
    head = "".join(f"{'warm ' + format(p, '.0e'):>12s}" for p in PERTURBATIONS)
    head += "".join(f"{'pred ' + format(p, '.0e'):>12s}" for p in PERTURBATIONS)
    print(f"\n{'binder geometry (ns/call)':40s} {'cold':>10s}{head}")
    for name, (_, d0, spread, _, _, rp_i, rp_j) in CASES.items():
        d_peak, lc_peak = envelope_peak(rp_i, rp_j)
        d = d0 + spread * (np.arange(N_POINTS) / N_POINTS - 0.5)
        guess, slope = _guesses(d, rp_i, rp_j, d_peak, lc_peak)
        cold = np.full(N_POINTS, -1.0)
        pair = (rp_i, rp_j, d_peak, lc_peak)
        row = [_median_ns(GEOMETRY_CALLS, d, cold, 1e-4, *pair)]
        row += [_median_ns(GEOMETRY_CALLS, d, guess, rel, *pair) for rel in PERTURBATIONS]
        row += [
            _median_ns(GEOMETRY_CALLS, d, guess, slope, rel, *pair, loop=_predicted_loop)
            for rel in PERTURBATIONS
        ]
        print(f"{name:40s} {row[0]:10.1f}" + "".join(f"{x:12.1f}" for x in row[1:]))


def main():
    for name, (calls, *args) in CASES.items():
        ns = _median_ns(calls, *args, loop=_loop)
        print(f"{name:40s} {ns:10.1f} ns/call  ({calls} calls)")
    geometry_table()


if __name__ == "__main__":
    main()
