"""Load control (``[loading] mode = "load"``; docs/model.md, Load control): the piston as a plate
under a force schedule, its position one more unknown of the Newton solve."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from ensemble.cli import main
from ensemble.compaction import compact, load_levels_N
from ensemble.config import ConfigError, load_config
from ensemble.errors import SimulationError
from ensemble.packing import pack
from ensemble.particles import Packing
from kernels.contact import effective_binder_area

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "smoke.toml"

# the Kelvin-Voigt pair: paste E and eta of section 6, total radius 1 mm, binder 0.2 mm
E_MPA, ETA_MPA_S, RP, RC, DELTA0 = 50.0, 25.0, 1.0, 0.8, 0.02


def _pair_config(h, dt_s, load_N, **over):
    return load_config(SMOKE, {
        "scene.width_mm": 2 * RP, "scene.height_mm": h, "grading.diameters_mm": [2 * RC],
        "grading.fractions": [1.0], "materials.binder_E_MPa": E_MPA,
        "materials.binder_viscosity_MPa_s": ETA_MPA_S, "compaction.dt_s": dt_s,
        "compaction.tolerance": 1e-10, "compaction.displacement_mm": 1.0,
        "output.snapshots_at": [], "output.record_every": 1e-4, "loading.mode": "load",
        "loading.loads_N": [load_N], "loading.ramp_s": 0.0, "loading.hold_s": 5.0,
        "loading.settle_rate_mm_s": 0.0, **over,
    })  # fmt: skip


def _pair():
    """Two disks stacked in a box one disk wide (the side walls hold them laterally), their binder
    layers overlapping by DELTA0; the lower one on the floor, the plate on the upper one."""
    s = 2 * RP
    y = np.array([RP, RP + s - DELTA0])
    h = float(y[1] + RP)
    return Packing(np.full(2, RP), y, np.full(2, RC), np.full(2, RP), s, h), h


def test_a_kelvin_voigt_pair_under_a_constant_force_creeps_as_its_law_says():
    """A step load F on the pair: the binder bar carries F, ``A(d) (E delta + eta delta') / S = F``
    (Eq. 11-13, S = 2 Rp, delta = S - d, A the effective binder area of the redistribution), so
    ``delta' = (S F / A(S - delta) - E delta) / eta``: the implemented law's creep, separable, with
    the closed form ``t(delta) = int eta dx / (S F / A(S - x) - E x)`` (by quadrature, checked
    against scipy's integration of the ODE to 1e-11, which gives delta(t)). F is set so that the creep ends at
    delta = 0.1 mm: ``A(S - 0.1) E 0.1 / S = F``.

    Bounds. The time stepping is backward Euler (the dashpot rate of Eq. 8 over the step), first
    order: its error halves with the step (asserted: ratio 2 within 10 %); its Richardson
    extrapolate ``2 u(dt/2) - u(dt)`` is second order and must match to 1e-3 of the creep (measured
    2e-4); the creep's end, an equilibrium, to 1e-5 (the Newton tolerance 1e-10 and the virtual
    bar's kv = 2e-3 N/mm against a binder stiffness of ~20 N/mm give < 1e-6)."""
    packing, h = _pair()
    s = 2 * RP
    delta_inf = 0.1
    force = effective_binder_area(s - delta_inf, RP, RP)[0] * E_MPA * delta_inf / s
    runs = {}
    for dt in (5e-3, 2.5e-3):
        steps = compact(_pair_config(h, dt, force), packing).steps
        # the plate carries the schedule's force at every record
        np.testing.assert_allclose(steps.piston_force_N, force, rtol=1e-8)
        np.testing.assert_allclose(steps.applied_force_N, force, rtol=0, atol=0)
        runs[dt] = steps.set_index("time_s").piston_displacement_mm

    def rhs(t, d):
        return [(s * force / effective_binder_area(s - d[0], RP, RP)[0] - E_MPA * d[0]) / ETA_MPA_S]

    common = runs[5e-3].index.intersection(runs[2.5e-3].index)
    assert len(common) > 20
    t = common.to_numpy()
    ode = solve_ivp(rhs, (0.0, t[-1]), [DELTA0], t_eval=t, rtol=1e-11, atol=1e-14, method="Radau")
    ref = ode.y[0] - DELTA0  # the plate's travel
    # the reference against the separable ODE's closed form t(delta) = int eta / (S F / A - E x) dx
    k = len(t) // 2
    t_of_delta = quad(lambda x: 1.0 / rhs(0.0, [x])[0], DELTA0, ode.y[0][k], epsabs=0, epsrel=1e-12)[0]
    assert t_of_delta == pytest.approx(t[k], rel=1e-7)
    amplitude = delta_inf - DELTA0
    err = {dt: np.abs(runs[dt].loc[common].to_numpy() - ref).max() / amplitude for dt in runs}
    assert 0.001 < err[5e-3] < 0.05  # a first-order scheme at tau/100: visibly not exact
    assert err[5e-3] / err[2.5e-3] == pytest.approx(2.0, rel=0.1)
    extrapolated = 2 * runs[2.5e-3].loc[common].to_numpy() - runs[5e-3].loc[common].to_numpy()
    assert np.abs(extrapolated - ref).max() / amplitude < 1e-3
    # twenty times the final relaxation time (0.25 s) after the load: at rest on the equilibrium
    assert runs[2.5e-3].iloc[-1] == pytest.approx(amplitude, rel=1e-5)
    assert brentq(lambda d: effective_binder_area(s - d, RP, RP)[0] * E_MPA * d / s - force, 1e-3, 0.3) == (
        pytest.approx(delta_inf, rel=1e-9)
    )


def test_replaying_the_piston_force_of_a_displacement_run_gives_back_its_displacements():
    """The smoke scene driven by displacement (100 steps of 0.06 mm, a record each step), then the
    same packing under a load schedule that is its piston force history: one level per step,
    ramped over the step and not held (``hold_s = 0``). The load-controlled plate must land where
    the piston was.

    Bound: 2e-3 mm, 1/30 of a piston step. Measured: below 5e-6 mm for 88 steps, then 8e-4 mm from
    step 89 on, the same with a Newton tolerance of 1e-7 as of 1e-4: not the solver tolerance but
    the path of the solve (bar types frozen after 4 iterations, virtual bars that anchor at each
    step's start) picking a neighbouring equilibrium of the same force, 1 % apart in the side
    walls' reaction."""
    over = {"output.record_every": 0.0005, "output.snapshots_at": []}
    cfg = load_config(SMOKE, over)
    packing = pack(cfg, np.random.default_rng(0))
    driven = compact(cfg, packing).steps
    dt = float(driven.time_s.iloc[0])
    assert len(driven) == 100 and np.allclose(np.diff(driven.time_s), dt)
    force = driven.top_reaction_N.to_numpy()
    assert force.min() > 0.0  # the piston is on the packing from the first step
    replay = load_config(SMOKE, {
        **over, "loading.mode": "load", "loading.loads_N": force.tolist(), "loading.ramp_s": dt,
        "loading.hold_s": 0.0, "compaction.displacement_mm": 19.0,
        "compaction.velocity_mm_s": 300.0,  # the plate's speed limit far above the piston's
    })  # fmt: skip
    loaded = compact(replay, packing).steps
    held = loaded[loaded.event == "held"]
    assert len(held) == len(driven)
    np.testing.assert_allclose(held.time_s.to_numpy(), driven.time_s.to_numpy(), rtol=1e-12)
    np.testing.assert_allclose(held.piston_force_N.to_numpy(), force, rtol=1e-6)
    diff = held.piston_displacement_mm.to_numpy() - driven.displacement_mm.to_numpy()
    assert np.abs(diff).max() < 2e-3


def test_a_smaller_load_unloads_the_pair_and_the_plate_rises():
    """The pair loaded to the equilibrium overlap 0.1 mm, then to that of 0.05 mm, each ramped over
    0.2 s and held until the plate moves slower than 1e-5 mm/s: the second hold is an unloading,
    the Kelvin-Voigt spring pushes the plate back up, and each held state is the elastic
    equilibrium of its load, ``A(S - delta) E delta / S = F`` (bound 1e-4 of delta: the settle
    rate times the last relaxation time, 1e-5 mm/s x 0.25 s, is 2.5e-6 mm)."""
    packing, h = _pair()
    s = 2 * RP

    def load(delta):
        return effective_binder_area(s - delta, RP, RP)[0] * E_MPA * delta / s

    cfg = _pair_config(h, 5e-3, 0.0, **{
        "loading.loads_N": [load(0.1), load(0.05)], "loading.ramp_s": 0.2, "loading.hold_s": 20.0,
        "loading.settle_rate_mm_s": 1e-5, "compaction.adaptive": True, "compaction.dt_max_s": 0.5,
    })  # fmt: skip
    res = compact(cfg, packing)
    held = res.summary["held_compaction_degree"]
    np.testing.assert_allclose(np.array(held) * h + DELTA0, [0.1, 0.05], rtol=1e-4)
    steps = res.steps
    second = steps[steps.load_level == 2]
    assert second.piston_displacement_mm.iloc[-1] < second.piston_displacement_mm.iloc[0]
    np.testing.assert_allclose(res.summary["held_piston_force_N"], [load(0.1), load(0.05)], rtol=1e-8)
    assert max(res.summary["held_time_s"]) < 2 * 20.0  # both holds ended by settling


def test_load_levels_from_kilograms_and_a_circular_piston():
    """80 kg with g = 9.81 m/s^2 on a 100 mm piston: 0.0999 MPa, put on the model's 100 x 8.1 mm
    piston face as 80.9 N."""
    cfg = load_config(SMOKE, {
        "scene.width_mm": 100.0, "scene.height_mm": 100.0, "scene.depth_mm": 8.1,
        "loading.loads_kg": [40.0, 80.0], "loading.piston_diameter_mm": 100.0,
    })  # fmt: skip
    f = load_levels_N(cfg)
    p = 80 * 9.81 / (np.pi * 50.0**2)
    assert p == pytest.approx(0.0999, abs=1e-4)
    np.testing.assert_allclose(f, [p * 810.0 / 2, p * 810.0], rtol=1e-12)


@pytest.mark.parametrize(
    ("over", "key", "words"),
    [
        ({"loading.loads_N": [1.0, -1.0]}, "loading.loads_N[1]", "negative"),
        ({"loading.loads_kg": [1.0], "loading.loads_N": [2.0]}, "loading.loads_kg", "not both"),
        ({"loading.piston_diameter_mm": 25.0}, "loading.piston_diameter_mm", "wider than the box"),
        ({"loading.piston_diameter_mm": 10.0}, "loading.piston_diameter_mm", "narrower"),
        ({"loading.mode": "force"}, "loading.mode", "must be one of"),
        ({"loading.loads_N": []}, "loading.loads_N", "must list the loads"),
        ({"loading.hold_s": -1.0}, "loading.hold_s", "negative"),
    ],
)
def test_bad_loading_keys_are_refused_naming_the_key(over, key, words):
    with pytest.raises(ConfigError) as e:
        load_config(SMOKE, {"loading.mode": "load", "loading.loads_N": [0.001], **over})
    assert e.value.key == key and words in str(e.value)
    result = CliRunner().invoke(main, ["check", str(SMOKE), "--set", "loading.mode=load",
                                       *[a for k, v in over.items() for a in ("--set", f"{k}={v!r}".replace("'", '"'))]])  # fmt: skip
    assert result.exit_code == 2 and key in result.output


def test_a_load_past_the_travel_allowed_stops_with_a_message_not_a_hang():
    """A load the soft smoke packing carries only past 2 mm of travel, with 1 mm allowed: the run
    stops at the step that passes it, naming the load and the key to change. On its way the plate
    never went faster than its speed limit, compaction.velocity_mm_s (10 mm/s here): the packing
    does not carry the load, so the plate is lowered at that speed."""
    cfg = load_config(SMOKE, {
        "output.snapshots_at": [], "loading.mode": "load", "loading.loads_N": [0.05],
        "loading.ramp_s": 0.01, "loading.hold_s": 1.0, "compaction.displacement_mm": 1.0,
        "compaction.adaptive": True, "compaction.dt_max_s": 0.01, "compaction.velocity_mm_s": 10.0,
    })  # fmt: skip
    with pytest.raises(SimulationError) as e:
        compact(cfg, pack(cfg, np.random.default_rng(0)))
    msg = str(e.value)
    assert "drove the piston past compaction.displacement_mm = 1 mm" in msg and "0.05 N" in msg
    steps = e.value.steps
    assert steps is not None and len(steps) > 3
    speed = np.diff(steps.piston_displacement_mm.to_numpy()[1:]) / np.diff(steps.time_s.to_numpy()[1:])
    assert speed.max() <= 10.0 * (1 + 1e-9)  # the first row holds the seat on the packing
    assert speed.max() >= 10.0 * (1 - 1e-9)  # and the limit was reached: the load is not carried
    assert e.value.summary["capped_steps"] > 0


def test_a_load_the_cores_cannot_bear_stops_with_a_message():
    """Bare cores of a soft surficial stiffness (ks = 1e-3 MPa/mm) under 1 N: the core overlap
    passes a quarter of the smallest core radius, where the small-overlap law of Eq. 9-10 ends."""
    cfg = load_config(SMOKE, {
        "output.snapshots_at": [], "loading.mode": "load", "loading.loads_N": [1.0],
        "loading.ramp_s": 0.02, "loading.hold_s": 0.1, "compaction.adaptive": True,
        "compaction.dt_max_s": 0.01, "materials.core_stiffness_MPa_per_mm": 1e-3,
        "compaction.displacement_mm": 15.0, "compaction.velocity_mm_s": 1000.0,
    })  # fmt: skip
    with pytest.raises(SimulationError) as e:
        compact(cfg, pack(cfg, np.random.default_rng(0)))
    assert "more than the cores can bear" in str(e.value)


def test_load_control_tables_from_the_cli(tmp_path):
    """``ensemble run`` under load control: the creep columns in steps.parquet, the held states in
    runs.parquet and holds.parquet, and the figures of ``ensemble plot``."""
    out = tmp_path / "ld"
    args = ["run", str(SMOKE), "--realizations", "2", "--out", str(out),
            "--set", "loading.mode=load", "--set", "loading.loads_N=[0.001, 0.002]",
            "--set", "loading.ramp_s=0.01", "--set", "loading.hold_s=0.03",
            "--set", "compaction.adaptive=true", "--set", "compaction.dt_max_s=0.01"]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    steps = pd.read_parquet(out / "steps.parquet")
    for col in ("time_s", "piston_displacement_mm", "piston_force_N", "applied_force_N", "compaction_degree"):
        assert steps[col].notna().all()
    runs = pd.read_parquet(out / "runs.parquet")
    assert all(len(v) == 2 for v in runs.held_compaction_degree)
    holds = pd.read_parquet(out / "holds.parquet")
    assert list(holds.load_N) == [0.001, 0.002] and (holds.n == 2).all()
    per_run = np.array(runs.held_compaction_degree.tolist())
    np.testing.assert_allclose(holds.compaction_degree_mean, per_run.mean(axis=0), rtol=1e-12)
    result = CliRunner().invoke(main, ["plot", str(out)])
    assert result.exit_code == 0, result.output
    assert (out / "figures" / "creep.png").exists() and (out / "figures" / "stress-strain.png").exists()


def test_load_control_with_coulomb_walls_carries_the_load_at_each_hold():
    """Friction on the side walls (mu 0.3) and on the plate (mu 0.5): the sliding contacts' Coulomb
    forces follow normal reactions that the plate moves, a column of the non-symmetric tangent
    (docs/model.md, Load control). The solves converge (without that column the Newton solve of
    this run stalled at a relative residual of 1.2e-4 with corrections of 1e-11), and at the end of
    each hold the plate carries the load to the Newton tolerance."""
    cfg = load_config(SMOKE, {
        "output.snapshots_at": [], "loading.mode": "load", "loading.loads_N": [0.001, 0.002],
        "loading.ramp_s": 0.01, "loading.hold_s": 0.05, "compaction.adaptive": True,
        "compaction.dt_max_s": 0.01, "walls.side": "friction", "walls.side_friction": 0.3,
        "walls.piston": "friction", "walls.piston_friction": 0.5,
    })  # fmt: skip
    res = compact(cfg, pack(cfg, np.random.default_rng(0)))
    np.testing.assert_allclose(res.summary["held_piston_force_N"], [0.001, 0.002], rtol=1e-3)
    steps = res.steps
    assert steps.piston_shear_N.abs().max() > 0.0 and steps.left_wall_shear_N.abs().max() > 0.0


def test_the_study_refuses_load_control_naming_why():
    """``ensemble study`` measures the error of displacement control's compaction-degree curves;
    under load control its advice would not be about the held states: refused (exit 2)."""
    result = CliRunner().invoke(main, ["study", str(SMOKE), "--set", "loading.mode=load",
                                       "--set", "loading.loads_N=[0.001]"])  # fmt: skip
    assert result.exit_code == 2 and "held states" in result.output
