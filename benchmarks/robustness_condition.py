"""Condition of the assembled constrained K, unscaled and Jacobi-scaled, for stiff lattices.

Run from the repository root: PYTHONPATH=. python benchmarks/robustness_condition.py
"""
import math

import numpy as np

from kernels.solve import PIVOT_RTOL, band_cholesky, band_to_dense
from tests.test_extreme import stiff_lattice

print("| core : virtual | cond(K) | cond(D^-1/2 K D^-1/2) | smallest relative pivot | banded Cholesky |")
print("|---|---|---|---|---|")
for ratio in [1e5, 1e9, 1e11, 1e13, 1e15, 1e17]:
    ks = 65.0
    kv = ks * math.pi / ratio
    ab, hb, n = stiff_lattice(ks, kv)
    K = band_to_dense(ab, hb)
    d = np.sqrt(np.diag(K))
    S = K / d[:, None] / d[None, :]
    c1, c2 = np.linalg.cond(K), np.linalg.cond(S)
    # relative pivots: diag of L^2 over diag of K
    L = np.linalg.cholesky(K) if np.all(np.linalg.eigvalsh(K) > 0) else None
    rp = (np.diag(L) ** 2 / np.diag(K)).min() if L is not None else float("nan")
    ab2 = ab.copy()
    r = band_cholesky(ab2, 2 * n, hb, PIVOT_RTOL, np.zeros(2 * n, np.int64))
    print(f"| {ratio:.0e} | {c1:.2e} | {c2:.2e} | {rp:.2e} | {'factors' if r < 0 else f'mechanism at row {r}'} |")
