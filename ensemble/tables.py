"""Column names of the output tables (README, "The tables"): the interface users and checks rely on."""

from __future__ import annotations

RUNS_COLUMNS = [
    "case",
    "realization",
    "seed",
    "status",
    "error",
    "wall_s",
    "steps",
    "n_particles",
    "initial_porosity",
    "final_compaction_degree",
    "max_residual",
    "max_core_overlap_mm",
    "retriangulations",
]

STEPS_COLUMNS = [
    "case",
    "realization",
    "step",
    "time_s",
    "displacement_mm",
    "compaction_degree",
    "compactness",
    "density_kg_m3",
    "porosity",
    "n_bars",
    "n_core",
    "n_binder",
    "n_none",
    "frac_core",
    "frac_binder",
    "frac_none",
    "base_reaction_N",
    "left_wall_reaction_N",
    "right_wall_reaction_N",
    "top_reaction_N",
    "left_wall_shear_N",
    "right_wall_shear_N",
    "base_shear_N",
    "piston_shear_N",
    "vertical_pressure_MPa",
    "horizontal_pressure_MPa",
    "k0",
    "newton_iterations",
    "residual",
]

# Quantities the reducer averages; summary.parquet has <name>_mean, <name>_std, <name>_ci95.
SUMMARY_QUANTITIES = [
    "frac_core",
    "frac_binder",
    "frac_none",
    "k0",
    "vertical_pressure_MPa",
    "horizontal_pressure_MPa",
    "compactness",
    "density_kg_m3",
]

PARTICLES_COLUMNS = ["particle", "x_mm", "y_mm", "r_core_mm", "r_mm"]

# snapshots.parquet: one row per particle (kind="particle") or bar (kind="bar") at a snapshot.
SNAPSHOT_COLUMNS = [
    "case",
    "realization",
    "snapshot",  # requested compaction degree
    "compaction_degree",  # reached
    "kind",  # "particle" or "bar"
    "i",  # particle index (particle row) or first end (bar row)
    "j",  # second end (bar rows), -1 for particles
    "x_mm",
    "y_mm",
    "r_core_mm",
    "r_mm",
    "length_mm",
    "bar_type",  # "core", "binder", "none" (bars), "" (particles)
    "force_N",  # compressive positive
]

BAR_TYPES = ("none", "binder", "core")  # codes 0, 1, 2 in the kernels


# The quantities of the error-against-run-time study (ensemble.study, study.parquet)
SHARE_QUANTITIES = ("frac_core", "frac_binder", "frac_none", "k0")
PRESSURE_QUANTITY = "vertical_pressure_MPa"
SE_QUANTITIES = (*SHARE_QUANTITIES, PRESSURE_QUANTITY)
STUDY_SHORT_NAMES = {
    "frac_core": "core",
    "frac_binder": "binder",
    "frac_none": "none",
    "k0": "k0",
    PRESSURE_QUANTITY: "p_vert",
}
# Errors below this are round-off of curves that agree (1e-18 would squash a log axis)
STUDY_ZERO = 1e-12


def rung_label(row) -> str:
    """``dt=0.002`` or ``tol=0.001`` (adaptive): a study rung (a row of study.parquet), for tables
    and plots."""
    if row["mode"] == "adaptive":
        return f"tol={row['step_tolerance']:g}"
    return f"dt={row['dt_s']:g}"
