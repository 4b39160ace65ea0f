"""Stage 1, the random-fall packing (paper section 2.1; docs/model.md, Stage 1).

Python draws every random number from the realization's generator; the geometry runs in the Numba
kernels of :mod:`kernels.deposition`. The rules and the choices made where the paper is silent or
ambiguous are written out in ``docs/model.md`` (section "Stage 1").
"""

from __future__ import annotations

import math
import time

import numpy as np

from ensemble.config import Config, ConfigError
from ensemble.errors import SimulationError
from ensemble.particles import Packing
from ensemble.units import G_MM_S2, KG_M3_TO_T_MM3
from kernels import deposition as dep

__all__ = ["pack", "number_probabilities", "sphericity_target", "porosity_of", "grading_of"]


# Step 8: a target counts as met within this absolute porosity (the smallest disk of a typical
# scene moves the porosity by ~0.002; the issue checks 0.01).
POROSITY_TOLERANCE = 0.005

# Step 7: dropping ends after STRIKE_FACTOR * width / (smallest diameter) struck-off disks in a row.
STRIKE_FACTOR = 5.0

# Step 9, German's compactness-sphericity relation as used here (the paper quotes no equation):
# packing density relative to spheres = sphericity ** SPHERICITY_EXPONENT. Assumed; docs/model.md.
SPHERICITY_EXPONENT = 0.6


def number_probabilities(diameters_mm, fractions) -> np.ndarray:
    """Step 1: number probabilities of the diameters from their area fractions.

    A disk of diameter ``d_k`` has area proportional to ``d_k^2``, so drawing by number with
    ``p_k ∝ f_k / d_k^2`` gives area fractions ``f_k`` on average.
    """
    d = np.asarray(diameters_mm, dtype=np.float64)
    f = np.asarray(fractions, dtype=np.float64)
    p = f / d**2
    return p / p.sum()


def sphericity_target(porosity: float, sphericity: float) -> float:
    """Step 9: porosity of non-circular aggregates of the given sphericity (German's relation).

    The compactness ``1 - porosity`` of circular disks is scaled by
    ``sphericity ** SPHERICITY_EXPONENT``; a sphericity of 1 changes nothing, a lower one raises the
    porosity.
    """
    return 1.0 - (1.0 - porosity) * sphericity**SPHERICITY_EXPONENT


def porosity_of(r_mm: np.ndarray, width_mm: float, height_mm: float) -> float:
    """Void fraction of the box with respect to the total particle area ``sum(pi Rp^2)``.

    The self-weight Hertz overlaps (lens areas of order ``a * delta``, about 1e-5 of a disk's area)
    are not subtracted.
    """
    return 1.0 - float(np.sum(math.pi * np.asarray(r_mm) ** 2)) / (width_mm * height_mm)


def grading_of(cls: np.ndarray, r_mm: np.ndarray, n_classes: int) -> np.ndarray:
    """Area fractions of the diameter classes (by total particle area, equal to the core-area
    fractions since the binder thickness is proportional to the core radius)."""
    area = np.bincount(cls, weights=np.asarray(r_mm) ** 2, minlength=n_classes)
    s = area.sum()
    return area / s if s > 0 else area


def _grid(x, y, r, width_mm, alive):
    rmax = float(r.max())
    cell = 2.0 * rmax
    top = float((y + r).max()) + cell
    head, nxt, ncol, nrow = dep.build_grid(x, y, cell, width_mm, top, alive)
    return rmax, cell, ncol, nrow, head, nxt


class _RemovalStuck(ConfigError):
    """Step 8 found no particle to remove: this fall cannot reach the target porosity."""


def pack(cfg: Config, rng: np.random.Generator) -> Packing:
    """Pack the disks of a scene by random fall, trim at the compaction line, correct the porosity.

    A fall whose porosity correction gets stuck (no particle left whose removal keeps the others
    stable, below the target) is redone with the next random numbers of ``rng``, up to
    ``packing.max_falls`` falls: a packing that reaches the target is the realization, and a
    realization whose first fall reaches it is what it always was (``info["falls"]`` counts them).
    See :func:`_pack_once` for the rest.
    """
    for fall in range(1, cfg.packing.max_falls + 1):
        try:
            packing = _pack_once(cfg, rng)
        except _RemovalStuck as exc:
            if fall == cfg.packing.max_falls:
                raise ConfigError(
                    exc.key, exc.value, f"{exc.reason} in any of {fall} falls (packing.max_falls)"
                ) from None
            continue
        packing.info["falls"] = fall
        return packing
    raise AssertionError("unreachable")  # pragma: no cover


def _pack_once(cfg: Config, rng: np.random.Generator) -> Packing:
    """Pack the disks of a scene by random fall, trim at the compaction line, correct the porosity.

    Parameters
    ----------
    cfg : Config
        The scene (``scene``, ``grading``, ``binder``, ``materials``, ``packing`` sections).
    rng : numpy.random.Generator
        The realization's generator: the same state gives the same packing.

    Returns
    -------
    Packing
        With ``info`` holding ``porosity``, ``target_porosity`` (after the sphericity correction;
        None when no target), ``target_porosity_asked``, ``porosity_fall`` (after trimming, before
        the correction), ``grading_asked``, ``grading_fall``, ``grading_reached`` and
        ``grading_drift`` (area fractions by core diameter, dicts keyed by the diameter in mm),
        ``n_particles``, ``n_removed``, ``n_trimmed``, ``n_unsupported``, ``n_dropped``,
        ``max_hertz_overlap_mm``, ``wall_s``.

    Raises
    ------
    ConfigError
        ``packing.target_porosity`` when the target cannot be reached (the fall already gives a
        higher porosity, or no disk can be removed without making another unstable);
        ``packing.fill_factor`` when the disks drawn do not fill the box.
    """
    t0 = time.perf_counter()
    s, g, b, m, p = cfg.scene, cfg.grading, cfg.binder, cfg.materials, cfg.packing
    width, height = s.width_mm, s.height_mm
    diam = np.asarray(g.diameters_mm, dtype=np.float64)
    frac = np.asarray(g.fractions, dtype=np.float64)
    ratio = b.ratio
    if b.fully_deformable:  # no core: the grading gives total diameters, Ric = 0
        ric_k = np.zeros_like(diam)
        rp_k = diam / 2.0
    else:
        ric_k = diam / 2.0
        rp_k = ric_k * (1.0 + ratio)  # t = ratio * Ric
    prob = number_probabilities(diam, frac)
    # Self-weight of each class as a sphere of the disk's radii (Eq. 1 is the spherical Hertz law).
    v_core = 4.0 / 3.0 * math.pi * ric_k**3
    v_binder = 4.0 / 3.0 * math.pi * rp_k**3 - v_core
    weight_k = G_MM_S2 * KG_M3_TO_T_MM3 * (
        m.core_density_kg_m3 * v_core + m.binder_density_kg_m3 * v_binder
    )

    # Steps 1-7: fill the box past the compaction line and strike off at it. Every disk that
    # comes to rest with its top above the line is removed at once (trimming by the top, so every
    # disk kept lies inside the box) and dropping goes on, so that the surplus fills the holes
    # under the line, as when a mould is overfilled and struck level. Dropping stops after
    # STRIKE_FACTOR * width / (smallest disk diameter) disks in a row were struck off.
    rmax = float(rp_k.max())
    max_strikes = int(math.ceil(STRIKE_FACTOR * width / (2.0 * float(rp_k.min()))))
    mean_area = float(np.sum(prob * math.pi * rp_k**2))
    budget = int(math.ceil(p.fill_factor * width * height / mean_area)) + 4 * max_strikes + 8
    u_x = rng.random(budget)
    v_cls = rng.random(budget)
    cls, x, y, state, hertz, status = dep.deposit(
        rp_k, weight_k, np.zeros(budget, np.int64), u_x, width, height, m.hertz_modulus_MPa,
        height + 4.0 * rmax, lid_mm=height, max_strikes=max_strikes, class_fractions=frac,
        v_cls=v_cls,
    )
    if status == dep.STATUS_BUDGET:
        raise ConfigError(
            "packing.fill_factor",
            p.fill_factor,
            f"the {budget} disks drawn did not fill the box to the compaction line; raise it",
        )
    if status == dep.STATUS_GRID:  # pragma: no cover - the lid keeps every disk under the grid top
        raise SimulationError("stage 1: a disk came to rest above the contact grid")
    n_used = len(x)
    cls = cls[:n_used]
    r = rp_k[cls]
    placed = state == 1
    n_dropped = int(np.count_nonzero(state == 3))
    n_trimmed = int(np.count_nonzero(state == 2))
    alive = placed & (y + r <= height + 1e-9)
    # Guard: a disk left without a stable support (none is expected) is removed, repeatedly.
    n_unsupported = 0
    while True:
        stable = dep.stability(x, y, r, width, alive)
        bad = alive & ~stable
        if not bad.any():
            break
        n_unsupported += int(np.count_nonzero(bad))
        alive &= ~bad
    if not alive.any():
        raise ConfigError("scene.height_mm", height, "no particle fits under the compaction line")

    area_box = width * height
    disk_area = math.pi * r**2
    porosity = 1.0 - float(disk_area[alive].sum()) / area_box
    porosity_fall = porosity
    grading_fall = grading_of(cls[alive], r[alive], len(diam))

    # Step 9 then step 8: the target, and the removal by grading proportion.
    target = p.target_porosity
    if p.sphericity is not None:
        target = sphericity_target(porosity if target is None else target, p.sphericity)
    n_removed = 0
    if target is not None:
        if porosity > target + POROSITY_TOLERANCE:
            raise ConfigError(
                "packing.target_porosity",
                p.target_porosity,
                f"cannot be reached: the random fall already gives {porosity:.4f}"
                + (f" (target {target:.4f} after the sphericity correction)"
                   if p.sphericity is not None else "")
                + "; particles can only be removed",
            )
        n_removed, porosity = _correct_porosity(
            cfg, rng, x, y, r, cls, alive, prob, rp_k, porosity, target, area_box
        )

    keep = np.flatnonzero(alive)
    porosity = porosity_of(r[keep], width, height)
    grading_reached = grading_of(cls[keep], r[keep], len(diam))
    keys = [float(d) for d in diam]
    info = {
        "porosity": porosity,
        "target_porosity": target,
        "target_porosity_asked": p.target_porosity,
        "porosity_fall": porosity_fall,
        "grading_asked": dict(zip(keys, map(float, frac), strict=True)),
        "grading_fall": dict(zip(keys, map(float, grading_fall), strict=True)),
        "grading_reached": dict(zip(keys, map(float, grading_reached), strict=True)),
        "grading_drift": dict(zip(keys, map(float, grading_reached - frac), strict=True)),
        "n_particles": int(len(keep)),
        "n_removed": n_removed,
        "n_trimmed": n_trimmed,
        "n_unsupported": n_unsupported,
        "n_dropped": n_dropped,
        "n_fallen": int(n_used),
        "max_hertz_overlap_mm": float(hertz[keep].max()) if len(keep) else 0.0,
        "thickness_ratio": float(ratio),
        "wall_s": 0.0,
    }
    packing = Packing(
        x_mm=x[keep],
        y_mm=y[keep],
        r_core_mm=ric_k[cls[keep]],
        r_mm=r[keep],
        width_mm=width,
        height_mm=height,
        info=info,
    )
    info["wall_s"] = time.perf_counter() - t0
    return packing


def _correct_porosity(cfg, rng, x, y, r, cls, alive, prob, rp_k, porosity, target, area_box):
    """Step 8: remove disks, diameters drawn by grading proportion, while every disk stays stable.

    A diameter is drawn with the number probabilities of step 1 (so the removed area follows the
    grading), among the diameters of which the box holds more than the grading asks while there
    are any (the paper's aim: to disturb the grading as little as possible). Its disks are tried
    in random order; the first whose removal leaves every disk that touched it stable under its
    own weight is removed. A diameter with no such disk is set aside and another drawn. Near the
    target only diameters whose removal brings the porosity closer are drawn, so the porosity
    ends within half the smallest disk's area fraction of the target.
    Mutates ``alive``; returns (n_removed, porosity).
    """
    p = cfg.packing
    width = cfg.scene.width_mm
    fractions = np.asarray(cfg.grading.fractions, dtype=np.float64)
    n_classes = len(prob)
    class_area = math.pi * rp_k**2
    rmax, cell, ncol, nrow, head, nxt = _grid(x, y, r, width, alive)
    # Which disks may go: trying a diameter's disks in random order and taking the first that
    # may go picks uniformly among those that may; the flags are kept up to date locally.
    may_go = np.zeros(len(x), np.bool_)
    dep.update_removable(-1, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive, may_go)
    n_removed = 0
    picks = 0
    while porosity < target:
        deficit = (target - porosity) * area_box
        members = np.bincount(cls[alive], minlength=n_classes) > 0
        # a removal may overshoot the target by at most half the smallest disk's area, so the
        # porosity ends within that of the target (when the smallest diameter stays removable)
        eligible = members & (class_area - deficit <= 0.5 * class_area.min())
        if not eligible.any():
            break
        has = np.bincount(cls[alive & may_go], minlength=n_classes) > 0
        # by grading proportion among the diameters the box holds too much of, so that the
        # removal pulls the grading back towards the asked one; the others only when none is left
        now = grading_of(cls[alive], r[alive], n_classes)
        over = eligible & has & (now > fractions)
        open_ = over if over.any() else eligible & has
        if not open_.any():
            if target - porosity <= POROSITY_TOLERANCE:
                break
            raise _RemovalStuck(
                "packing.target_porosity",
                p.target_porosity,
                f"cannot be reached: stopped at {porosity:.4f} (target {target:.4f}), no "
                "particle left whose removal keeps every other particle stable",
            )
        picks += 1
        if picks > p.max_removal_attempts:
            raise ConfigError(
                "packing.max_removal_attempts",
                p.max_removal_attempts,
                f"porosity correction stopped at {porosity:.4f} (target {target:.4f})",
            )
        w = prob * open_
        k = int(rng.choice(n_classes, p=w / w.sum()))
        cands = np.flatnonzero(alive & may_go & (cls == k))
        q = int(cands[rng.integers(len(cands))])
        alive[q] = False
        dep.update_removable(q, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive, may_go)
        n_removed += 1
        porosity += class_area[k] / area_box
    return n_removed, porosity
