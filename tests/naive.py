"""Slow, obviously-correct twins of the kernels, for tests on tiny inputs.

Each section belongs to one kernel module; append new sections below, each under its own heading.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import nnls as scipy_nnls

# =============================================================================================
# Stage 1: kernels/deposition.py (random fall, statics, Hertz)
# =============================================================================================

FLOOR, LEFT_WALL, RIGHT_WALL = -2, -3, -4


def naive_hertz_overlap(force_N, r_i_mm, r_j_mm, modulus_MPa):
    """Eq. 1 written out: a = (3 F R* / (4 E*))^(1/3), delta = a^2 / R*."""
    r_star = 1.0 / (1.0 / r_i_mm + 1.0 / r_j_mm)
    a = np.cbrt(3.0 * force_N * r_star / (4.0 * modulus_MPa))
    return a**2 / r_star


def naive_contacts(px, py, rp, x, y, r, width, tol=1e-6, skip=-1):
    """All disks, floor and walls touching disk (px, py, rp), by brute force: (ids, normals)."""
    ids, normals = [], []
    if py - rp <= tol:
        ids.append(FLOOR)
        normals.append((0.0, 1.0))
    if px - rp <= tol:
        ids.append(LEFT_WALL)
        normals.append((1.0, 0.0))
    if width - px - rp <= tol:
        ids.append(RIGHT_WALL)
        normals.append((-1.0, 0.0))
    for j in range(len(x)):
        if j == skip:
            continue
        d = math.hypot(px - x[j], py - y[j])
        if 0 < d and d - rp - r[j] <= tol:
            ids.append(j)
            normals.append(((px - x[j]) / d, (py - y[j]) / d))
    return ids, np.array(normals, dtype=float).reshape(-1, 2)


def naive_statics(normals, weight=1.0):
    """Dense NNLS (scipy) of sum_k f_k n_k = (0, weight): (reactions, relative residual)."""
    if len(normals) == 0:
        return np.zeros(0), 1.0
    f, res = scipy_nnls(np.asarray(normals, float).T, np.array([0.0, weight]))
    return f, res / weight


def naive_fall(px, py, rp, x, y, r):
    """First contact of a vertical fall from (px, py), checking every disk: (event, y_rest)."""
    best, best_y = FLOOR, rp
    for j in range(len(x)):
        d = rp + r[j]
        dx = px - x[j]
        if abs(dx) < d:
            yc = y[j] + math.sqrt(d * d - dx * dx)
            if best_y < yc < py - 1e-12:
                best, best_y = j, yc
    return best, best_y


def naive_roll(px, py, rp, k, x, y, r, width, samples=200_001):
    """Roll about pivot k by sampling the arc finely; the first sample that touches or crosses
    something, or the equator. Returns (event, x, y) at the sample before the crossing, accurate to
    the sampling step (pi / samples * (rp + r[k]))."""
    big_l = rp + r[k]
    th0 = math.atan2(py - y[k], px - x[k])
    if px >= x[k]:
        ths = np.linspace(th0, 0.0, samples)
    else:
        ths = np.linspace(th0, math.pi, samples)
    cx = x[k] + big_l * np.cos(ths)
    cy = y[k] + big_l * np.sin(ths)
    first = samples - 1
    event = -1
    hit = np.flatnonzero(cy - rp < 0)
    if len(hit) and hit[0] < first:
        first, event = hit[0], FLOOR
    hit = np.flatnonzero(cx - rp < 0)
    if len(hit) and hit[0] < first:
        first, event = hit[0], LEFT_WALL
    hit = np.flatnonzero(width - cx - rp < 0)
    if len(hit) and hit[0] < first:
        first, event = hit[0], RIGHT_WALL
    for m in range(len(x)):
        if m == k:
            continue
        gap = np.hypot(cx - x[m], cy - y[m]) - rp - r[m]
        hit = np.flatnonzero(gap[1:] < 0) + 1  # the start may be touching m already
        if len(hit) and hit[0] < first:
            first, event = hit[0], m
    i = max(first - 1, 0) if event != -1 else first
    return event, float(cx[i]), float(cy[i])


def naive_stable(i, x, y, r, width, alive=None, tol=1e-6):
    """Disk i rests on the floor, a wall or contacts whose compressive reactions bear its weight."""
    alive = np.ones(len(x), bool) if alive is None else alive
    xs, ys, rs = x.copy(), y.copy(), r.copy()
    xs[~alive] = 1e300  # dead disks touch nothing
    ids, normals = naive_contacts(x[i], y[i], r[i], xs, ys, rs, width, tol=tol, skip=i)
    if len(ids) == 0:
        return False
    _, res = naive_statics(normals)
    return res <= 1e-6


def naive_core_overlap(x, y, r_core):
    """Largest overlap of two cores over all pairs (0 if none)."""
    worst = 0.0
    for i in range(len(x)):
        d = np.hypot(x[i + 1 :] - x[i], y[i + 1 :] - y[i])
        ov = r_core[i] + r_core[i + 1 :] - d
        if len(ov):
            worst = max(worst, float(ov.max()))
    return worst


def naive_overlaps(x, y, r):
    """All pairwise total-radius overlaps > 0: list of (i, j, overlap_mm)."""
    out = []
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            ov = r[i] + r[j] - math.hypot(x[i] - x[j], y[i] - y[j])
            if ov > 0:
                out.append((i, j, ov))
    return out


# =============================================================================================
# Stage 2: kernels/contact.py and kernels/laws.py (contact geometry of Fig. 10, bar laws)
# Plain trigonometry and numerical integration, no cancellation-aware algebra: these twins are
# checked against the kernels on ordinary inputs; tiny overlaps are checked against asymptotics.
# =============================================================================================

from scipy import integrate as _integrate  # noqa: E402
from scipy import optimize as _optimize  # noqa: E402


def naive_lens_area(d, r1, r2):
    """Overlap area of two disks by quad over y of the horizontal overlap width."""
    ymax = min(r1, r2)

    def width(y):
        c1 = math.sqrt(max(r1 * r1 - y * y, 0.0))
        c2 = math.sqrt(max(r2 * r2 - y * y, 0.0))
        lo = max(-c1, d - c2)
        hi = min(c1, d + c2)
        return max(hi - lo, 0.0)

    pts = None
    if abs(r1 - r2) < d < r1 + r2:
        a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
        pts = [math.sqrt(r1 * r1 - a * a)]
    val, _ = _integrate.quad(width, 0.0, ymax, points=pts, epsabs=0.0, epsrel=1e-12, limit=200)
    return 2.0 * val


def naive_points(d, r1, r2, w):
    """Lens tip T and the cusp points P2 (on circle i), P3 (on circle j) by plain trigonometry."""
    a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    h = math.sqrt(r1 * r1 - a * a)
    th1 = math.atan2(h, a)
    th2 = math.atan2(h, d - a)
    t = np.array([a, h])
    p2 = np.array([r1 * math.cos(th1 + w), r1 * math.sin(th1 + w)])
    p3 = np.array([d - r2 * math.cos(th2 + w), r2 * math.sin(th2 + w)])
    return t, p2, p3


def naive_cusp_area(d, r1, r2, w):
    """Area of the part of triangle (T, P2, P3) that lies outside both disks.

    Integrated over rays from T: along the ray T + s (Q - T), Q on the segment P2P3, each disk
    (whose circle passes through T) is entered at s = 0 and left at s_k = -2 (T - C_k).v / |v|^2,
    so the part outside both is s in [max(s_i, s_j, 0), 1]; the area element of a fan from T is
    (1 - s0^2) |(Q - T) x (P3 - P2)| / 2 du. This equals the kernel's G(w) while the construction
    is valid and departs from it beyond the cap.
    """
    t, p2, p3 = naive_points(d, r1, r2, w)
    ci = np.array([0.0, 0.0])
    cj = np.array([d, 0.0])
    e = p3 - p2

    def integrand(u):
        q = p2 + u * e
        v = q - t
        vv = float(v @ v)
        if vv == 0.0:
            return 0.0
        s0 = max(0.0, -2.0 * float((t - ci) @ v) / vv, -2.0 * float((t - cj) @ v) / vv)
        s0 = min(s0, 1.0)
        return 0.5 * (1.0 - s0 * s0) * abs(v[0] * e[1] - v[1] * e[0])

    # the integrand has kinks where a ray is tangent to a circle at T ((T - C).v = 0, linear in u)
    cuts = [0.0, 1.0]
    for cc in (ci, cj):
        den = float((t - cc) @ e)
        if den != 0.0:
            uc = -float((t - cc) @ (p2 - t)) / den
            if 0.0 < uc < 1.0:
                cuts.append(uc)
    cuts.sort()
    val = 0.0
    for u0, u1 in zip(cuts[:-1], cuts[1:], strict=True):
        part, _ = _integrate.quad(integrand, u0, u1, epsabs=0.0, epsrel=1e-12, limit=400)
        val += part
    return val


def naive_cap(d, r1, r2, n=2000):
    """First w at which the segment P2P3 stops leaving the circles outwards (Fig. 10 validity).

    With u_i the parameter of the point of the line P2P3 nearest to centre i (0 at P2, 1 at P3),
    the segment stays outside disk i iff u_i <= 0 (P2 is its nearest point); likewise from P3 for
    disk j. Scanned on a grid, refined by brentq; plain vectors, independent of the kernel's
    half-angle margins.
    """
    a = (d * d + r1 * r1 - r2 * r2) / (2 * d)
    h = math.sqrt(r1 * r1 - a * a)
    w_hi = math.pi - max(math.atan2(h, a), math.atan2(h, d - a))
    ci = np.array([0.0, 0.0])
    cj = np.array([d, 0.0])

    def excess(w):
        _, p2, p3 = naive_points(d, r1, r2, w)
        e = p3 - p2
        ee = float(e @ e)
        return max(float((ci - p2) @ e) / ee, float((cj - p3) @ (-e)) / ee)

    ws = np.linspace(0.0, w_hi, n + 1)[1:]
    vals = np.array([excess(w) for w in ws])
    k = int(np.argmax(vals > 0.0))
    lo = ws[k - 1] if k > 0 else ws[0] * 1e-6
    return _optimize.brentq(excess, lo, ws[k], xtol=1e-15, rtol=1e-14)


def naive_redistribution_angle(d, r1, r2):
    """(w, capped): solve naive_cusp_area(w) = A1/2 by brentq below the naive cap."""
    target = 0.5 * naive_lens_area(d, r1, r2)
    w_cap = naive_cap(d, r1, r2)
    if naive_cusp_area(d, r1, r2, w_cap) < target:
        return w_cap, True
    w = _optimize.brentq(lambda w: naive_cusp_area(d, r1, r2, w) - target, 1e-300, w_cap,
                         xtol=1e-15, rtol=1e-13)
    return w, False


def naive_raw_contact_length(d, r1, r2):
    """lc = y_P2 + y_P3 of the naive construction (Fig. 10), before any envelope."""
    w, _ = naive_redistribution_angle(d, r1, r2)
    _, p2, p3 = naive_points(d, r1, r2, w)
    return p2[1] + p3[1]


def naive_bar_force(d, d_start, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, lc=None):
    """The bar law written out directly (Fig. 8, Eq. 8-13, section 3.3) with the naive geometry.

    ``lc`` may be passed in (e.g. the envelope value) to test the law apart from the geometry.
    Every bar carries the virtual spring; a tensile contact leaves only it. Returns (N, type).
    """
    n_virtual = kv * (d_start - d)
    rs = rp_i + rp_j
    rc = rc_i + rc_j
    if rc > 0 and d <= rc:
        kind = 2
    elif d < rs:
        kind = 1
    else:
        return n_virtual, 0
    n = 0.0
    if rs > rc:
        if lc is None:
            lc = naive_raw_contact_length(d, rp_i, rp_j)
        eps = (rs - d) / rs
        eps_dot = (d_start - d) / (dt * rs)
        sigma = E * eps + eta * eps_dot
        n += sigma * math.pi * (lc / 2) ** 2
    if kind == 2:
        rbar = (rc_i**2 + rc_j**2) / (rc_i + rc_j)
        n += ks * math.pi * rbar**2 * (rc - d)
    if n < 0:
        return n_virtual, 0
    return n + n_virtual, kind



# =============================================================================================
# Stage 2: kernels/stepper.py, assembly.py, verification.py (one compaction step, dense)
#
# Plain NumPy, written for clarity: a fresh scipy Delaunay triangulation every step, a dense
# 2n x 2n tangent stiffness (degree of freedom 2 i is x of particle i, 2 i + 1 its y), and
# numpy.linalg.solve for the Newton corrections. The rules follow docs/model.md (Stage 2); the
# constants below are the numbers it states, written here rather than imported from the kernels.
#
# Left out, because they change the cost of a step but not its converged answer (each is
# documented in docs/model.md as such):
# - the Newton predictor: the first solve of every step starts from zero free increments (the
#   imposed increments of the supports are set exactly), the re-solves after a support change
#   from the last solution, as in the kernel;
# - the factor reuse (MAX_CHEAP): every correction solves with the tangent of its own iterate;
# - the take-back of the first solution when the verifications return to its supports: the twin
#   solves that problem again;
# - the warm starts of the redistribution angle and the envelope table of the binder law: the
#   twin calls kernels.laws.bar_force / binder_force with their defaults (cold angle solve,
#   envelope found as needed), which give the same values to the 1e-12 of the angle solve;
# - the Delaunay validity check and the reuse of recent triangulations: the twin triangulates
#   the centres afresh every step (by the Delaunay lemma the kernel's check gives the same
#   triangulation except at co-circular ties; naive_delaunay_edges reports how close to a tie a
#   step is, and the tests choose scenes far from one);
# - the band ordering (reverse Cuthill-McKee) and the skyline Cholesky.
# Kept, because they change the answer (or whether there is one): freezing of the bar types after
# FREEZE_AFTER iterations, the tangent clamp max(kt, kv) (it changes the path, and the round-off
# floor through |diag K|), backtracking (it changes the path across kinks), the round-off floors
# of both convergence tests, the tension / crossing verifications with the hold of a support
# caught again, the push-apart of core overlaps, the cut-off widening on a singular matrix and
# the MAX_MOVE refusal.
# ======================================================================================



from scipy.spatial import Delaunay as _Delaunay  # noqa: E402
from scipy.spatial import QhullError as _QhullError  # noqa: E402

from kernels import laws as _laws  # noqa: E402

NAIVE_FREEZE_AFTER = 4  # Newton iterations with free bar typing (docs/model.md, Kinks)
NAIVE_RELEASE_AFTER = 8  # ... and before a frozen contact snapping off in tension is released
NAIVE_BACKTRACK_GROWTH = 2.0  # a correction that more than doubles |g_free| is halved ...
NAIVE_MIN_STEP_SHARE = 1.0 / 16.0  # ... down to 1/16 of it
NAIVE_TRUST_MOVE = 0.25  # a correction moves no particle more than this x its radius (scaled)
NAIVE_ROUNDOFF = 64.0  # ulps of the box size in the round-off floors
NAIVE_HOLD_STEPS = 25  # a support caught again is held this many steps ...
NAIVE_HOLD_SHARE = 1e-2  # ... unless its tension exceeds this share of the reactions
NAIVE_MAX_MOVE = 0.5  # largest move in one step, in particle radii
NAIVE_PIVOT_RTOL = 1e-13  # a mechanism: a pivot of the Jacobi-scaled K below this
_EPS = float(np.finfo(float).eps)
_FREE, _LEFT, _RIGHT, _FLOOR, _PISTON = 0, 1, 2, 1, 2  # support codes (kernels.verification)


class NaiveStage2Error(RuntimeError):
    """The twin's counterpart of a SimulationError (mechanism, no convergence, too far, ...)."""


def naive_step_schedule(displacement_mm, velocity_mm_s, dt_s):
    """Whole number of equal piston steps (docs/model.md, Time steps): (n, dz, dt used)."""
    n = max(1, int(round(displacement_mm / (velocity_mm_s * dt_s))))
    dz = displacement_mm / n
    return n, dz, dz / velocity_mm_s


def naive_sphere_weights_N(rc, rp, core_density_kg_m3, binder_density_kg_m3):
    """Self-weight of the sphere each disk stands for [N] (t/mm^3 = 1e-12 kg/m^3, g = 9810)."""
    vc = 4.0 / 3.0 * math.pi * rc**3
    vb = 4.0 / 3.0 * math.pi * (rp**3 - rc**3)
    return (vc * core_density_kg_m3 + vb * binder_density_kg_m3) * 1e-12 * 9810.0


def naive_delaunay_edges(x, y):
    """Edges (i < j, sorted) of the Delaunay triangulation of the centres, and the tie margin.

    Fewer than three centres, or all on one line, have no triangulation: then all pairs (up to
    three) or the chain of neighbours along the line, as docs/model.md says. The margin is the
    smallest |in-circle determinant| over the interior edges, relative to the fourth power of the
    mean distance: near 0 the triangulation is near a co-circular tie, where the kernel may keep
    the other diagonal (inf when there is no interior edge).
    """
    n = len(x)
    pts = np.column_stack([x, y])
    tri = None
    if n >= 3:
        try:
            tri = _Delaunay(pts)
        except _QhullError:
            tri = None
    if tri is None or len(tri.simplices) == 0:
        if n <= 3:
            return sorted((i, j) for i in range(n) for j in range(i + 1, n)), math.inf
        axis = int(np.argmax(np.ptp(pts, axis=0)))
        order = np.argsort(pts[:, axis], kind="stable")
        # (the kernel keeps the chain in line order; sorted here, which only matters to the
        # order of the core push-aparts, and not at all when the particles are numbered along it)
        chain = zip(order[:-1].tolist(), order[1:].tolist(), strict=True)
        return sorted((min(a, b), max(a, b)) for a, b in chain), math.inf
    if len(tri.coplanar):
        raise NaiveStage2Error("a centre left out by Qhull (co-circular): choose another scene")
    edges = set()
    for s in tri.simplices:
        for a, b in ((s[0], s[1]), (s[1], s[2]), (s[2], s[0])):
            edges.add((int(min(a, b)), int(max(a, b))))
    edges = sorted(edges)
    # tie margin: for each pair of neighbouring triangles, the in-circle test of the far vertex
    scale = np.mean([math.hypot(x[j] - x[i], y[j] - y[i]) for i, j in edges])
    margin = math.inf
    for t, s in enumerate(tri.simplices):
        for k in range(3):
            u = tri.neighbors[t, k]
            if u <= t:
                continue
            far = [v for v in tri.simplices[u] if v not in s][0]
            a, b, c = (pts[v] for v in s)
            if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0:
                b, c = c, b
            rows = [[*(p - pts[far]), float((p - pts[far]) @ (p - pts[far]))] for p in (a, b, c)]
            margin = min(margin, abs(float(np.linalg.det(np.array(rows)))) / scale**4)
    return edges, margin


def naive_frozen_bar_force(d, d0, rc_i, rc_j, rp_i, rp_j, ks, E, eta, dt, kv, typ, release=False):
    """The bar law with the contact / virtual state ``typ`` of the last iteration held fixed.

    Written from the rule of docs/model.md (Kinks): a virtual bar keeps only its virtual spring,
    unless its cores come to overlap (then it becomes a core bar); a contact bar keeps its binder
    law (and within Ric_i + Ric_j, or when it was a core bar, its core spring) without the tension
    cut-off; with ``release``, a binder contact in tension whose tangent is below kv is a virtual
    bar. Returns (N, kt, type).
    """
    n = kv * (d0 - d)
    kt = kv
    rcs = rc_i + rc_j
    rps = rp_i + rp_j
    cores_overlap = rcs > 0.0 and d <= rcs
    if typ == 0 and not cores_overlap:
        return n, kt, 0
    out = 1
    if rps > rcs and d < rps:
        nb, kb = _laws.binder_force(d, d0, rp_i, rp_j, E, eta, dt)
        n += nb
        kt += kb
    if rcs > 0.0 and (cores_overlap or typ == 2):
        rbar = (rc_i**2 + rc_j**2) / rcs
        k = ks * math.pi * rbar**2
        n += k * (rcs - d)
        kt += k
        out = 2
    if release and out == 1 and n < 0.0 and kt < kv:
        return kv * (d0 - d), kv, 0
    return n, kt, out


def naive_assemble(x0, y0, u, bars, rc, rp, mat, kv, fext_y, wall_x, wall_y, frozen_types=None,
                   release=False):  # fmt: skip
    """Dense out-of-balance force g (2n) and tangent K = -dg/du (2n x 2n) of the lattice.

    Each bar keeps its start direction n; its length is d = d0 + n . (u_j - u_i) (the incremental
    lattice, docs/model.md). N (compressive positive) pushes j along +n and i along -n. The
    matrix takes max(kt, kv) per bar (the forces stay exact). Virtual wall bars add -kv u on
    their degree of freedom. ``mat`` = (ks, E, eta, dt). Returns g, K, and per bar (N, type, d).
    """
    ks, E, eta, dt = mat
    n = len(x0)
    g = np.zeros(2 * n)
    K = np.zeros((2 * n, 2 * n))
    g[1::2] += fext_y
    for i in range(n):
        if wall_x[i]:
            g[2 * i] -= kv * u[2 * i]
            K[2 * i, 2 * i] += kv
        if wall_y[i]:
            g[2 * i + 1] -= kv * u[2 * i + 1]
            K[2 * i + 1, 2 * i + 1] += kv
    forces, types, lengths = [], [], []
    for e, (i, j) in enumerate(bars):
        c = np.array([x0[j] - x0[i], y0[j] - y0[i]])
        d0 = float(np.linalg.norm(c))
        nvec = c / d0
        d = d0 + float(nvec @ (u[2 * j : 2 * j + 2] - u[2 * i : 2 * i + 2]))
        if frozen_types is None:
            N, kt, typ = _laws.bar_force(d, d0, rc[i], rc[j], rp[i], rp[j], ks, E, eta, dt, kv)
        else:
            N, kt, typ = naive_frozen_bar_force(
                d, d0, rc[i], rc[j], rp[i], rp[j], ks, E, eta, dt, kv, frozen_types[e], release
            )
        forces.append(N)
        types.append(int(typ))
        lengths.append(d)
        dofs = [2 * i, 2 * i + 1, 2 * j, 2 * j + 1]
        b = np.concatenate([-nvec, nvec])  # dd/du over (u_i, u_j)
        g[dofs] += N * b
        K[np.ix_(dofs, dofs)] += max(kt, kv) * np.outer(b, b)
    return g, K, np.array(forces), np.array(types, dtype=int), np.array(lengths)


def naive_newton(x0, y0, u, fixed, bars, rc, rp, mat, kv, fext_y, wall_x, wall_y, tol, max_it,
                 lscale):
    """Newton-Raphson on the step's increments ``u`` (updated in place; fixed entries are set).

    Converged when the out-of-balance force at the free degrees of freedom relative to
    fref = |reactions| + |loads| and the last correction relative to |u| are both below ``tol``,
    with the round-off floors of docs/model.md: fref >= 64 eps L |diag K_free| / tol and the
    correction test passes below 64 eps L sqrt(2n). Returns a dict with g, the bar forces, types
    and lengths at the accepted state, res, fref and flags of what fired (frozen, backtracked).
    Raises NaiveStage2Error("singular") or ("no convergence").
    """
    n2 = len(u)
    free = ~fixed
    dfloor = NAIVE_ROUNDOFF * _EPS * lscale * math.sqrt(n2)
    du = np.zeros(n2)
    dnorm, unorm, lam, r_prev = math.inf, 0.0, 1.0, math.inf
    it = 0
    types = None
    info = {"frozen": False, "backtracked": 0, "clipped": 0}
    while True:
        frozen = it >= NAIVE_FREEZE_AFTER
        info["frozen"] |= frozen
        g, K, N, types, d = naive_assemble(
            x0, y0, u, bars, rc, rp, mat, kv, fext_y, wall_x, wall_y, types if frozen else None,
            it >= NAIVE_RELEASE_AFTER,
        )
        ffloor = NAIVE_ROUNDOFF * _EPS * lscale * float(np.linalg.norm(np.diag(K)[free]))
        fref = float(np.linalg.norm(g[fixed]) + np.linalg.norm(fext_y))
        fref = max(fref, ffloor / tol)
        rfree = float(np.linalg.norm(g[free]))
        res = rfree / fref if fref > 0.0 else (0.0 if rfree == 0.0 else math.inf)
        if it > 0 and res <= tol and dnorm <= max(tol * unorm, dfloor):
            info.update(g=g, K=K, N=N, types=types, d=d, res=res, fref=fref, iterations=it)
            return info
        if it >= max_it:
            raise NaiveStage2Error(f"no convergence: res {res:.3g}, correction {dnorm:.3g}")
        if it > 0 and rfree > NAIVE_BACKTRACK_GROWTH * r_prev and lam > NAIVE_MIN_STEP_SHARE:
            lam *= 0.5  # take back half of the last applied share of the correction
            u[free] -= lam * du[free]
            dnorm *= 0.5
            info["backtracked"] += 1
            continue
        r_prev, lam = rfree, 1.0
        it += 1
        Kff = K[np.ix_(free, free)]
        dg = np.diag(Kff)
        if np.any(dg <= 0.0):
            raise NaiveStage2Error("singular")
        scaled = Kff / np.sqrt(np.outer(dg, dg))  # Jacobi scaling: unit diagonal
        if np.linalg.eigvalsh(scaled).min() < NAIVE_PIVOT_RTOL:
            raise NaiveStage2Error("singular")
        du = np.zeros(n2)
        du[free] = np.linalg.solve(Kff, g[free])
        move = np.hypot(du[0::2], du[1::2]) / (NAIVE_TRUST_MOVE * rp)  # (x, y) pairs per particle
        if move.max() > 1.0:
            du /= move.max()
            info["clipped"] += 1
        u[free] += du[free]
        dnorm = float(np.linalg.norm(du[free]))
        unorm = float(np.linalg.norm(u))


def naive_prescribed(x0, y0, rp, width, h_new, fix_x, fix_y):
    """Increments that put each supported rim on its wall (the piston at h_new)."""
    px = np.where(fix_x == _LEFT, rp - x0, np.where(fix_x == _RIGHT, width - rp - x0, 0.0))
    py = np.where(fix_y == _FLOOR, rp - y0, np.where(fix_y == _PISTON, h_new - rp - y0, 0.0))
    return px, py


def naive_first_supports(x0, y0, rp, width, h_old, stol):
    """Step 1: every rim within stol of a wall, the floor or the piston (piston before floor)."""
    fix_x = np.where(x0 - rp <= stol, _LEFT, np.where(x0 + rp >= width - stol, _RIGHT, _FREE))
    fix_y = np.where(y0 + rp >= h_old - stol, _PISTON, np.where(y0 - rp <= stol, _FLOOR, _FREE))
    return fix_x.astype(int), fix_y.astype(int)


def naive_wall_bars(x0, y0, rp, width, h_old, cutoff, fix_x, fix_y):
    """Virtual wall bars: a free degree of freedom whose centre is within cutoff Rp of a wall."""
    lim = cutoff * rp
    wx = np.where(fix_x != _FREE, _FREE,
                  np.where(x0 < lim, _LEFT, np.where(width - x0 < lim, _RIGHT, _FREE)))
    wy = np.where(fix_y != _FREE, _FREE,
                  np.where(y0 < lim, _FLOOR, np.where(h_old - y0 < lim, _PISTON, _FREE)))
    return wx.astype(int), wy.astype(int)


def naive_reactions(g, u, fix_x, fix_y, wall_x, wall_y, kv):
    """(base, left, right, piston), compressive positive: -g at supports, -kv u of wall bars."""
    rx, ry = -g[0::2], -g[1::2]
    ux, uy = u[0::2], u[1::2]
    base = ry[fix_y == _FLOOR].sum() - kv * uy[wall_y == _FLOOR].sum()
    left = rx[fix_x == _LEFT].sum() - kv * ux[wall_x == _LEFT].sum()
    right = -rx[fix_x == _RIGHT].sum() + kv * ux[wall_x == _RIGHT].sum()
    top = -ry[fix_y == _PISTON].sum() + kv * uy[wall_y == _PISTON].sum()
    return np.array([base, left, right, top])


def naive_verify(x0, y0, u, rp, width, h_new, g, strength, ftol, ctol, allow_release, fix_x,
                 fix_y, released, step, hold_until, hold_ftol):
    """Fig. 7a/b: release supports pulled beyond the tensile strength, support crossings.

    A support released and caught again in the same step keeps its support (``released`` = 2) and
    is held for NAIVE_HOLD_STEPS steps, during which only a tension beyond ``hold_ftol`` releases
    it. Updates the supports in place; returns (changes, events) with events a list of
    ("release" | "catch" | "catch again", particle, axis).
    """
    events = []
    for i in range(len(x0)):
        r = (-g[2 * i], -g[2 * i + 1])
        if allow_release and released[i] < 2:
            lim = strength + (max(hold_ftol, ftol) if step < hold_until[i] else ftol)
            pulls_x = (fix_x[i] == _LEFT and r[0] < -lim) or (fix_x[i] == _RIGHT and r[0] > lim)
            pulls_y = (fix_y[i] == _FLOOR and r[1] < -lim) or (fix_y[i] == _PISTON and r[1] > lim)
            if pulls_x:
                fix_x[i] = _FREE
                released[i] += 1
                events.append(("release", i, "x"))
            if pulls_y:
                fix_y[i] = _FREE
                released[i] += 1
                events.append(("release", i, "y"))
        for axis, fix, c, lo, hi, codes in (
            ("x", fix_x, x0[i] + u[2 * i], 0.0, width, (_LEFT, _RIGHT)),
            ("y", fix_y, y0[i] + u[2 * i + 1], 0.0, h_new, (_FLOOR, _PISTON)),
        ):
            if fix[i] != _FREE:
                continue
            if c - rp[i] < lo - ctol:
                fix[i] = codes[0]
            elif c + rp[i] > hi + ctol:
                fix[i] = codes[1]
            else:
                continue
            if released[i] > 0:
                released[i] = 2
                hold_until[i] = step + NAIVE_HOLD_STEPS
                events.append(("catch again", i, axis))
            else:
                events.append(("catch", i, axis))
    return len(events), events


def naive_push_apart(x, y, rc, rp, width, h, bars, rtol):
    """Fig. 7c: move both ends of a core overlap beyond rtol (Ric_i + Ric_j) apart by half of it,
    bar by bar in (i, j) order, keeping every centre within Rp of the walls. Returns (worst
    overlap, number of pushes)."""

    def inside(c, r, length):
        return 0.5 * length if length <= 2 * r else min(max(c, r), length - r)

    worst, pushes = 0.0, 0
    for i, j in bars:
        rcs = rc[i] + rc[j]
        if rcs <= 0.0:
            continue
        dx, dy = x[j] - x[i], y[j] - y[i]
        d = math.hypot(dx, dy)
        ov = rcs - d
        worst = max(worst, ov)
        if ov > rtol * rcs and d > 0.0:
            sx, sy = 0.5 * ov * dx / d, 0.5 * ov * dy / d
            x[i], y[i] = inside(x[i] - sx, rp[i], width), inside(y[i] - sy, rp[i], h)
            x[j], y[j] = inside(x[j] + sx, rp[j], width), inside(y[j] + sy, rp[j], h)
            pushes += 1
    return worst, pushes


def naive_geometric_type(d, rcs, rps):
    """Fig. 8 by length: 2 core (d <= Ric_i + Ric_j), 1 binder (d < Rp_i + Rp_j), 0 none."""
    if rcs > 0.0 and d <= rcs:
        return 2
    return 1 if d < rps else 0


def naive_compaction(x, y, rc, rp, width, h0, n_steps, dz, dt, mat, kv, fext_y, strength,
                     cutoff0=1.5, growth=1.25, max_retri=3, tol=1e-4, max_it=50, max_verify=20,
                     overlap_rtol=0.01):
    """The whole stage-2 time loop, dense, step by step; returns one dict per step.

    Every step: triangulate the centres (scipy Delaunay), keep the bars d < c (Rp_i + Rp_j), carry
    the supports (assigned at step 1), add the virtual wall bars, solve by Newton, verify the
    supports and re-solve until nothing changes, widen the cut-off on a singular matrix, then move
    the particles, refuse a move beyond NAIVE_MAX_MOVE radii, push apart core overlaps and record
    the reactions and bar counts (by the linearised bar length of the accepted solve, Fig. 8).
    """
    x = np.array(x, dtype=float)
    y = np.array(y, dtype=float)
    n = len(x)
    scale = float(np.mean(rp))
    stol, ctol = 1e-6 * scale, 1e-9 * scale
    lscale = max(width, h0)
    hold_until = np.zeros(n, dtype=int)
    fix_x = fix_y = None
    out = []
    for step in range(1, n_steps + 1):
        h_old, h_new = h0 - dz * (step - 1), h0 - dz * step
        x0, y0 = x.copy(), y.copy()
        if step == 1:
            fix_x, fix_y = naive_first_supports(x0, y0, rp, width, h_old, stol)
        start_x, start_y = fix_x.copy(), fix_y.copy()
        edges, tie_margin = naive_delaunay_edges(x0, y0)
        cutoff = cutoff0
        events = []
        for retries in range(max_retri + 1):
            bars = [(i, j) for i, j in edges
                    if math.hypot(x0[j] - x0[i], y0[j] - y0[i]) < cutoff * (rp[i] + rp[j])]
            fix_x, fix_y = start_x.copy(), start_y.copy()
            released = np.zeros(n, dtype=int)
            u = np.zeros(2 * n)
            events = []
            sol = None
            try:
                for vl in range(max_verify + 1):
                    wall_x, wall_y = naive_wall_bars(x0, y0, rp, width, h_old, cutoff, fix_x, fix_y)
                    px, py = naive_prescribed(x0, y0, rp, width, h_new, fix_x, fix_y)
                    fixed = np.zeros(2 * n, dtype=bool)
                    fixed[0::2] = fix_x != _FREE
                    fixed[1::2] = fix_y != _FREE
                    u[0::2][fix_x != _FREE] = px[fix_x != _FREE]
                    u[1::2][fix_y != _FREE] = py[fix_y != _FREE]
                    sol = naive_newton(x0, y0, u, fixed, bars, rc, rp, mat, kv, fext_y, wall_x,
                                       wall_y, tol, max_it, lscale)
                    changes, ev = naive_verify(
                        x0, y0, u, rp, width, h_new, sol["g"], strength, tol * sol["fref"], ctol,
                        vl < max_verify, fix_x, fix_y, released, step, hold_until,
                        NAIVE_HOLD_SHARE * sol["fref"],
                    )
                    events += ev
                    if changes == 0:
                        break
                else:
                    raise NaiveStage2Error(f"verifications did not settle at step {step}")
                break
            except NaiveStage2Error as err:
                if str(err) != "singular" or retries == max_retri:
                    raise NaiveStage2Error(f"{err} at step {step}") from None
                cutoff *= growth
        # the accepted state under the bar law typed afresh (no frozen state): near TOL when the
        # freezing did not change the answer; larger where a frozen type (a core spring kept in
        # tension past Ric_i + Ric_j, a tensile contact kept) balances the step
        g_law = naive_assemble(x0, y0, u, bars, rc, rp, mat, kv, fext_y, wall_x, wall_y)[0]
        law_res = float(np.linalg.norm(g_law[~fixed])) / sol["fref"]
        ux, uy = u[0::2], u[1::2]
        if np.any(ux**2 + uy**2 > (NAIVE_MAX_MOVE * rp) ** 2):
            raise NaiveStage2Error(f"a particle moved too far at step {step}")
        x, y = x0 + ux, y0 + uy
        worst, pushes = naive_push_apart(x, y, rc, rp, width, h_new, bars, overlap_rtol)
        react = naive_reactions(sol["g"], u, fix_x, fix_y, wall_x, wall_y, kv)
        geo = [naive_geometric_type(d, rc[i] + rc[j], rp[i] + rp[j])
               for (i, j), d in zip(bars, sol["d"], strict=True)]
        geo = np.array(geo, dtype=int)
        # how close each bar is to a change of its Fig. 8 type, relative to its length
        margins = [abs(d - (rp[i] + rp[j])) / d for (i, j), d in zip(bars, sol["d"], strict=True)]
        margins += [abs(d - (rc[i] + rc[j])) / d for (i, j), d in zip(bars, sol["d"], strict=True)
                    if rc[i] + rc[j] > 0]
        out.append({
            "step": step, "h": h_new, "x0": x0, "y0": y0, "x": x.copy(), "y": y.copy(), "u": u.copy(),
            "bars": bars, "N": sol["N"], "law_types": sol["types"], "d": sol["d"],
            "base": react[0], "left": react[1], "right": react[2], "top": react[3],
            "n_bars": len(bars), "n_none": int(np.sum(geo == 0)), "n_binder": int(np.sum(geo == 1)),
            "n_core": int(np.sum(geo == 2)), "n_tension": int(np.sum((geo > 0) & (sol["types"] == 0))),
            "res": sol["res"], "fref": sol["fref"], "g": sol["g"], "fix_x": fix_x.copy(),
            "fix_y": fix_y.copy(), "wall_x": wall_x, "wall_y": wall_y, "cutoff": cutoff,
            "retries": retries, "events": events, "frozen": sol["frozen"],
            "backtracked": sol["backtracked"], "law_res": law_res, "pushes": pushes, "worst_overlap": worst,
            "tie_margin": tie_margin, "type_margin": min(margins) if margins else math.inf,
        })
    return out


# =============================================================================================
# Contact geometry: test-only views of kernels/contact.py
# Thin Python over the kernels the bar laws run (no second implementation): the lens, cusp,
# margins and cap of the envelope search, the raw construction of the angle solve, the contact
# length with a cold start and no envelope table, and an array wrapper. Tests compare them with
# the naive twins above and with the kernels started differently.
# =============================================================================================

from kernels import contact as _contact  # noqa: E402


def lens_area(d, r1, r2):
    """Area A1 of the overlap lens [mm^2] (Fig. 10); 0 without overlap, the smaller disk's area
    ``pi min(r1, r2)^2`` when one circle lies inside the other."""
    if d >= r1 + r2:
        return 0.0
    if d <= abs(r1 - r2):
        rm = min(r1, r2)
        return math.pi * rm * rm
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    return _contact._lens_area(th1, th2, r1, r2)


def cusp_area(w, d, r1, r2):
    """G(w), the area of one binder-filled cusp at extra angle ``w`` (``kernels.contact._cusp``)."""
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    return _contact._cusp(w, th1 + th2, r1, r2)


def tangency_margins(w, d, r1, r2):
    """(m_i, m_j): ``m >= 0`` iff the segment P2P3 stays outside that disk (``_margin``)."""
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    s = th1 + th2
    return _contact._margin(w, th1, s, d, r2), _contact._margin(w, th2, s, d, r1)


def redistribution_cap(d, r1, r2):
    """The cap ``w_max`` [rad], first root of either tangency margin (``_cap_angle``)."""
    th1, th2, _, _ = _contact.lens_geometry(d, r1, r2)
    w, _ = _contact._cap_angle(d, r1, r2, th1, th2, th1 + th2)
    return w


def redistribution_angle(d, r1, r2):
    """(w, capped) of the angle solve from a cold start; (0, False) without overlap and the
    sentinel (0, True) when one circle lies inside the other (no lens tip)."""
    if d >= r1 + r2:
        return 0.0, False
    if d <= abs(r1 - r2):
        return 0.0, True
    _, _, capped, w, _ = _contact._raw_contact(d, r1, r2, -1.0)
    return w, capped


def raw_contact_length(d, r1, r2):
    """(lc, dlc/dd, capped) of the equal-angle construction before the envelope, cold start."""
    lc, dlc, capped, _, _ = _contact._raw_contact(d, r1, r2, -1.0)
    return lc, dlc, capped


def binder_contact_cached(d, r1, r2, d_peak, lc_peak):
    """(lc, dlc/dd, capped) after the envelope, cold start, with the pair's envelope peak given."""
    lc, dlc, capped, _, _ = _contact.binder_contact_warm(d, r1, r2, d_peak, lc_peak, -1.0)
    return lc, dlc, capped


def binder_contact(d, r1, r2):
    """(lc, dlc/dd, capped) after the envelope, cold start, the peak searched for as needed."""
    return binder_contact_cached(d, r1, r2, -1.0, 0.0)


def binder_contact_length(d, r1, r2):
    """The contact length ``lc`` [mm] of ``binder_contact``."""
    return binder_contact(d, r1, r2)[0]


def contact_lengths(d_mm, r1_mm, r2_mm):
    """``binder_contact`` over arrays (broadcast): (lc, capped), a Python loop.

    Radii must be positive and finite, distances finite and non-negative (ValueError otherwise).
    """
    d, r1, r2 = np.broadcast_arrays(
        np.asarray(d_mm, dtype=np.float64),
        np.asarray(r1_mm, dtype=np.float64),
        np.asarray(r2_mm, dtype=np.float64),
    )
    if np.any(~(r1 > 0.0)) or np.any(~(r2 > 0.0)):
        raise ValueError("contact_lengths: radii must be positive and finite")
    if np.any(~(d >= 0.0)) or not np.all(np.isfinite(d)):
        raise ValueError("contact_lengths: distances must be finite and non-negative")
    lc = np.empty(d.shape)
    capped = np.empty(d.shape, dtype=np.bool_)
    for k in np.ndindex(d.shape):
        lc[k], _, capped[k] = binder_contact(float(d[k]), float(r1[k]), float(r2[k]))
    return lc, capped


def naive_band_pattern(edge_i, edge_j, perm, hb, dim, order):
    """The sparse pattern of kernels.sparse.band_pattern by whole-array numpy (sort and unique over
    every block entry of every particle pair): the reference of its compiled loops.
    """
    n = len(perm)
    pos = np.empty(n, np.int64)
    pos[order] = np.arange(n)
    q = np.empty(dim * n, np.int64)
    for i in range(n):
        for a in range(dim):
            q[dim * perm[i] + a] = dim * pos[i] + a
    # particle pairs: each particle with itself and its lattice neighbours
    pi = np.concatenate([np.arange(n), edge_i, edge_j])
    pj = np.concatenate([np.arange(n), edge_j, edge_i])
    a_ = np.repeat(np.arange(dim), dim)
    b_ = np.tile(np.arange(dim), dim)
    rb = (dim * perm[pi])[:, None] + a_[None, :]  # band rows and columns of every block entry
    cb = (dim * perm[pj])[:, None] + b_[None, :]
    rb, cb = rb.ravel(), cb.ravel()
    keep = rb >= cb  # the lower band holds row >= column
    rb, cb = rb[keep], cb[keep]
    rs, cs = q[rb], q[cb]
    row = np.minimum(rs, cs)  # upper triangle in the sparse order
    col = np.maximum(rs, cs)
    key = np.unique(col * (dim * n) + row, return_index=True)[1]
    row, col, rb, cb = row[key], col[key], rb[key], cb[key]
    order_s = np.lexsort((row, col))
    row, col, rb, cb = row[order_s], col[order_s], rb[order_s], cb[order_s]
    Ap = np.zeros(dim * n + 1, np.int64)
    np.add.at(Ap, col + 1, 1)
    Ap = np.cumsum(Ap)
    return Ap, row.astype(np.int64), rb.astype(np.int64), (hb - (rb - cb)).astype(np.int64), q


# =============================================================================================
# Lattice: kernels/lattice.py (edges of a triangulation)
# =============================================================================================


def naive_lattice_edges(simp, nbrs):
    """The quads, hull loop and sorted edges of counter-clockwise triangles, with numpy and a dict
    (the package's code before kernels.lattice.lattice_edges compiled it)."""
    m = len(simp)
    t_idx = np.repeat(np.arange(m, dtype=np.int64), 3)
    k_idx = np.tile(np.arange(3, dtype=np.int64), m)
    u_idx = nbrs.ravel()
    av = simp[t_idx, (k_idx + 1) % 3]
    bv = simp[t_idx, (k_idx + 2) % 3]
    cv = simp[t_idx, k_idx]
    inner = u_idx > t_idx
    u_in = u_idx[inner]
    dv = simp[u_in].sum(axis=1) - av[inner] - bv[inner]
    quads = np.column_stack([av[inner], bv[inner], cv[inner], dv]).astype(np.int64)
    boundary = u_idx == -1
    start, end = av[boundary], bv[boundary]
    nxt = dict(zip(start.tolist(), end.tolist(), strict=True))
    loop = [int(start[0])]
    cur = nxt[loop[0]]
    while cur != loop[0] and len(loop) <= len(start):
        loop.append(cur)
        cur = nxt[cur]
    ei = np.concatenate([np.minimum(av[inner], bv[inner]), np.minimum(start, end)])
    ej = np.concatenate([np.maximum(av[inner], bv[inner]), np.maximum(start, end)])
    order = np.lexsort((ej, ei))
    return quads, np.array(loop, dtype=np.int64), ei[order], ej[order]
