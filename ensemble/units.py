"""Physical constants and unit factors of the package's units (mm, N, s, MPa, tonne; README, Units)."""

from __future__ import annotations

G_MM_S2 = 9810.0  # gravity [mm/s^2]
KG_M3_TO_T_MM3 = 1e-12  # 1 kg/m^3 = 1e-12 t/mm^3
G_M_S2 = 9.81  # gravity [m/s^2]: weights in kg to forces in N (loading.loads_kg)
