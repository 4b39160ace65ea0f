"""Print the docs/robustness.md table: every case of tests/test_extreme.py through the CLI.

Run from the repository root: PYTHONPATH=. python benchmarks/robustness_cases.py [--adaptive]

``--adaptive`` runs every case with the adaptive steps (compaction.adaptive = true, dt_max_s =
2e-3 s, the smoke scene's dt_s, which the ten-fold piston speed still allows).
"""
import sys
import tempfile
import time

import pandas as pd
from click.testing import CliRunner

from ensemble.cli import main
from tests.test_extreme import CLEAN, FAIL

cases = [(k, v) for k, v in CLEAN.items()] + [(k, v[0]) for k, v in FAIL.items()] + [
    ("eta_x100", ["materials.binder_viscosity_MPa_s=0.174"]), ("eta_x1e6", ["materials.binder_viscosity_MPa_s=1e3"]),
    ("size_ratio_20_reachable", ["grading.diameters_mm=[6.0,0.3]", "grading.fractions=[0.5,0.5]", "packing.target_porosity=0.31"]),
    ("kv_1e-12_dt_1e-4", ["materials.virtual_stiffness_N_per_mm=2e-12", "compaction.dt_s=2e-4"]),
    ("bare_cores_dt_2e-4", ["binder.thickness_ratio=0.0", "compaction.dt_s=2e-4"]),
    ("piston_x10_dt_2e-3", ["compaction.velocity_mm_s=300"]),
    ("self_weight", ["compaction.self_weight=true"]),
    ("self_weight_ramp", ["compaction.self_weight=true", "compaction.gravity_ramp_s=0.05"]),
]
ADAPTIVE = ["compaction.adaptive=true", "compaction.dt_max_s=2e-3"] if "--adaptive" in sys.argv else []
for name, sets in cases:
    sets = [*sets, *ADAPTIVE]
    out = tempfile.mkdtemp()
    args = ["simulate", "configs/smoke.toml", "--no-progress", "--out", out] + sum([["--set", s] for s in sets], [])
    t0 = time.perf_counter()
    r = CliRunner().invoke(main, args)
    w = time.perf_counter() - t0
    cmd = "`ensemble simulate configs/smoke.toml " + " ".join(f"--set {s}" for s in sets) + "`"
    try:
        run = pd.read_parquet(f"{out}/runs.parquet").iloc[0]
    except Exception:
        run = None
    if r.exit_code == 0 and run.status == "jammed":
        what = f"ends jammed at {run.final_compaction_degree:.2%} (exit 0): {run.error.removeprefix('Jammed: ')}"
        figs = f"- | - | {run.wall_s:.2f}"
    elif r.exit_code == 0:
        st = pd.read_parquet(f"{out}/steps.parquet").iloc[-1]
        what = f"runs clean; end shares core/binder/none {st.frac_core:.2f}/{st.frac_binder:.2f}/{st.frac_none:.2f}, max core overlap {run.max_core_overlap_mm:.3g} mm"
        cut = f", {run.cutbacks} cut-backs (shortest step {run.min_dt_s:.3g} s)" if run.cutbacks else ""
        what += cut
        if run.get("rearrangements"):
            what += f", {run.rearrangements} rearrangement passes"
        figs = f"{run.steps} | {run.max_residual:.1e} | {run.wall_s:.2f}"
    else:
        msg = r.output.strip().removeprefix("error: ").split(" (tables in")[0]
        what = f"exit {r.exit_code}: {msg}"
        figs = f"- | - | {run.wall_s:.2f}" if run is not None else f"- | - | {w:.2f}"
    print(f"| {name} | {what} | {figs} | {cmd} |", flush=True)
