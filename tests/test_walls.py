"""Wall laws (docs/model.md, Wall laws): smooth rollers, fixed nodes and Coulomb friction.

The analytic case is a wedge: particle B sits in the corner of the right wall and the piston, and
presses on particle A, which rests on the floor, through a binder bar at an angle theta from the
vertical. The bar pushes A down with N = F cos(theta) and sideways with T = F sin(theta): on a
friction floor A sticks while T <= mu N, that is mu >= tan(theta), and slides away (the bar opens,
the load goes) below it. Balances are checked on small packings with self-weight between friction
walls.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ensemble.compaction import compact, particle_weights_N
from ensemble.config import ConfigError, apply_overrides, load_config
from ensemble.particles import Packing
from tests.test_compaction import make_cfg
from tests.test_twin import TOL, layered, scene_config

THETA = np.radians(30.0)
PHI = np.radians(30.0)


def wedge(**walls):
    r, rc = 1.0, 0.8
    d = 2 * r - 0.01  # a binder contact, 0.01 mm into the shells
    xa, ya = 3.0, r  # A on the floor, 3 radii from the left wall (no virtual wall bar)
    xb, yb = xa + d * np.sin(THETA), ya + d * np.cos(THETA)
    p = Packing(np.array([xa, xb]), np.array([ya, yb]), np.full(2, rc), np.full(2, r), xb + r, yb + r)
    over = {
        "scene.width_mm": xb + r,
        "scene.height_mm": yb + r,
        "compaction.displacement_mm": 0.02,
        "output.snapshots_at": [0.02 / (yb + r)],
    }
    over.update({f"walls.{k}": v for k, v in walls.items()})
    res = compact(apply_overrides(make_cfg(), over), p)
    parts = res.snapshots[res.snapshots.kind == "particle"].set_index("i")
    return res.steps, parts


@pytest.fixture(scope="module")
def fixed_wedge():
    return wedge(floor="fixed")


def test_wedge_sticks_above_the_friction_angle_and_slides_below(fixed_wedge):
    s_fix, p_fix = fixed_wedge
    last = s_fix.iloc[-1]
    ratio = last.base_shear_N / last.base_reaction_N  # T / N that the fixed floor needed
    # the bar keeps its angle within the 0.02 mm stroke: T / N = tan(theta) to 1 %
    assert ratio == pytest.approx(np.tan(THETA), rel=1e-2)
    # 5 % either side of the ratio (far above the solver tolerance of 1e-4 on both forces)
    s, p = wedge(floor="friction", floor_friction=1.05 * ratio)
    pd.testing.assert_frame_equal(s, s_fix)  # it sticks: the fixed floor's answer
    assert p.x_mm[0] == p_fix.x_mm[0] == 3.0
    s, p = wedge(floor="friction", floor_friction=0.95 * ratio)
    assert p.x_mm[0] < 3.0 - 1e-2  # it slid away to the left
    # and the load went with it: what is left is the virtual bars' (kv 2e-3 N/mm x 0.05 mm)
    assert abs(s.top_reaction_N.iloc[-1]) < 1e-3 * last.top_reaction_N


def test_large_mu_is_fixed_and_zero_mu_is_smooth(fixed_wedge):
    s_fix, p_fix = fixed_wedge
    s, p = wedge(floor="friction", floor_friction=1e12)
    pd.testing.assert_frame_equal(s, s_fix, check_exact=True)
    s0, p0 = wedge()
    s, p = wedge(floor="friction", floor_friction=0.0)
    pd.testing.assert_frame_equal(s, s0, check_exact=True)
    # a tiny mu goes the smooth way through the friction code: A slides the same way
    s, p = wedge(floor="friction", floor_friction=1e-6)
    assert p.x_mm[0] == pytest.approx(p0.x_mm[0], abs=1e-6)
    assert p0.x_mm[0] < 3.0 - 1e-2


def arch(mu, phi=PHI, **extra):
    """Five disks: D and D' in the floor corners, A and B on them against the side walls, C under
    the piston pressing A and B into the walls through bars at ``phi`` from the horizontal. On
    friction walls A and B stick while their shear stays below mu N, and slide down onto D and D'
    (binder bars, 0.01 mm in) when it passes it; self-weight on. ``extra``: more config keys, as
    scene_config takes them."""
    r, rc = 1.0, 0.8
    d = 2 * r - 0.01
    width = 2 * r + 2 * d * np.cos(phi)
    ya = r + d
    yc = ya + d * np.sin(phi)
    x = np.array([r, width - r, r, width - r, width / 2])
    y = np.array([r, r, ya, ya, yc])
    p = Packing(x, y, np.full(5, rc), np.full(5, r), width, yc + r)
    cfg = scene_config(width, yc + r, 0.05, 1e-3, 1e-3, compaction__self_weight=True,
                       walls__side="friction", walls__floor="friction", walls__piston="friction",
                       walls__side_friction=mu, walls__floor_friction=mu, walls__piston_friction=mu,
                       **extra)  # fmt: skip
    return p, cfg, compact(cfg, p)


@pytest.mark.parametrize("mu", [0.3, 0.75])
def test_balances_with_self_weight_between_friction_walls(mu):
    """Vertical: base - piston + wall shears = weight; horizontal: left - right + base and
    piston shears = 0, on every recorded step. Each free degree of freedom is in balance to
    TOL x fref, so the sums are to sqrt(ndof) x TOL x fref; the bound below is 1e-6 of the loads."""
    p, cfg, res = arch(mu)
    s = res.steps
    weight = particle_weights_N(cfg, p.r_core_mm, p.r_mm).sum()
    scale = weight + s.top_reaction_N.abs().max()
    vertical = s.base_reaction_N - s.top_reaction_N + s.left_wall_shear_N + s.right_wall_shear_N
    horizontal = s.left_wall_reaction_N - s.right_wall_reaction_N + s.base_shear_N + s.piston_shear_N
    np.testing.assert_allclose(vertical, weight, atol=1e-6 * scale)
    np.testing.assert_allclose(horizontal, 0.0, atol=1e-6 * scale)
    # the side walls carry some of the weight in shear (the scene is for that)
    assert (s.left_wall_shear_N + s.right_wall_shear_N).abs().max() > 0.1 * weight
    assert (s.residual <= TOL).all()
    # Coulomb: |T| <= mu N on each side wall, on every step, and = mu N where A and B slide
    # (mu < tan(phi)); the walls' normal forces also hold D and D', whose share is only their virtual
    # bars' (kv x micrometres: below 1e-4 of N), hence rel=1e-3
    for side in ("left", "right"):
        shear = s[f"{side}_wall_shear_N"].abs()
        normal = s[f"{side}_wall_reaction_N"]
        assert (shear <= mu * normal * (1 + 1e-9) + 1e-6 * scale).all()
        if mu < np.tan(PHI):
            np.testing.assert_allclose(shear.iloc[1:], mu * normal.iloc[1:], rtol=1e-3)
    parts = res.snapshots[res.snapshots.kind == "particle"]
    y_a = parts[parts.i == 2].y_mm
    if mu < np.tan(PHI):
        assert y_a.iloc[-1] < p.y_mm[2] - 1e-4  # A slid down onto D
    else:
        assert (y_a == p.y_mm[2]).all()  # A stuck where it was


@pytest.mark.parametrize("mu", [0.3, 0.75])
def test_side_walls_moving_along_their_planes_carry_what_sticks_to_them(mu):
    """walls.side_velocity_mm_s on the arch (1 mm/s up, 1e-3 mm a step). At mu 0.75 (> tan phi) A
    and B stick, so the walls carry them up by v dt a step exactly (a sticking contact's increment
    is its wall's motion; 1e-12 mm is the round-off of five sums of 1e-3), and the balances hold as
    on standing walls (1e-6 of the loads, test_balances_with_self_weight_between_friction_walls).
    At mu 0.3 A and B slide down faster than the walls rise: Coulomb's force mu N does not depend on
    the slide's speed (no slide drag), so the steps are the standing walls' (to 1e-12: the same
    solution, reached from a slide reference moved by the wall, differs in the last bit)."""
    v = 1.0
    p, cfg, still = arch(mu)
    _, cfg_v, moving = arch(mu, walls__side_velocity_mm_s=v)
    parts = moving.snapshots[moving.snapshots.kind == "particle"]
    if mu > np.tan(PHI):
        steps = np.arange(1, len(moving.steps) + 1)
        for i in (2, 3):  # A and B
            y = parts[parts.i == i].y_mm.to_numpy()
            np.testing.assert_allclose(y - p.y_mm[i], steps * v * cfg_v.compaction.dt_s, rtol=0, atol=1e-12)
        s = moving.steps
        weight = particle_weights_N(cfg, p.r_core_mm, p.r_mm).sum()
        scale = weight + s.top_reaction_N.abs().max()
        vertical = s.base_reaction_N - s.top_reaction_N + s.left_wall_shear_N + s.right_wall_shear_N
        np.testing.assert_allclose(vertical, weight, atol=1e-6 * scale)
        # the rising walls hold more of the weight than the standing ones
        assert (s.left_wall_shear_N > still.steps.left_wall_shear_N).all()
        # Coulomb's cone on each wall, but for what the run itself reports past it: at the first
        # step the rising wall pulls A past mu N, it slides, goes back and is held ("hold", the
        # default slide_reversal: 2.2e-5 N past the cone, coulomb_excess_N says so)
        for side in ("left", "right"):
            cone = mu * s[f"{side}_wall_reaction_N"] * (1 + 1e-9) + s.coulomb_excess_N
            assert (s[f"{side}_wall_shear_N"].abs() <= cone).all()
    else:
        # the same solution by another path (the slide's reference moved with the wall: the Newton
        # count and the last residual differ): forces and positions to 1e-12 (they differ in the
        # last bit only)
        counts = [c for c in still.steps.columns if c in ("newton_iterations", "residual")]
        pd.testing.assert_frame_equal(moving.steps.drop(columns=counts), still.steps.drop(columns=counts),
                                      check_exact=False, rtol=1e-12)  # fmt: skip
        y = parts[parts.i == 2].y_mm.to_numpy()
        assert y[-1] < p.y_mm[2] - 1e-4  # A slid down onto D, as on standing walls


def test_side_velocity_is_in_the_config_hash_only_where_the_side_walls_grip():
    """Side walls that hold nothing along their planes (smooth, or Coulomb with mu = 0) are the
    same run at any speed along them: one hash, the hash of the runs before the key; fixed or
    Coulomb side walls that move are another run, and standing ones keep the hash."""
    from ensemble.config import config_hash

    smooth = make_cfg()
    for walls in ({}, {"walls.side": "friction"}, {"walls.floor": "fixed"}):
        base = apply_overrides(smooth, walls)
        assert config_hash(apply_overrides(base, {"walls.side_velocity_mm_s": 0.3})) == config_hash(base)
    for walls in ({"walls.side": "fixed"}, {"walls.side": "friction", "walls.side_friction": 0.5}):
        base = apply_overrides(smooth, walls)
        assert config_hash(apply_overrides(base, {"walls.side_velocity_mm_s": 0.3})) != config_hash(base)
        assert config_hash(apply_overrides(base, {"walls.side_velocity_mm_s": 0.0})) == config_hash(base)


def test_a_tangential_contact_starts_the_step_where_its_wall_carries_it():
    """kernels.verification.refresh_supports with side walls gliding 0.25 mm a tick: a sticking
    and a sliding contact of the left wall both start a step of 2 ticks at 0.5 mm (where a sliding
    one sticks again if it goes back), the normal support keeps its own increment, and a floor
    contact (the floor does not glide) starts at 0 (exact: products of binary fractions)."""
    from kernels import records as R
    from kernels.verification import refresh_supports

    walls = R.box_walls(10.0, 10.0, 0.0, laws=(R.FRICTION, R.FRICTION, R.FRICTION, R.SMOOTH),
                        mu=(0.5, 0.5, 0.5, 0.0), side_glide_mm=0.25)  # fmt: skip
    x0 = np.array([[1.0, 5.0], [1.0, 7.0], [5.0, 1.0]])
    rp = np.ones(3)
    c = R.new_contacts(3, 2, 4)
    c.support[0] = (R.LEFT, R.LEFT)  # sticking on the left wall
    c.tangent[0, 1] = R.LEFT
    c.support[1, 0] = R.LEFT  # sliding down it
    c.tangent[1, 1] = R.LEFT
    c.slip[1, 1] = -1.0
    c.support[2] = (R.FLOOR, R.FLOOR)  # sticking on the floor
    c.tangent[2, 0] = R.FLOOR
    refresh_supports(x0, rp, walls, walls.offset, 2.0, c)
    assert c.prescribed[0, 1] == c.prescribed[1, 1] == 0.5
    assert c.prescribed[0, 0] == c.prescribed[1, 0] == 0.0  # the rims sit on the wall
    assert c.prescribed[2, 0] == 0.0 and c.prescribed[2, 1] == 0.0
    assert c.slip[1, 1] == -1.0 and c.support[1, 1] == R.NO_WALL  # still sliding


def _slide(c, mu=0.3):
    """The arch with a slide drag ``c`` [N s/mm]: its steps, A's heights and speeds [mm/s]."""
    p, cfg, res = arch(mu, walls__slide_drag_N_s_per_mm=c)
    parts = res.snapshots[res.snapshots.kind == "particle"]
    y_a = parts[parts.i == 2].y_mm.to_numpy()
    return res.steps, y_a, np.diff(np.r_[p.y_mm[2], y_a]) / cfg.compaction.dt_s


def test_the_slide_drag_adds_c_times_the_speed_and_vanishes_with_c():
    """The regularised slide (docs/model.md, Wall laws): a sliding contact is pushed back by
    mu N + c |v|. In the arch at mu 0.3 < tan(phi), A slides down the left wall in every step, so
    the wall's shear is mu N + c |v_A| (N: the wall's normal reaction, which also holds D by its
    virtual bars only, below 1e-4 of N, so rel=1e-3). As c -> 0, A's path goes to the Coulomb
    one to first order: its last height moves ~ c (the ratio of two deviations a decade of c apart
    is 0.1 for a linear dependence: measured 0.10; 0.05-0.15 leaves room for the O(c^2) term)."""
    mu, c = 0.3, 1e-4
    s, y_a, v_a = _slide(c, mu)
    assert (v_a < -0.1).all()  # A slides down, about 1 mm/s, in each of the 5 steps
    np.testing.assert_allclose(s.left_wall_shear_N.abs(), mu * s.left_wall_reaction_N + c * np.abs(v_a),
                               rtol=1e-3)  # fmt: skip
    # the drag takes 30-50 % of the shear here, so the check above is not the Coulomb term alone
    assert (c * np.abs(v_a) > 0.3 * s.left_wall_shear_N.abs()).all()
    _, y0, _ = _slide(0.0, mu)
    _, y5, _ = _slide(1e-5, mu)
    _, y6, _ = _slide(1e-6, mu)
    d5, d6 = abs(y5[-1] - y0[-1]), abs(y6[-1] - y0[-1])
    assert 0.05 < d6 / d5 < 0.15
    assert d6 < 1e-4  # mm: with c = 1e-6 N s/mm the slide is Coulomb's to 0.1 um


def test_the_slide_drag_leaves_fixed_walls_alone():
    """The drag acts only on sliding contacts of friction walls: fixed walls give the same tables,
    bit for bit, with any drag."""
    p = layered(3, 4)
    base = scene_config(p.width_mm, p.height_mm, 0.2, 1e-3, 1e-3, walls__side="fixed", walls__floor="fixed")
    s0 = compact(base, p).steps
    s1 = compact(apply_overrides(base, {"walls.slide_drag_N_s_per_mm": 1.0}), p).steps
    pd.testing.assert_frame_equal(s0.drop(columns="wall_s", errors="ignore"),
                                  s1.drop(columns="wall_s", errors="ignore"), check_exact=True)  # fmt: skip


def test_smooth_walls_carry_no_shear():
    p = layered(3, 4)
    res = compact(scene_config(p.width_mm, p.height_mm, 0.2, 1e-3, 1e-3), p)
    for c in ("left_wall_shear_N", "right_wall_shear_N", "base_shear_N", "piston_shear_N"):
        assert (res.steps[c] == 0.0).all()


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("walls.side", "rough", "must be one of"),
        ("walls.floor", 1, "must be a string"),
        ("walls.piston_friction", -0.1, "must not be negative"),
        ("walls.side_friction", "high", "must be a number"),
        ("walls.slide_drag_N_s_per_mm", -1e-3, "must not be negative"),
    ],
)
def test_bad_wall_values_name_the_key(key, value, match):
    with pytest.raises(ConfigError, match=match) as err:
        load_config("configs/smoke.toml", {key: value})
    assert err.value.key == key


def test_coulomb_excess_is_how_far_a_sticking_contact_is_past_mu_n():
    """kernels.verification.coulomb_excess on hand-set contacts: a sticking contact of a friction
    wall counts with ``|T| - mu N`` (exact in binary: 1.5 - 0.5 x 2), a sliding one, a smooth
    wall's and one inside the cone do not."""
    from kernels import records as R
    from kernels.verification import coulomb_excess

    walls = R.box_walls(10.0, 10.0, 0.0, laws=(R.FRICTION, R.FRICTION, R.SMOOTH, R.SMOOTH),
                        mu=(0.5, 0.5, 0.0, 0.0))  # fmt: skip
    c = R.new_contacts(3, 2, 4)
    perm = np.array([2, 0, 1])  # particle i owns rows 2 perm[i] and 2 perm[i] + 1
    g = np.zeros(6)
    c.support[0] = (R.LEFT, R.LEFT)  # on the left wall, sticking along y
    c.tangent[0, 1] = R.LEFT
    g[4], g[5] = -2.0, 1.5  # the wall pushes +x with N = 2 (reaction -g), holds T = -1.5
    c.support[1, 0] = R.RIGHT  # on the right wall, sliding along y: its T is mu N by law
    c.tangent[1, 1] = R.RIGHT
    c.slip[1, 1] = 1.0
    g[0], g[1] = 3.0, 100.0
    c.support[2, 1] = R.FLOOR  # on the smooth floor: no tangential contact
    g[2], g[3] = 50.0, -50.0
    assert coulomb_excess(g, perm, walls, c) == 0.5
    g[5] = -0.75  # inside the cone (0.75 < 1): none past it
    assert coulomb_excess(g, perm, walls, c) == 0.0


def test_a_sliding_contact_goes_back_from_where_it_began_to_slide_not_from_the_steps_start():
    """kernels.verification.verify_supports on a hand-set contact caught within the step at
    ``y`` increment -0.03 mm (its ``prescribed``) and sliding up (+y) from there. Moved on to
    -0.029 it has slid +0.001 from its catch and slides on, though it is still below where the step
    began (the first reading of the rule, from the step's start, stuck it there: 25 x mu N past the
    cone on the smoke scene). Moved to -0.031 it went back by 0.001 and sticks, where it began to
    slide. The distances are far from ``ctol`` (1e-9), and the forces inside the cone (T 0.1 against
    mu N = 0.5), so no other rule acts."""
    from kernels import records as R
    from kernels.verification import verify_supports

    walls = R.box_walls(10.0, 10.0, 0.0, laws=(R.FRICTION, R.SMOOTH, R.SMOOTH, R.SMOOTH),
                        mu=(0.5, 0.0, 0.0, 0.0))  # fmt: skip
    x0 = np.array([[1.0, 5.0]])  # on the left wall (radius 1), far from the others
    rp = np.array([1.0])
    off = walls.offset.copy()
    perm = np.array([0])
    g = np.array([-1.0, 0.1])  # the wall pushes +x with N = 1; T = 0.1 along the slide
    for moved, changes, pre in ((-0.029, 0, -0.03), (-0.031, 1, -0.03)):
        c = R.new_contacts(1, 2, 4)
        c.support[0, 0] = R.LEFT
        c.tangent[0, 1] = R.LEFT
        c.slip[0, 1] = 1.0
        c.prescribed[0, 1] = -0.03  # caught here in this step
        u = np.array([[0.0, moved]])
        n = verify_supports(x0, u, rp, walls, off, 0.0, g, perm, 0.0, 1e-9, 1e-9, True, c, 0.0,
                            0.0, R.wall_friction(walls), False)  # fmt: skip
        assert n == changes
        assert c.prescribed[0, 1] == pre  # sticking again holds it where it began to slide
        assert c.support[0, 1] == (R.LEFT if changes else R.NO_WALL)
        assert c.slip[0, 1] == (0.0 if changes else 1.0)


@pytest.mark.parametrize("cone", [False, True])
def test_a_contact_past_the_cone_again_after_a_reversal_is_held_or_slides_on(cone):
    """walls.slide_reversal on hand-set contacts (kernels.verification.verify_supports): a contact
    that slid, went back and stuck (``flips`` = MAX_FLIPS) and is past mu N again (T 2 against
    mu N = 0.5) stays held under "hold"; under "cone" it slides once more, and a contact sliding
    after that (``flips`` = MAX_FLIPS + 1) that goes back slides on (under "hold" it sticks). So
    does one that began the step sliding, went back, stuck and slid again (``flips`` =
    MAX_FLIPS); kernels.verification.coulomb_backslide reports how far such a slide went back."""
    from kernels import records as R
    from kernels.verification import MAX_FLIPS, coulomb_backslide, verify_supports

    walls = R.box_walls(10.0, 10.0, 0.0, laws=(R.FRICTION, R.SMOOTH, R.SMOOTH, R.SMOOTH),
                        mu=(0.5, 0.0, 0.0, 0.0))  # fmt: skip
    x0, rp, perm = np.array([[1.0, 5.0]]), np.array([1.0]), np.array([0])
    g = np.array([-1.0, 2.0])  # N = 1 from the left wall; the hold pushes -y with 2 > mu N

    def verify(c, u):
        return verify_supports(x0, u, rp, walls, walls.offset, 0.0, g, perm, 0.0, 1e-9, 1e-9, True,
                               c, 0.0, 0.0, R.wall_friction(walls), cone)  # fmt: skip

    held = R.new_contacts(1, 2, 4)
    held.support[0] = (R.LEFT, R.LEFT)
    held.tangent[0, 1] = R.LEFT
    held.flips[0, 1] = MAX_FLIPS
    assert verify(held, np.zeros((1, 2))) == (1 if cone else 0)
    assert held.support[0, 1] == (R.NO_WALL if cone else R.LEFT)
    assert held.slip[0, 1] == (1.0 if cone else 0.0)  # it slides up, against the hold's push
    back = R.new_contacts(1, 2, 4)
    back.support[0, 0] = R.LEFT
    back.tangent[0, 1] = R.LEFT
    for flips in (MAX_FLIPS + 1, MAX_FLIPS):
        back.support[0, 1] = R.NO_WALL
        back.slip[0, 1] = 1.0
        back.flips[0, 1] = flips
        assert verify(back, np.array([[0.0, -1e-3]])) == (0 if cone else 1)  # went back 1e-3 mm
        assert back.support[0, 1] == (R.NO_WALL if cone else R.LEFT)
        # the runs' max_coulomb_backslide_mm: under "cone" the 1e-3 mm back (exactly: one
        # subtraction from 0), under "hold" none, since the contact sticks
        # max_coulomb_backslide_work_mJ: its Coulomb force mu N = 0.5 x 1 N (the left wall's
        # reaction in g) along those 1e-3 mm (exact: products by 0.5 and by 1)
        moved = coulomb_backslide(np.array([[0.0, -1e-3]]), g, perm, walls, back, 1e-9)
        assert moved == ((1e-3, 0.5 * 1e-3) if cone else (0.0, 0.0))


def test_slide_reversal_is_in_the_config_hash_only_where_a_coulomb_wall_reads_it():
    """A scene without Coulomb walls (mu = 0 is smooth) has one hash (and one case key, which
    resume matches parts by) under either reading, the hash of the runs before the key; with a
    Coulomb wall the two readings are different runs, and the default "hold" keeps the hash of the
    runs before the key, which left it out (what _OMITTED_AT_DEFAULT is for)."""
    from ensemble.config import config_hash, config_to_toml

    smooth = make_cfg()
    assert smooth.walls.slide_reversal == "hold"
    for walls in ({}, {"walls.side": "friction"}):  # mu = 0: smooth
        base = apply_overrides(smooth, walls)
        coned = apply_overrides(base, {"walls.slide_reversal": "cone"})
        assert config_hash(base) == config_hash(coned)
        assert "slide_reversal" not in config_to_toml(coned)
    held = apply_overrides(smooth, {"walls.side": "friction", "walls.side_friction": 0.5})
    coned = apply_overrides(held, {"walls.slide_reversal": "cone"})
    assert config_hash(coned) != config_hash(held)
    assert 'slide_reversal = "cone"' in config_to_toml(coned)
    assert "slide_reversal" not in config_to_toml(held)


def test_slide_reversal_must_be_hold_or_cone():
    cfg = make_cfg()
    with pytest.raises(ConfigError, match="walls.slide_reversal"):
        apply_overrides(cfg, {"walls.slide_reversal": "slip"})


# --- Janssen's column (configs/janssen.toml, docs/validation.md) -------------------------------
@pytest.fixture(scope="module")
def janssen_column():
    """The Janssen scene at half its height (20 x 40 mm, about 70 disks), one realization each
    with smooth and with Coulomb (mu 0.5) side walls, on the same packing; the last step's row and
    snapshot."""
    from ensemble.packing import pack
    from ensemble.realization import make_rng

    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    base = apply_overrides(load_config(root / "configs" / "janssen.toml"),
                           {"scene.height_mm": 40.0, "output.snapshots_at": [0.0, 1e-4 / 40.0]})  # fmt: skip
    packing = pack(base, make_rng(11))
    weight = particle_weights_N(base, packing.r_core_mm, packing.r_mm).sum()
    out = {}
    for side in ("smooth", "friction", "moving"):
        over = {"walls.side": "friction" if side == "moving" else side}
        if side == "moving":  # the side walls slide up past the column, 1 mm over the 1 s
            over["walls.side_velocity_mm_s"] = 1.0
        cfg = apply_overrides(base, over)
        res = compact(cfg, packing)
        out[side] = res.steps.iloc[-1]
        snaps = res.snapshots[res.snapshots.snapshot == res.snapshots.snapshot.max()]
        out[side + " snapshot"] = (cfg, snaps)
    return out, weight


def test_janssen_column_smooth_walls_leave_the_whole_weight_to_the_base(janssen_column):
    """Smooth side walls carry no shear: the base carries the weight (the piston does not touch;
    its virtual wall bar is subtracted), to the 1e-4 force tolerance of the Newton solves."""
    last, weight = janssen_column[0]["smooth"], janssen_column[1]
    assert last.left_wall_shear_N == 0.0 and last.right_wall_shear_N == 0.0
    assert last.base_reaction_N - last.top_reaction_N == pytest.approx(weight, rel=1e-4)


def test_janssen_column_friction_walls_carry_part_of_the_weight(janssen_column):
    """Coulomb side walls (mu 0.5): the walls hold part of the weight, the base the rest
    (vertical balance to the 1e-4 force tolerance), and no wall holds more than mu times its
    normal reaction (Coulomb's cone summed over the wall's contacts, 1e-4 of slack)."""
    last, weight = janssen_column[0]["friction"], janssen_column[1]
    shear = last.left_wall_shear_N + last.right_wall_shear_N
    base = last.base_reaction_N - last.top_reaction_N
    assert shear > 0.05 * weight  # the walls hold the column up, measurably (0.19 here)
    assert base + shear == pytest.approx(weight, rel=1e-4)
    for side in ("left", "right"):
        assert abs(last[f"{side}_wall_shear_N"]) <= 0.5 * last[f"{side}_wall_reaction_N"] * (1 + 1e-4)
    # and no contact of it either, past the verifications' force tolerance (1e-4 of the loads,
    # far above round-off; a contact held after a slide that went back would show here)
    assert 0.0 <= last.coulomb_excess_N <= 1e-4 * weight


def test_side_walls_moving_past_the_column_mobilise_more_of_their_friction(janssen_column):
    """Janssen's premise (docs/validation.md, Janssen): walls that slide up past the column take
    more of its weight than standing ones, and more of their friction (shear / mu N) is mobilised
    (here 0.46 of the weight against 0.20, 0.68 of the friction against 0.29: far from a tie);
    the vertical balance holds to the 1e-4 force tolerance, and each wall stays within its cone
    but for what the run reports past it (coulomb_excess_N)."""
    out, weight = janssen_column
    still, moving = out["friction"], out["moving"]

    def mobilised(last):
        return (last.left_wall_shear_N + last.right_wall_shear_N) / (
            0.5 * (last.left_wall_reaction_N + last.right_wall_reaction_N))

    assert moving.left_wall_shear_N + moving.right_wall_shear_N > still.left_wall_shear_N + still.right_wall_shear_N
    assert mobilised(moving) > mobilised(still)
    base = moving.base_reaction_N - moving.top_reaction_N
    assert base + moving.left_wall_shear_N + moving.right_wall_shear_N == pytest.approx(weight, rel=1e-4)
    for side in ("left", "right"):
        cone = 0.5 * moving[f"{side}_wall_reaction_N"] * (1 + 1e-4) + moving.coulomb_excess_N
        assert abs(moving[f"{side}_wall_shear_N"]) <= cone


def test_the_columns_mean_vertical_stress_two_ways(janssen_column):
    """benchmarks/janssen.py's mean vertical stress: the side walls' forces it reads from the
    wall particles' balances sum to the steps' wall shear (to 1 %: the virtual wall bars and the
    1e-4 force tolerance of each particle's balance are left out, 0.1 % here), and the static
    moment of the column equals the Love-Weber sum over its bars (to 1e-3: the same forces summed
    two ways, each particle in balance to the solver tolerance). Smooth walls hold nothing, so the
    stress is the weights' moment over the box, ``sum w y / (W H)``."""
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "benchmarks"))
    from janssen import mean_vertical_stress

    for side in ("smooth", "friction"):
        cfg, snaps = janssen_column[0][side + " snapshot"]
        parts, bars = snaps[snaps.kind == "particle"], snaps[snaps.kind == "bar"]
        syy, shear, love_weber = mean_vertical_stress(cfg, parts, bars)
        last = janssen_column[0][side]
        table = last.left_wall_shear_N + last.right_wall_shear_N
        weight = janssen_column[1]
        assert love_weber == pytest.approx(syy, rel=1e-3)
        if side == "smooth":
            # each particle's balance is good to the force tolerance (1e-4 of the force scale):
            # summed over the ~20 wall particles, 1e-3 of the weight
            assert abs(shear) < 1e-3 * weight and table == 0.0
            w = particle_weights_N(cfg, parts.r_core_mm.to_numpy(), parts.r_mm.to_numpy())
            box = cfg.scene.width_mm * (parts.y_mm + parts.r_mm).max()
            assert syy == pytest.approx(np.sum(w * parts.y_mm.to_numpy()) / box, rel=1e-3)
        else:
            assert shear == pytest.approx(table, rel=1e-2)


def test_the_piston_takes_over_a_particle_that_sticks_to_a_side_wall():
    """A particle in the top corner sticks to a friction side wall (its vertical axis held by the
    wall's tangential law) when the piston comes down past its rim: the crossing check must catch
    it on that axis too, the piston's normal support replacing the wall's stick (found in
    pervious-pc025 at mu 1.0: "particle 157 left the container" above the piston)."""
    from kernels import records as R
    from kernels.verification import verify_supports

    r, width, height = 1.0, 10.0, 10.0
    walls = R.box_walls(width, height, 0.05, (R.FRICTION, R.FRICTION, R.SMOOTH, R.SMOOTH),
                        (1.0, 1.0, 0.0, 0.0))  # fmt: skip
    x0 = np.array([[r, height - r - 0.01]])  # touching the left wall, 0.01 below the piston
    contacts = R.new_contacts(1, 2, 4)
    contacts.support[0] = (0, 0)  # left wall: normal on x, stick on y
    contacts.tangent[0, 1] = 0
    off_new = np.array([0.0, -width, 0.0, -(height - 0.05)])  # the piston 0.05 down: 0.04 past
    u = np.zeros((1, 2))
    g = np.zeros(2)
    changes = verify_supports(x0, u, np.array([r]), walls, off_new, 1.0, g, np.array([0]), 0.0,
                              1e-12, 1e-9, False, contacts, 25.0, 1e-12,
                              R.wall_friction(walls), False)  # fmt: skip
    assert changes == 1
    assert contacts.support[0, 1] == 3 and contacts.tangent[0, 1] == R.NO_WALL
    assert contacts.slip[0, 1] == 0.0 and contacts.support[0, 0] == 0  # still on the side wall
    # put back on the piston's surface: its rim at the new piston height
    assert contacts.prescribed[0, 1] == pytest.approx(-0.04, abs=1e-12)


@pytest.mark.parametrize("law", ["fixed", "friction"])
def test_a_particle_caught_again_after_a_release_is_a_roller_until_the_step_ends(law):
    """On a fixed (or friction) floor a particle whose support pulls (tension past the wall's
    strength) is released with its hold along the floor; caught crossing the floor again in the same
    step, it gets the normal support only, and its hold along the floor returns at the next step
    (docs/model.md, Wall laws: held in both directions such a particle pulled on the wall, free it
    crossed it, and the tensile holds glued a load-controlled packing to fixed walls). A first catch
    holds both directions."""
    from kernels import records as R
    from kernels.verification import refresh_supports, verify_supports

    r, width, height = 1.0, 10.0, 10.0
    code = R.WALL_LAWS[law]
    walls = R.box_walls(width, height, 0.05, (R.SMOOTH, R.SMOOTH, code, R.SMOOTH), (0.0, 0.0, 0.5, 0.0))
    x0 = np.array([[5.0, r]])  # on the floor, in the middle
    rp = np.array([r])
    perm = np.array([0])
    off_new = np.array([0.0, -width, 0.0, -height])
    contacts = R.new_contacts(1, 2, 4)
    contacts.support[0] = (2, 2)  # the floor: normal on y, held along x
    contacts.tangent[0, 0] = 2
    u = np.zeros((1, 2))
    g = np.array([0.0, 0.5])  # the floor's reaction -g[1] = -0.5 N: it pulls the particle down

    def verify(contacts, g, u):
        return verify_supports(x0, u, rp, walls, off_new, 1.0, g, perm, 0.0, 1e-9, 1e-9, True,
                               contacts, 25.0, 1e-9, R.wall_friction(walls), False)  # fmt: skip

    assert verify(contacts, g, u) == 1  # released, with its hold along the floor
    assert (contacts.support[0] == R.NO_WALL).all() and contacts.tangent[0, 0] == R.NO_WALL
    u[0] = (0.03, -0.02)  # the free solve takes it 0.02 mm through the floor
    assert verify(contacts, np.zeros(2), u) == 1  # caught again
    assert contacts.support[0, 1] == 2 and contacts.prescribed[0, 1] == 0.0  # back on the floor
    assert contacts.support[0, 0] == R.NO_WALL and contacts.tangent[0, 0] == R.NO_WALL  # a roller
    refresh_supports(x0 + u, rp, walls, off_new, 1.0, contacts)  # the next step: held along it again
    assert contacts.tangent[0, 0] == 2 and contacts.support[0, 0] == 2 and contacts.slip[0, 0] == 0.0
    # a first catch (no release in the step) holds it along the floor where the solve put it
    contacts = R.new_contacts(1, 2, 4)
    assert verify(contacts, np.zeros(2), u) == 1
    assert contacts.support[0, 1] == 2 and contacts.tangent[0, 0] == 2
    assert contacts.support[0, 0] == 2 and contacts.prescribed[0, 0] == 0.03
