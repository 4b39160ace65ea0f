"""Typed scene configuration: TOML in, frozen dataclasses out, every bad value named.

The schema is the contract users rely on (README, Scenes; docs/README-ensemble.md). Every key that carries a unit
has it as a suffix. Loading never raises anything but :class:`ConfigError`, whose message names the
dotted key and the offending value, so that the command line can print one line and exit with 2.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import tomli_w

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as a package
    import tomli as tomllib

__all__ = [
    "Config",
    "ConfigError",
    "load_config",
    "config_from_dict",
    "apply_overrides",
    "parse_override",
    "expand_sweep",
    "config_to_dict",
    "config_hash",
]


# The incremental lattice (section 2.2.2) keeps each bar's start direction within a step, so a
# piston step must stay well below the particle size; beyond this fraction of the smallest radius
# the step is refused (the error of coarser steps is measured by ``ensemble study``).
MAX_STEP_RADIUS = 0.5


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""

    def __init__(self, key: str, value: Any, message: str):
        self.key = key
        self.value = value
        self.reason = message
        super().__init__(f"{key} = {value!r}: {message}")


# ---------------------------------------------------------------------------------------------
# Schema
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SceneConfig:
    name: str = "scene"
    width_mm: float = 60.0
    height_mm: float = 60.0
    depth_mm: float = 60.0


@dataclass(frozen=True)
class GradingConfig:
    diameters_mm: tuple[float, ...] = (10.0, 7.5, 5.0, 2.5)
    fractions: tuple[float, ...] = (0.10, 0.30, 0.40, 0.20)


@dataclass(frozen=True)
class BinderConfig:
    """Binder layer: either ``thickness_ratio`` (t / Ric) or the pair of volume fractions.

    With ``core_fraction`` and ``binder_fraction`` (paper section 4: 54 % core, 19.5 % binder), the 2D
    thickness follows from equal *area* ratios: (Rp / Ric)^2 = 1 + binder / core (docs/model.md).

    ``fully_deformable = true`` (paper section 5: soft particles with no rigid core) makes the grading
    diameters the *total* particle diameters, ``Rp = d / 2`` and ``Ric = 0``: the whole particle is
    binder. It excludes ``thickness_ratio`` and the volume fractions; ``ratio`` (t / Ric) is then
    infinite.
    """

    thickness_ratio: float | None = None
    core_fraction: float | None = None
    binder_fraction: float | None = None
    fully_deformable: bool = False

    @property
    def ratio(self) -> float:
        if self.fully_deformable:
            return math.inf
        if self.thickness_ratio is not None:
            return self.thickness_ratio
        if self.core_fraction is not None and self.binder_fraction is not None:
            return math.sqrt(1.0 + self.binder_fraction / self.core_fraction) - 1.0
        return 0.0


@dataclass(frozen=True)
class MaterialsConfig:
    core_density_kg_m3: float = 2600.0
    binder_density_kg_m3: float = 2000.0
    core_stiffness_MPa_per_mm: float = 65.0
    binder_E_MPa: float = 2e-4
    binder_viscosity_MPa_s: float = 1.74e-3
    virtual_stiffness_N_per_mm: float = 2e-3
    hertz_modulus_MPa: float = 10.0
    wall_tensile_strength_N: float = 0.0


@dataclass(frozen=True)
class PackingConfig:
    target_porosity: float | None = None
    sphericity: float | None = None  # German's correction; None = circular aggregates, no work
    fill_factor: float = 1.6  # particles dropped until the bed passes height_mm * fill_factor cap
    max_removal_attempts: int = 20000
    max_falls: int = 10  # falls tried when the porosity correction of one gets stuck


@dataclass(frozen=True)
class CompactionConfig:
    displacement_mm: float = 10.0
    velocity_mm_s: float = 100.0 / 60.0
    dt_s: float = 1e-5
    bar_cutoff: float = 1.5
    cutoff_growth: float = 1.25  # factor on bar_cutoff at each retriangulation of a singular step
    tolerance: float = 1e-4
    max_newton_iterations: int = 50
    max_retriangulations: int = 3
    self_weight: bool = False
    gravity_ramp_s: float = 0.0  # the self-weight grows linearly from 0 over this time (0: at once)
    core_overlap_tolerance: float = 0.01  # fraction of Ric_i + Ric_j before a push-apart
    max_verification_loops: int = 20
    # cut-back: a step that cannot be completed is retried in halves, down to this share of dt_s
    min_substep_ratio: float = 1.0 / 1024.0
    # a particle whose kept bars leave it braced below this (lambda_min of sum n n^T over the bar
    # count; 0.5 for bars in every direction) keeps all its Delaunay edges as virtual bars; 0: never
    # (the default: it moves paper-section4's means by up to 2.9 standard errors, docs/model.md)
    min_bracing: float = 0.0
    # error-controlled steps (docs/model.md): from dt_s, each step set by its local error estimate
    # (step_tolerance, a share of the particle radius), never longer than dt_max_s nor shorter
    # than min_substep_ratio x dt_s; false: fixed steps of dt_s
    adaptive: bool = False
    step_tolerance: float = 1e-3
    dt_max_s: float = 1e-3
    # from this many degrees of freedom (2 a particle) the tangent is factored as a sparse L D L^T in
    # a minimum-degree order instead of the band (kernels.sparse; docs/performance.md, Scale)
    sparse_min_dof: int = 400
    # with the sparse factor, conjugate-gradient iterations on the factor at hand before the tangent
    # is factored afresh (kernels.stepper, KRYLOV_ETA; 0: a factorisation at each correction)
    krylov_iterations: int = 12


# the contact laws a wall may follow along its plane (kernels.records.WALL_LAWS)
WALL_LAW_NAMES = ("smooth", "fixed", "friction")
# what a Coulomb contact does when its slide goes back within a step (docs/model.md, Wall laws)
SLIDE_REVERSALS = ("hold", "cone")


@dataclass(frozen=True)
class WallsConfig:
    """What the container's surfaces do along their planes (docs/model.md, Wall laws).

    ``smooth``: a roller (the normal only; today's default); ``fixed``: a touching node is held in
    every direction while it touches; ``friction``: Coulomb with the coefficient ``*_friction``,
    and on a sliding contact the viscous drag ``slide_drag_N_s_per_mm`` times its speed (the
    regularised slide; 0: Coulomb's law alone). ``slide_reversal``: a Coulomb contact that slid,
    went back, stuck and is past ``mu N`` again is ``"hold"`` (the default): held for the rest of the
    step (past the cone by what the hold takes, ``max_coulomb_excess_N``), or ``"cone"``: let slide
    to the step's end (its force stays ``mu N``, and it may move back against its slide,
    ``max_coulomb_backslide_mm``). ``side_velocity_mm_s``: both side walls move along their planes
    at this speed (+ upward), carrying their sticking contacts with them (a column whose walls
    slide past it, the way Janssen's friction is fully mobilised: docs/validation.md); it acts only
    on "fixed" and Coulomb side walls.
    """

    side: str = "smooth"
    floor: str = "smooth"
    piston: str = "smooth"
    side_friction: float = 0.0
    floor_friction: float = 0.0
    piston_friction: float = 0.0
    slide_drag_N_s_per_mm: float = 0.0
    slide_reversal: str = "hold"
    side_velocity_mm_s: float = 0.0


# how the piston is driven (docs/model.md, Load control)
LOADING_MODES = ("displacement", "load")


@dataclass(frozen=True)
class LoadingConfig:
    """``displacement``: the piston moves at ``compaction.velocity_mm_s`` (the paper's runs).
    ``load``: the dead-weight test of section 6: the piston is a plate under a schedule of forces,
    each weight applied over ``ramp_s`` and held until the plate moves slower than
    ``settle_rate_mm_s`` or for ``hold_s``; ``compaction.displacement_mm`` is then the largest
    travel allowed, and ``compaction.velocity_mm_s`` the plate's largest speed (a weight lowered
    onto a sample that yields under it: docs/model.md, Load control)."""

    mode: str = "displacement"
    loads_N: tuple[float, ...] = ()  # the total force after each weight is placed
    loads_kg: tuple[float, ...] = ()  # or the total mass, with g = 9.81 m/s^2
    ramp_s: float = 1.0
    hold_s: float = 600.0
    settle_rate_mm_s: float = 1e-4
    # the test's (circular) piston on which the loads act: its pressure is put on the model's
    # piston (width x depth). None: the loads act on the model's piston as they are
    piston_diameter_mm: float | None = None


@dataclass(frozen=True)
class EnsembleConfig:
    realizations: int = 50
    seed: int = 2026


@dataclass(frozen=True)
class OutputConfig:
    record_every: float = 0.001
    snapshots_at: tuple[float, ...] = ()
    # a compaction-degree interval of regular snapshots (a film: ensemble export / animate), from 0
    # and ending with the last step; 0 = none
    snapshot_every: float = 0.0


@dataclass(frozen=True)
class Config:
    scene: SceneConfig = field(default_factory=SceneConfig)
    grading: GradingConfig = field(default_factory=GradingConfig)
    binder: BinderConfig = field(default_factory=BinderConfig)
    materials: MaterialsConfig = field(default_factory=MaterialsConfig)
    packing: PackingConfig = field(default_factory=PackingConfig)
    compaction: CompactionConfig = field(default_factory=CompactionConfig)
    walls: WallsConfig = field(default_factory=WallsConfig)
    loading: LoadingConfig = field(default_factory=LoadingConfig)
    ensemble: EnsembleConfig = field(default_factory=EnsembleConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    sweep: dict[str, list] = field(default_factory=dict)

    def replace(self, **sections: Any) -> Config:
        return dataclasses.replace(self, **sections)


_SECTIONS: dict[str, type] = {
    f.name: f.type for f in dataclasses.fields(Config) if f.name != "sweep"
}
_SECTION_TYPES = get_type_hints(Config)

# Keys that must be strictly positive / non-negative (dotted); checked after types.
_POSITIVE = {
    "compaction.displacement_mm",
    "scene.width_mm",
    "scene.height_mm",
    "scene.depth_mm",
    "materials.core_density_kg_m3",
    "materials.hertz_modulus_MPa",
    "materials.virtual_stiffness_N_per_mm",
    "packing.fill_factor",
    "compaction.velocity_mm_s",
    "compaction.dt_s",
    "compaction.tolerance",
    "compaction.max_newton_iterations",
    "compaction.cutoff_growth",
    "compaction.max_verification_loops",
    "compaction.min_substep_ratio",
    "compaction.step_tolerance",
    "compaction.dt_max_s",
    "ensemble.realizations",
    "output.record_every",
    "packing.max_removal_attempts",
    "packing.max_falls",
}
_NON_NEGATIVE = {
    "materials.binder_density_kg_m3",
    "materials.core_stiffness_MPa_per_mm",
    "materials.binder_E_MPa",
    "materials.binder_viscosity_MPa_s",
    "materials.wall_tensile_strength_N",
    "compaction.max_retriangulations",
    "compaction.core_overlap_tolerance",
    "ensemble.seed",
    "binder.thickness_ratio",
    "binder.core_fraction",
    "binder.binder_fraction",
    "output.snapshot_every",
    "compaction.min_bracing",
    "compaction.gravity_ramp_s",
    "compaction.sparse_min_dof",
    "compaction.krylov_iterations",
    "walls.side_friction",
    "walls.floor_friction",
    "walls.piston_friction",
    "walls.slide_drag_N_s_per_mm",
    "loading.ramp_s",
    "loading.hold_s",
    "loading.settle_rate_mm_s",
}

# Keys added after results were written, left out of the resolved config while at their default:
# the config hash (provenance, and the case key that resume matches parts by) of a scene that does
# not use them stays what it was, so an older run resumes and its tables are written unchanged.
_OMITTED_AT_DEFAULT = {
    ("output", "snapshot_every"): 0.0,
    # a run that needs no cut-back is the same with any floor
    ("compaction", "min_substep_ratio"): 1.0 / 1024.0,
    # a realization whose first fall reaches the target is the same with any number of falls
    ("packing", "max_falls"): 10,
    ("compaction", "min_bracing"): 0.0,
    ("compaction", "gravity_ramp_s"): 0.0,
    # fixed steps are the steps of every run before the adaptive ones
    ("compaction", "adaptive"): False,
    ("compaction", "step_tolerance"): 1e-3,
    ("compaction", "dt_max_s"): 1e-3,
    # the band below it: the factor of every run before (2000 until the conjugate gradients on the
    # kept factor made the sparse path the faster one from ~300 degrees of freedom)
    ("compaction", "sparse_min_dof"): 400,
    ("compaction", "krylov_iterations"): 12,
    # smooth walls are the walls of every run before the wall laws
    ("walls", "side"): "smooth",
    ("walls", "floor"): "smooth",
    ("walls", "piston"): "smooth",
    ("walls", "side_friction"): 0.0,
    ("walls", "floor_friction"): 0.0,
    ("walls", "piston_friction"): 0.0,
    ("walls", "slide_drag_N_s_per_mm"): 0.0,
    # "hold" is the rule of every Coulomb run before the key (a scene without Coulomb walls leaves
    # it out whatever its value, config_to_dict)
    ("walls", "slide_reversal"): "hold",
    # side walls that stand still are the walls of every run before the key (side walls that hold
    # nothing along their planes leave it out whatever its value, config_to_dict)
    ("walls", "side_velocity_mm_s"): 0.0,
    # displacement control is the loading of every run before load control
    ("loading", "mode"): "displacement",
    ("loading", "loads_N"): (),
    ("loading", "loads_kg"): (),
    ("loading", "ramp_s"): 1.0,
    ("loading", "hold_s"): 600.0,
    ("loading", "settle_rate_mm_s"): 1e-4,
}


# ---------------------------------------------------------------------------------------------
# Coercion
# ---------------------------------------------------------------------------------------------
def _coerce(key: str, value: Any, typ: Any) -> Any:
    """Coerce a TOML value to the annotated type, or raise ConfigError naming the key."""
    origin = get_origin(typ)
    args = get_args(typ)
    if origin is not None and type(None) in args:  # Optional[...]
        if value is None:
            return None
        inner = [a for a in args if a is not type(None)][0]
        return _coerce(key, value, inner)
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, value, "must be true or false")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(key, value, "must be a whole number")
        return value
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(key, value, "must be finite")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(key, value, "must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, value, "must be a list")
        return tuple(_coerce(f"{key}[{i}]", v, args[0]) for i, v in enumerate(value))
    raise ConfigError(key, value, f"unsupported type {typ}")  # pragma: no cover


def _build_section(name: str, raw: Any) -> Any:
    cls = _SECTION_TYPES[name]
    if not isinstance(raw, dict):
        raise ConfigError(name, raw, "must be a table")
    hints = get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    for k in raw:
        if k not in known:
            raise ConfigError(
                f"{name}.{k}", raw[k], f"unknown key (known: {', '.join(sorted(known))})"
            )
    kwargs = {k: _coerce(f"{name}.{k}", v, hints[k]) for k, v in raw.items()}
    return cls(**kwargs)


def config_from_dict(raw: dict[str, Any]) -> Config:
    """Build and validate a :class:`Config` from a plain (TOML-shaped) dict."""
    if not isinstance(raw, dict):
        raise ConfigError("<root>", raw, "must be a table")
    for k in raw:
        if k not in _SECTION_TYPES:
            raise ConfigError(k, raw[k], f"unknown section (known: {', '.join(_SECTION_TYPES)})")
    sections = {name: _build_section(name, raw[name]) for name in _SECTIONS if name in raw}
    sweep = raw.get("sweep", {})
    if not isinstance(sweep, dict):
        raise ConfigError("sweep", sweep, "must be a table of dotted keys to lists")
    cfg = Config(**sections, sweep={})
    checked = {}
    for key, values in sweep.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"sweep.{key}", values, "must be a non-empty list of values")
        if key.startswith("sweep.") or key.split(".")[0] not in _SECTIONS:
            raise ConfigError(f"sweep.{key}", values, "must name a dotted key such as binder.thickness_ratio")
        for v in values:  # every point must be a valid config
            validate(apply_overrides(cfg, {key: v}))
        checked[key] = list(values)
    cfg = dataclasses.replace(cfg, sweep=checked)
    validate(cfg)
    return cfg


def validate(cfg: Config) -> Config:
    """Range and consistency checks; raise ConfigError naming the first bad key."""
    flat = _flatten(config_to_dict(cfg, with_sweep=False))
    for key in _POSITIVE:
        v = flat.get(key)
        if v is not None and not v > 0:
            raise ConfigError(key, v, "must be positive")
    for key in _NON_NEGATIVE:
        v = flat.get(key)
        if v is not None and v < 0:
            raise ConfigError(key, v, "must not be negative")
    g = cfg.grading
    if len(g.diameters_mm) == 0:
        raise ConfigError("grading.diameters_mm", list(g.diameters_mm), "must list at least one diameter")
    if len(g.diameters_mm) != len(g.fractions):
        raise ConfigError(
            "grading.fractions",
            list(g.fractions),
            f"must have one fraction per diameter ({len(g.diameters_mm)})",
        )
    for i, d in enumerate(g.diameters_mm):
        if not d > 0:
            raise ConfigError(f"grading.diameters_mm[{i}]", d, "must be positive")
    for i, f in enumerate(g.fractions):
        if f < 0:
            raise ConfigError(f"grading.fractions[{i}]", f, "must not be negative")
    if abs(sum(g.fractions) - 1.0) > 1e-6:
        raise ConfigError("grading.fractions", list(g.fractions), f"must sum to 1 (sum is {sum(g.fractions):.6g})")
    b = cfg.binder
    if b.thickness_ratio is not None and (b.core_fraction is not None or b.binder_fraction is not None):
        raise ConfigError(
            "binder.thickness_ratio", b.thickness_ratio, "give either thickness_ratio or core_fraction + binder_fraction, not both"
        )
    if (b.core_fraction is None) != (b.binder_fraction is None):
        key = "binder.core_fraction" if b.core_fraction is None else "binder.binder_fraction"
        raise ConfigError(key, None, "core_fraction and binder_fraction go together")
    if b.core_fraction is not None and not b.core_fraction > 0:
        raise ConfigError("binder.core_fraction", b.core_fraction, "must be positive")
    if b.fully_deformable and (
        b.thickness_ratio is not None or b.core_fraction is not None or b.binder_fraction is not None
    ):
        raise ConfigError(
            "binder.fully_deformable", True,
            "a fully deformable particle has no core: give no thickness_ratio, core_fraction or "
            "binder_fraction with it",
        )
    p = cfg.packing
    if p.target_porosity is not None and not (0.0 <= p.target_porosity < 1.0):
        raise ConfigError("packing.target_porosity", p.target_porosity, "must lie in [0, 1)")
    if p.sphericity is not None and not (0.0 < p.sphericity <= 1.0):
        raise ConfigError("packing.sphericity", p.sphericity, "must lie in (0, 1]")
    s = cfg.scene
    largest = max(g.diameters_mm) * (1.0 if b.fully_deformable else 1.0 + b.ratio)
    if s.width_mm < largest:
        raise ConfigError(
            "scene.width_mm", s.width_mm, f"box narrower than the largest particle ({largest:.4g} mm)"
        )
    if s.height_mm < largest:
        raise ConfigError(
            "scene.height_mm", s.height_mm, f"box lower than the largest particle ({largest:.4g} mm)"
        )
    c = cfg.compaction
    if c.displacement_mm >= s.height_mm:
        raise ConfigError("compaction.displacement_mm", c.displacement_mm, f"must be below scene.height_mm ({s.height_mm})")
    # the smallest particle radius the grading can make (design: Rp = Ric (1 + t/Ric))
    rmin = min(g.diameters_mm) / 2.0 * (1.0 if b.fully_deformable else 1.0 + b.ratio)
    n_steps = max(1, int(round(c.displacement_mm / (c.velocity_mm_s * c.dt_s))))
    dz = c.displacement_mm / n_steps
    driven = cfg.loading.mode != "load"  # load control: no piston step (the plate is solved for)
    if driven and dz > MAX_STEP_RADIUS * rmin:
        raise ConfigError(
            "compaction.dt_s",
            c.dt_s,
            f"the piston step v dt = {dz:.4g} mm exceeds {MAX_STEP_RADIUS:g} x the smallest "
            f"particle radius ({rmin:.4g} mm), too coarse for the incremental lattice; at "
            f"velocity_mm_s = {c.velocity_mm_s:g} use dt_s <= {MAX_STEP_RADIUS * rmin / c.velocity_mm_s:.3g}",
        )
    if c.adaptive:
        if not c.step_tolerance < 1.0:
            raise ConfigError(
                "compaction.step_tolerance", c.step_tolerance,
                "must be below 1 (the local error allowed a step, a share of the particle radius)",
            )  # fmt: skip
        if not c.step_tolerance > c.tolerance:
            raise ConfigError(
                "compaction.step_tolerance", c.step_tolerance,
                f"must be above compaction.tolerance ({c.tolerance:g}): Newton leaves errors of "
                "that relative size in the increments the error estimate compares",
            )  # fmt: skip
        if not c.dt_max_s >= c.dt_s:
            raise ConfigError(
                "compaction.dt_max_s", c.dt_max_s,
                f"must be at least compaction.dt_s ({c.dt_s:g}), the first step of the adaptive "
                f"control (dt_max_s defaults to {CompactionConfig.dt_max_s:g}): set "
                f"compaction.dt_max_s to {c.dt_s:g} or more, or compaction.dt_s to "
                f"{c.dt_max_s:g} or less",
            )  # fmt: skip
        if driven and c.velocity_mm_s * c.dt_max_s > MAX_STEP_RADIUS * rmin:
            raise ConfigError(
                "compaction.dt_max_s", c.dt_max_s,
                f"the largest piston step v dt_max = {c.velocity_mm_s * c.dt_max_s:.4g} mm exceeds "
                f"{MAX_STEP_RADIUS:g} x the smallest particle radius ({rmin:.4g} mm); at "
                f"velocity_mm_s = {c.velocity_mm_s:g} use dt_max_s <= "
                f"{MAX_STEP_RADIUS * rmin / c.velocity_mm_s:.3g}",
            )  # fmt: skip
    if not c.bar_cutoff >= 1.0:
        raise ConfigError("compaction.bar_cutoff", c.bar_cutoff, "must be at least 1 (bars shorter than touching are kept)")
    if not c.cutoff_growth > 1.0:
        raise ConfigError("compaction.cutoff_growth", c.cutoff_growth, "must be above 1")
    if not c.tolerance < 1.0:
        raise ConfigError("compaction.tolerance", c.tolerance, "must be below 1 (a relative error)")
    if not c.min_substep_ratio <= 1.0:
        raise ConfigError(
            "compaction.min_substep_ratio", c.min_substep_ratio,
            "must be at most 1 (the smallest sub-step as a share of dt_s, e.g. 1/1024)",
        )  # fmt: skip
    if not c.min_bracing < 0.5:
        raise ConfigError(
            "compaction.min_bracing", c.min_bracing,
            "must be below 0.5 (the bracing of bars in every direction); 0 turns it off",
        )  # fmt: skip
    w = cfg.walls
    for surface in ("side", "floor", "piston"):
        law = getattr(w, surface)
        if law not in WALL_LAW_NAMES:
            raise ConfigError(f"walls.{surface}", law, f"must be one of {', '.join(map(repr, WALL_LAW_NAMES))}")
    if w.slide_reversal not in SLIDE_REVERSALS:
        raise ConfigError("walls.slide_reversal", w.slide_reversal,
                          f"must be one of {', '.join(map(repr, SLIDE_REVERSALS))}")  # fmt: skip
    _validate_loading(cfg)
    o = cfg.output
    for i, x in enumerate(o.snapshots_at):
        if not 0.0 <= x <= 1.0:
            raise ConfigError(f"output.snapshots_at[{i}]", x, "must be a compaction degree in [0, 1]")
    if not o.record_every < 1.0:
        raise ConfigError("output.record_every", o.record_every, "must be a compaction-degree increment below 1")
    return cfg


def _validate_loading(cfg: Config) -> None:
    """The ``[loading]`` keys: a mode, one list of non-negative loads, a piston that fits the box."""
    lo = cfg.loading
    if lo.mode not in LOADING_MODES:
        raise ConfigError("loading.mode", lo.mode, f"must be one of {', '.join(map(repr, LOADING_MODES))}")
    if lo.loads_N and lo.loads_kg:
        raise ConfigError("loading.loads_kg", list(lo.loads_kg), "give loads_N or loads_kg, not both")
    key = "loading.loads_kg" if lo.loads_kg else "loading.loads_N"
    loads = lo.loads_kg or lo.loads_N
    for i, f in enumerate(loads):
        if f < 0.0:
            raise ConfigError(
                f"{key}[{i}]", f,
                "must not be negative: the piston is a plate resting on the sample, it cannot pull "
                "(a smaller load than the one before unloads)",
            )  # fmt: skip
    d = lo.piston_diameter_mm
    if d is not None:
        width = cfg.scene.width_mm
        if not d > 0.0:
            raise ConfigError("loading.piston_diameter_mm", d, "must be positive")
        if d > width * (1.0 + 1e-9):
            raise ConfigError(
                "loading.piston_diameter_mm", d,
                f"is wider than the box (scene.width_mm = {width:g}): the piston must fit in the mould",
            )  # fmt: skip
        if d < width * (1.0 - 1e-9):
            raise ConfigError(
                "loading.piston_diameter_mm", d,
                f"must equal scene.width_mm = {width:g}: the model's plate spans the box (the 2D "
                "section of a mould of that diameter); a narrower piston is not modelled",
            )  # fmt: skip
    if lo.mode == "load" and not loads:
        raise ConfigError("loading.loads_N", [], 'must list the loads when loading.mode = "load" (or give loads_kg)')


# ---------------------------------------------------------------------------------------------
# Loading, overrides, sweeps
# ---------------------------------------------------------------------------------------------
def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> Config:
    """Read a TOML scene, apply ``--set`` overrides, validate. Raises ConfigError only."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError("CONFIG", str(path), f"cannot read: {exc.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("CONFIG", str(path), f"broken TOML: {exc}") from None
    raw = apply_raw_overrides(raw, overrides or {})
    if "scene" not in raw or "name" not in raw.get("scene", {}):
        raw.setdefault("scene", {})
        if isinstance(raw["scene"], dict):
            raw["scene"].setdefault("name", path.stem)
    return config_from_dict(raw)


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``KEY=VALUE`` where VALUE is a TOML value (bare words are taken as strings)."""
    if "=" not in text:
        raise ConfigError("--set", text, "must look like KEY=VALUE")
    key, _, value = text.partition("=")
    key = key.strip()
    if not key or key.split(".")[0] not in _SECTION_TYPES or ("." not in key):
        raise ConfigError("--set", text, "KEY must be a dotted key such as compaction.dt_s")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def apply_raw_overrides(raw: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    raw = copy.deepcopy(raw)
    for key, value in overrides.items():
        parts = key.split(".")
        if parts[0] == "sweep":
            raw.setdefault("sweep", {})[".".join(parts[1:])] = value
            continue
        node = raw
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(key, value, f"{p} is not a table")
            node = nxt
        node[parts[-1]] = value
    return raw


def apply_overrides(cfg: Config, overrides: dict[str, Any]) -> Config:
    """Return a validated copy of ``cfg`` with dotted keys replaced (sweep is kept)."""
    raw = config_to_dict(cfg, with_sweep=False)
    raw = apply_raw_overrides(raw, overrides)
    out = config_from_dict(raw)
    return dataclasses.replace(out, sweep=dict(cfg.sweep))


def expand_sweep(cfg: Config) -> list[tuple[dict[str, Any], Config]]:
    """Cartesian grid of ``[sweep]``: a list of (swept values, config); one case without a sweep."""
    if not cfg.sweep:
        return [({}, cfg)]
    keys = list(cfg.sweep)
    cases = []
    for combo in itertools.product(*(cfg.sweep[k] for k in keys)):
        point = dict(zip(keys, combo, strict=True))
        cases.append((point, dataclasses.replace(apply_overrides(cfg, point), sweep={})))
    return cases


def surface_law(walls: WallsConfig, surface: str) -> str:
    """The law a surface runs: its own, but ``"friction"`` with mu = 0 runs as ``"smooth"``
    (ensemble.compaction.wall_laws)."""
    law = getattr(walls, surface)
    return "smooth" if law == "friction" and getattr(walls, f"{surface}_friction") == 0.0 else law


def has_coulomb_walls(walls: WallsConfig) -> bool:
    """Whether a surface runs Coulomb's law (``"friction"`` with mu > 0)."""
    return any(surface_law(walls, s) == "friction" for s in ("side", "floor", "piston"))


def has_gripping_sides(walls: WallsConfig) -> bool:
    """Whether the side walls hold anything along their planes (``"fixed"``, or ``"friction"``
    with mu > 0): only those feel ``walls.side_velocity_mm_s``."""
    return surface_law(walls, "side") != "smooth"


# keys of [walls] that act only where the scene's walls read them: a scene whose walls do not
# leaves them out of the resolved config (and its hash) whatever their value, as they change
# nothing in its tables
_READ_ONLY_WHERE = {"slide_reversal": has_coulomb_walls, "side_velocity_mm_s": has_gripping_sides}


def config_to_dict(cfg: Config, with_sweep: bool = True) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        if f.name == "sweep":
            continue
        sec = getattr(cfg, f.name)
        table = {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(sec).items()
            if v is not None
            and not ((f.name, k) in _OMITTED_AT_DEFAULT and v == _OMITTED_AT_DEFAULT[(f.name, k)])
            and not (f.name == "walls" and k in _READ_ONLY_WHERE and not _READ_ONLY_WHERE[k](sec))
        }
        if table:  # a section all of whose keys are left out at their defaults goes too
            out[f.name] = table
    if with_sweep and cfg.sweep:
        out["sweep"] = {k: list(v) for k, v in cfg.sweep.items()}
    return out


def config_to_toml(cfg: Config) -> str:
    return tomli_w.dumps(config_to_dict(cfg))


def config_hash(cfg: Config) -> str:
    """Stable short hash of the resolved config (what a table can be traced to)."""
    return hashlib.sha256(config_to_toml(cfg).encode()).hexdigest()[:16]


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            flat.update(_flatten(v, key + "."))
        else:
            flat[key] = v
    return flat
