"""The step-control issue's list of runs that must lose no realization, run and checked.

    python benchmarks/zero_failure.py [--out results/zero-failure] [--jobs 2] [--only ps4-1e-3,smoke-eta0]
    python benchmarks/zero_failure.py --check-only        # check what is in --out, run nothing
    python benchmarks/zero_failure.py --extra --only none # cases the issue does not list (minutes)

Each item is the command a user would type (``ensemble run`` or ``ensemble simulate``, the
shipped config with ``--set``), run in a subprocess into ``OUT/<item>/`` (``ensemble run``
resumes, so an interrupted list goes on where it stopped). Then every realization is checked
for a clean run, as docs/robustness.md defines it:

- status ``ok`` (``jammed`` is accepted only for bare rigid cores, ``binder.thickness_ratio = 0``);
- the end of the stroke reached (``final_compaction_degree`` = the config's stroke, to 1e-9);
- every number of ``steps.parquet`` finite;
- ``max_residual`` within ``compaction.tolerance``;
- no particle lost: every particle of the last snapshot inside the box (the run's own test,
  ensemble.compaction._outside, with the box as tall as the scene), where the run writes snapshots.

It prints a table (item, realizations clean / run, the reason of the first that is not, the wall
time) and exits 1 if any realization is not clean. The pervious-concrete items take hours at
``dt = 0.05 s`` with fixed steps (minutes a realization past the onset of load).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
PS4 = "configs/paper-section4.toml"
SMOKE = "configs/smoke.toml"
# (item, ensemble subcommand and arguments); --out and --jobs are added
ITEMS: list[tuple[str, list[str]]] = [
    ("ps4-1e-3", ["run", PS4, "--realizations", "50", "--set", "compaction.dt_s=1e-3"]),
    *((f"ps4-1e-3-seed{s}", ["simulate", PS4, "--seed", str(s), "--set", "compaction.dt_s=1e-3"]) for s in range(21)),
    ("ps4-1e-4", ["run", PS4, "--realizations", "10", "--set", "compaction.dt_s=1e-4"]),
    ("frenning-assembly", ["run", "configs/frenning-assembly.toml"]),
    ("smoke-eta0", ["run", SMOKE, "--realizations", "20", "--set", "materials.binder_viscosity_MPa_s=0.0"]),
    ("smoke-eta1e3", ["run", SMOKE, "--realizations", "20", "--set", "materials.binder_viscosity_MPa_s=1e3"]),
    ("smoke-dt1e-2", ["run", SMOKE, "--realizations", "20", "--set", "compaction.dt_s=1e-2"]),
    ("smoke-porosity0.5", ["run", SMOKE, "--realizations", "20", "--set", "packing.target_porosity=0.5"]),
    ("pervious-pc025", ["run", "configs/pervious-pc025.toml", "--realizations", "10", "--set", "compaction.dt_s=0.05"]),
    ("pervious-pc030", ["run", "configs/pervious-pc030.toml", "--realizations", "10", "--set", "compaction.dt_s=0.05"]),
]  # fmt: skip
JANSSEN = "configs/janssen.toml"
FRENNING_PAIR = "configs/frenning-pair.toml"


def _run(config: str, n: int, *sets: str) -> list[str]:
    return ["run", config, "--realizations", str(n), *(a for s in sets for a in ("--set", s))]


# --extra: cases the issue does not list (other wall laws, mu, column sizes, steps), a few
# realizations each
EXTRA: list[tuple[str, list[str]]] = [
    ("x-smoke-side-mu0.3-floor-fixed", _run(SMOKE, 8, "walls.side=friction", "walls.side_friction=0.3", "walls.floor=fixed")),
    ("x-smoke-all-mu0.8", _run(SMOKE, 8, "walls.side=friction", "walls.side_friction=0.8", "walls.floor=friction",
                               "walls.floor_friction=0.8", "walls.piston=friction", "walls.piston_friction=0.8")),
    ("x-smoke-adaptive", _run(SMOKE, 8, "compaction.adaptive=true", "compaction.dt_max_s=1e-2")),
    ("x-smoke-selfweight-side-mu0.5", _run(SMOKE, 8, "compaction.self_weight=true", "walls.side=friction",
                                           "walls.side_friction=0.5")),
    ("x-smoke-dt5e-3", _run(SMOKE, 8, "compaction.dt_s=5e-3")),
    ("x-smoke-porosity0.45-eta10", _run(SMOKE, 8, "packing.target_porosity=0.45", "materials.binder_viscosity_MPa_s=10.0")),
    ("x-smoke-binder0.6", _run(SMOKE, 8, "binder.thickness_ratio=0.6")),
    ("x-smoke-side-fixed-moving", _run(SMOKE, 8, "walls.side=fixed", "walls.side_velocity_mm_s=1.0")),
    ("x-janssen-h40-mu0.3", _run(JANSSEN, 8, "scene.height_mm=40.0", "walls.side_friction=0.3")),
    ("x-janssen-h120-mu0.8", _run(JANSSEN, 8, "scene.height_mm=120.0", "walls.side_friction=0.8")),
    ("x-janssen-w30-mu0.1", _run(JANSSEN, 8, "scene.width_mm=30.0", "walls.side_friction=0.1")),
    ("x-ps4-2e-3", _run(PS4, 4, "compaction.dt_s=2e-3")),
    ("x-ps4-5e-4-fixed-walls", _run(PS4, 4, "compaction.dt_s=5e-4", "walls.side=fixed", "walls.floor=fixed",
                                    "walls.piston=fixed")),
    ("x-ps4-adaptive-side-mu0.5", _run(PS4, 4, "compaction.adaptive=true", "compaction.dt_s=1e-4",
                                       "walls.side=friction", "walls.side_friction=0.5")),
    ("x-frenning-pair", _run(FRENNING_PAIR, 4)),
]  # fmt: skip


def check(out: Path) -> tuple[int, int, str]:
    """(clean realizations, realizations, the first reason one is not clean) of one output."""
    from ensemble.config import load_config

    if not (out / "runs.parquet").exists():
        return 0, 0, "no runs.parquet"
    cfg = load_config(out / "config.toml")
    runs = pd.read_parquet(out / "runs.parquet")
    steps = pd.read_parquet(out / "steps.parquet") if (out / "steps.parquet").exists() else pd.DataFrame()
    snaps = pd.read_parquet(out / "snapshots.parquet") if (out / "snapshots.parquet").exists() else None
    stroke = cfg.compaction.displacement_mm / cfg.scene.height_mm
    bare = cfg.binder.thickness_ratio == 0.0 and not cfg.binder.fully_deformable
    clean, first = 0, ""
    for _, run in runs.iterrows():
        r = run.realization
        why = ""
        if run.status != "ok" and not (bare and run.status == "jammed"):
            why = f"status {run.status}: {run.error}"
        elif run.status == "ok" and abs(run.final_compaction_degree - stroke) > 1e-9:
            why = f"ended at {run.final_compaction_degree:.6f} of a {stroke:.6f} stroke"
        elif not run.max_residual <= cfg.compaction.tolerance:
            why = f"max residual {run.max_residual:.3g} above {cfg.compaction.tolerance:g}"
        else:
            mine = steps[steps.realization == r].select_dtypes("number")
            if mine.empty:
                why = "no steps"
            elif not np.isfinite(mine.to_numpy(dtype=float)).all():
                why = "a number of steps.parquet is not finite"
            elif snaps is not None:
                why = _lost(snaps[snaps.realization == r], cfg)
        if why:
            first = first or f"realization {r}: {why}"
        else:
            clean += 1
    return clean, len(runs), first


def _lost(snaps: pd.DataFrame, cfg) -> str:
    """The run's own containment test (ensemble.compaction._outside) on the last snapshot, in the
    box as tall as the scene (the piston is lower: inside the box is the least to ask)."""
    from ensemble.compaction import _outside

    parts = snaps[snaps.kind == "particle"] if "kind" in snaps else snaps
    if parts.empty:
        return ""
    last = parts[parts.snapshot == parts.snapshot.max()]
    rp = last.r_mm.to_numpy()
    pos = last[["x_mm", "y_mm"]].to_numpy()
    return _outside(pos, rp, cfg.scene.width_mm, cfg.scene.height_mm, float(np.mean(rp)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "zero-failure")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--only", default=None, help=f"comma-separated items (default: all): {', '.join(n for n, _ in ITEMS)}")
    ap.add_argument("--check-only", action="store_true", help="check the outputs in --out, run nothing")
    ap.add_argument("--extra", action="store_true", help="also the cases the issue does not list (x-...)")
    args = ap.parse_args()
    items = ITEMS + (EXTRA if args.extra else [])
    names = [n for n, _ in ITEMS]
    only = names if args.only is None else [w.strip() for w in args.only.split(",") if w.strip() and w.strip() != "none"]
    if args.extra:
        names += [n for n, _ in EXTRA]
        only += [n for n, _ in EXTRA]
    unknown = sorted(set(only) - set(names))
    if unknown:
        ap.error(f"--only: unknown item(s) {', '.join(unknown)}; choose from {', '.join(names)}")
    rows = []
    for name, cmd in items:
        if name not in only:
            continue
        out = args.out / name
        wall = float("nan")
        if not args.check_only:
            extra = ["--jobs", str(args.jobs)] if cmd[0] == "run" else ["--no-progress"]
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-c", "from ensemble.cli import main; main()", *cmd,
                                   "--out", str(out), *extra], cwd=ROOT, capture_output=True, text=True)  # fmt: skip
            wall = time.perf_counter() - t0
            if proc.returncode == 2:  # bad input: nothing to check
                rows.append((name, 0, 0, proc.stderr.strip().splitlines()[-1], wall))
                continue
        clean, n, why = check(out)
        rows.append((name, clean, n, why, wall))
        print(f"{name}: {clean}/{n} clean{'; ' + why if why else ''}", flush=True)
    print("\n| item | clean | wall [s] | first not clean |\n|---|---|---|---|")
    for name, clean, n, why, wall in rows:
        print(f"| {name} | {clean}/{n} | {wall:.0f} | {why or '-'} |")
    sys.exit(0 if rows and all(c == n and n > 0 for _, c, n, _, _ in rows) else 1)


if __name__ == "__main__":
    main()
