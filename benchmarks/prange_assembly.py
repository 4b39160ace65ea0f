"""Would two threads pay inside one realization? The assembly with its bar laws on both cores.

    python benchmarks/prange_assembly.py [--widths 60 480] [--repeat 7]

The scale issue asks whether one realization should use both cores (numba ``prange``), and only
where it pays (docs/performance.md, Scale). Of a step's parts only the bar laws are independent
from bar to bar: the factorisation (QDLDL's up-looking columns) and the triangular solves are
sequential, and the scatter of the bars into the tangent writes rows that neighbouring bars
share. So this script measures the most a thread pool can win in stage 2: the assembly of the
package (kernels.assembly.assemble, forces and tangent, the band cleared on its own as the sparse
path does) against a two-phase variant written here, the bar laws in a ``prange`` loop into
per-bar arrays and then the same serial scatter, on 1 and on 2 threads, for paper-section4's
grading in square boxes (the lattice and the increment of benchmarks/fill_orderings.py). It
prints the median of ``--repeat`` calls each and checks that the variant's forces and tangent are
the package's to the last bit. The variant is not in the package.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numba
import numpy as np
from fill_orderings import scene
from numba import njit, prange

from kernels.assembly import (
    _bar_law,
    _loads_and_wall_bars,
    assemble,
    stamp_planar,
)
from kernels.records import NO_WALL


@njit(parallel=True, cache=True)
def _bar_laws(x0, u, bars, nbars, particles, materials, dt, out):
    """Each bar's law (kernels.assembly._bar_law, unfrozen, as assemble's loop has it written out)
    on the thread pool: ``out[e]`` = (N, kt, nx, ny), kt no less than kv; the angle state
    ``bars.w`` is per bar, so the bars are independent."""
    for e in prange(nbars):
        i = bars.i[e]
        j = bars.j[e]
        dx = x0[j, 0] - x0[i, 0]
        dy = x0[j, 1] - x0[i, 1]
        d0 = (dx * dx + dy * dy) ** 0.5
        nx = dx / d0
        ny = dy / d0
        d = d0 + nx * (u[j, 0] - u[i, 0]) + ny * (u[j, 1] - u[i, 1])
        N, kt = _bar_law(e, d, d0, i, j, bars, particles, materials, dt, False, False)
        out[e, 0] = N
        out[e, 1] = kt
        out[e, 2] = nx
        out[e, 3] = ny


@njit(cache=True)
def _scatter(bars, nbars, perm, hb, out, ab, g):
    """The serial half: each bar's force and 2 x 2 blocks into ``g`` and the band (as assemble)."""
    for e in range(nbars):
        N = out[e, 0]
        kt = out[e, 1]
        nx = out[e, 2]
        ny = out[e, 3]
        pi = 2 * perm[bars.i[e]]
        pj = 2 * perm[bars.j[e]]
        g[pi] -= N * nx
        g[pi + 1] -= N * ny
        g[pj] += N * nx
        g[pj + 1] += N * ny
        stamp_planar(ab, hb, pi, pj, kt, nx, ny)


def _median_ms(f, repeat: int) -> float:
    f()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return 1e3 * statistics.median(ts)


def _measure(width: float, repeat: int) -> None:
    pos, u, bars, nb, tri, particles, materials, dt = scene(width)
    n = pos.shape[0]
    hb = int(tri.hb)
    virtual = np.full((n, 2), NO_WALL, np.int64)
    ab = np.zeros((2 * n, hb + 1))
    g = np.zeros(2 * n)
    out = np.zeros((nb, 4))

    def serial():
        ab[:] = 0.0
        assemble(pos, u, bars, nb, tri.perm, hb, particles, materials, dt, virtual, False, False,
                 True, False, ab, g)  # fmt: skip

    def two_phase():
        ab[:] = 0.0
        _loads_and_wall_bars(pos, u, tri.perm, hb, particles, materials.kv, virtual, True, False,
                             ab, g)  # fmt: skip
        _bar_laws(pos, u, bars, nb, particles, materials, dt, out)
        _scatter(bars, nb, tri.perm, hb, out, ab, g)

    w0 = bars.w.copy()  # the angle solves start from the bars' last state: the same for both
    serial()
    ab_ref, g_ref = ab.copy(), g.copy()
    # the band clear is timed apart and taken off: the sparse path clears its pattern only
    clear = _median_ms(lambda: ab.__setitem__(slice(None), 0.0), repeat)
    t_serial = _median_ms(serial, repeat) - clear
    times = {}
    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        bars.w[:] = w0
        two_phase()
        assert np.array_equal(ab, ab_ref) and np.array_equal(g, g_ref), "not the package's sums"
        times[threads] = _median_ms(two_phase, repeat) - clear
    print(f"{width:.0f} mm box, {n} particles, {nb} bars: assembly {t_serial:.3f} ms (package), "
          f"two-phase {times[1]:.3f} ms on 1 thread, {times[2]:.3f} ms on 2 "
          f"({t_serial / times[2]:.2f} x faster than the package's)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--widths", type=float, nargs="+", default=[60.0, 480.0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    print(f"numba: {numba.config.NUMBA_NUM_THREADS} threads available")
    for width in args.widths:
        _measure(width, args.repeat)


if __name__ == "__main__":
    main()
