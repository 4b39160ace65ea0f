"""Stage 1 of the model: the random fall of disks into a box (paper section 2.1, Fig. 1 and 2).

Pure Numba kernels over flat float64/int64 arrays. The caller (``ensemble.packing``) draws every
random number from a ``numpy.random.Generator`` and passes them in; no kernel owns a generator.

Geometry: a box ``0 <= x <= width`` with a rigid floor at ``y = 0``; disk ``i`` has centre
``(x[i], y[i])`` and total radius ``r[i] = Rp_i`` (core plus binder). Two disks touch when their
centre distance equals ``r[i] + r[j]``.

Contact search uses a uniform spatial grid of square cells of side ``cell_mm >= 2 max(r)`` stored as
linked lists (``head[cell]`` is the last disk put in the cell, ``nxt[disk]`` the one before), so a
disk's cost depends only on its neighbourhood, not on how many disks were placed before it.

The rules (docs/model.md, Stage 1):

* drop abscissa: inverse-CDF of a curve over x, recomputed for every disk, with weight proportional
  to the depth of the bed surface below the drop height (the paper's stated intent, Fig. 1a);
* vertical fall to the first contact (Fig. 1b); a floor or wall contact fixes the disk;
* frictionless statics: reactions along the normals through the centre, compressive only, balance
  the weight; solved by a small non-negative least squares (Lawson-Hanson);
* unstable: roll on the circle of radius ``Rp_i + Rp_k`` around the disk touched last, in the
  downward tangent direction (Fig. 1c), until the next contact with a disk, the floor or a wall;
  a frictionless disk cannot stay on the lower half of its pivot, so the roll also ends at the
  pivot's equator, from where the disk falls vertically again;
* stable: the self-weight overlap of Eq. 1 (Hertz) at each supporting contact, with the force of
  each contact equal to its statics reaction; then the disk is fixed.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from kernels._jit import compiled_only, kernel

__all__ = [
    "hertz_overlap",
    "nnls",
    "statics_reactions",
    "build_grid",
    "first_fall_contact",
    "roll_to_next_contact",
    "deposit",
    "stability",
    "removable",
    "first_removable",
    "update_removable",
]

# Event codes of a fall or a roll.
EVENT_NONE = -1  # nothing: the roll reached the pivot's equator
EVENT_FLOOR = -2
EVENT_LEFT_WALL = -3
EVENT_RIGHT_WALL = -4

# Status codes of ``deposit``.
STATUS_FULL = 0  # the bed crossed the stop height everywhere
STATUS_BUDGET = 1  # ran out of disks before that
STATUS_GRID = 2  # a disk came to rest above the grid's top (heap far above the stop height)

_CONTACT_TOL_MM = 1e-7  # gap under which two disks (or a disk and a wall) count as touching
_STATICS_TOL = 1e-7  # relative force-balance residual under which statics is satisfied
_ANGLE_EPS = 1e-10  # rad: a roll event closer than this to the start is the contact we leave
_MAX_CONTACTS = 32


# ---------------------------------------------------------------------------------------------
# Hertz, Eq. 1
# ---------------------------------------------------------------------------------------------
@kernel
def _hertz_overlap(force_N, r_i_mm, r_j_mm, modulus_MPa):
    """Eq. 1: ``a = (3 F R*/(4 E*))^(1/3)``, ``delta = a^2/R*``, ``R* = R_i R_j/(R_i + R_j)``."""
    if force_N <= 0.0 or modulus_MPa <= 0.0:
        return 0.0
    r_star = r_i_mm * r_j_mm / (r_i_mm + r_j_mm)
    a = (3.0 * force_N * r_star / (4.0 * modulus_MPa)) ** (1.0 / 3.0)
    return a * a / r_star


def hertz_overlap(force_N: float, r_i_mm: float, r_j_mm: float, modulus_MPa: float) -> float:
    """Self-weight overlap of two disks pressed by ``force_N`` (paper Eq. 1, Hertz).

    Parameters
    ----------
    force_N : float
        Compressive contact force; zero or negative gives no overlap.
    r_i_mm, r_j_mm : float
        Radii of the two disks (``R*`` is their harmonic combination).
    modulus_MPa : float
        Effective modulus ``E*``.

    Returns
    -------
    float
        Overlap ``delta = a^2 / R*`` in mm, with the contact half-width
        ``a = (3 F R* / (4 E*))^(1/3)``.
    """
    if not (r_i_mm > 0 and r_j_mm > 0):
        raise ValueError("radii must be positive")
    return float(_hertz_overlap(float(force_N), float(r_i_mm), float(r_j_mm), float(modulus_MPa)))


# ---------------------------------------------------------------------------------------------
# Non-negative least squares (Lawson and Hanson), for the frictionless statics of step 4
# ---------------------------------------------------------------------------------------------
@compiled_only
def _solve_passive(a, b, passive, z):
    """Least squares on the passive columns by normal equations (tiny systems; a ridge for rank)."""
    n = a.shape[1]
    idx = np.empty(n, np.int64)
    k = 0
    for j in range(n):
        if passive[j]:
            idx[k] = j
            k += 1
    m = np.zeros((k, k + 1))
    square = False
    if k == a.shape[0]:  # square: solve a_P z = b itself (better conditioned than the normal eqs.)
        det_ok = True
        if k == 2:
            det = a[0, idx[0]] * a[1, idx[1]] - a[0, idx[1]] * a[1, idx[0]]
            nrm = (abs(a[0, idx[0]]) + abs(a[1, idx[0]])) * (abs(a[0, idx[1]]) + abs(a[1, idx[1]]))
            det_ok = abs(det) > 1e-14 * nrm
        if det_ok:
            square = True
            for p in range(k):
                for q in range(k):
                    m[p, q] = a[p, idx[q]]
                m[p, k] = b[p]
    if not square:
        scale = 0.0
        for p in range(k):
            for q in range(k):
                s = 0.0
                for r in range(a.shape[0]):
                    s += a[r, idx[p]] * a[r, idx[q]]
                m[p, q] = s
            s = 0.0
            for r in range(a.shape[0]):
                s += a[r, idx[p]] * b[r]
            m[p, k] = s
            scale += m[p, p]
        ridge = 1e-13 * (scale + 1e-300)
        for p in range(k):
            m[p, p] += ridge
    # Gaussian elimination with partial pivoting
    for c in range(k):
        piv = c
        for r in range(c + 1, k):
            if abs(m[r, c]) > abs(m[piv, c]):
                piv = r
        if piv != c:
            for q in range(k + 1):
                tmp = m[c, q]
                m[c, q] = m[piv, q]
                m[piv, q] = tmp
        d = m[c, c]
        for r in range(c + 1, k):
            f = m[r, c] / d
            for q in range(c, k + 1):
                m[r, q] -= f * m[c, q]
    sol = np.zeros(k)
    for c in range(k - 1, -1, -1):
        s = m[c, k]
        for q in range(c + 1, k):
            s -= m[c, q] * sol[q]
        sol[c] = s / m[c, c]
    for j in range(n):
        z[j] = 0.0
    for p in range(k):
        z[idx[p]] = sol[p]


@kernel
def _nnls(a, b, x):
    """Lawson-Hanson active-set NNLS: min ||a x - b||, x >= 0; writes x, returns the residual."""
    m, n = a.shape
    for j in range(n):
        x[j] = 0.0
    passive = np.zeros(n, np.bool_)
    w = np.empty(n)
    z = np.empty(n)
    resid = np.empty(m)
    bnorm = 0.0
    for r in range(m):
        bnorm += b[r] * b[r]
    tol = 1e-12 * (math.sqrt(bnorm) + 1e-300)
    for _outer in range(3 * n + 3):
        for r in range(m):
            s = b[r]
            for j in range(n):
                s -= a[r, j] * x[j]
            resid[r] = s
        best = -1
        wmax = tol
        for j in range(n):
            s = 0.0
            for r in range(m):
                s += a[r, j] * resid[r]
            w[j] = s
            if not passive[j] and s > wmax:
                wmax = s
                best = j
        if best < 0:
            break
        passive[best] = True
        for _inner in range(3 * n + 3):
            _solve_passive(a, b, passive, z)
            ok = True
            for j in range(n):
                if passive[j] and z[j] <= 0.0:
                    ok = False
            if ok:
                for j in range(n):
                    x[j] = z[j]
                break
            alpha = 1.0
            for j in range(n):
                if passive[j] and z[j] <= 0.0:
                    d = x[j] - z[j]
                    if d > 0.0:
                        t = x[j] / d
                        if t < alpha:
                            alpha = t
            for j in range(n):
                x[j] = x[j] + alpha * (z[j] - x[j])
                if passive[j] and x[j] <= 1e-15 * (math.sqrt(bnorm) + 1e-300):
                    passive[j] = False
                    x[j] = 0.0
    s2 = 0.0
    for r in range(m):
        s = b[r]
        for j in range(n):
            s -= a[r, j] * x[j]
        s2 += s * s
    return math.sqrt(s2)


def nnls(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Non-negative least squares ``min ||a x - b||, x >= 0`` (Lawson-Hanson) for tiny systems.

    Parameters
    ----------
    a : (m, n) array
    b : (m,) array

    Returns
    -------
    x : (n,) array
        The non-negative solution (one of them when it is not unique).
    residual : float
        ``||a x - b||``.
    """
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if a.ndim != 2 or b.shape != (a.shape[0],):
        raise ValueError("a must be (m, n) and b (m,)")
    x = np.zeros(a.shape[1])
    res = _nnls(a, b, x)
    return x, float(res)


@kernel
def _statics(nx, ny, k, weight, f):
    """Step 4: reactions ``f >= 0`` along unit normals (into the disk) balancing the weight.

    Force balance in x and y, ``sum_k f_k n_k = (0, weight)``; frictionless normals pass through
    the centre so the moment balance holds identically. Returns the relative residual.
    """
    a = np.empty((2, k))
    for c in range(k):
        a[0, c] = nx[c]
        a[1, c] = ny[c]
    b = np.empty(2)
    b[0] = 0.0
    b[1] = weight
    res = _nnls(a, b, f)
    return res / weight


def statics_reactions(normals: np.ndarray, weight_N: float = 1.0) -> tuple[np.ndarray, bool]:
    """Compressive contact reactions of a frictionless disk under its weight (step 4).

    Parameters
    ----------
    normals : (k, 2) array
        Unit contact normals pointing from each support into the disk (towards its centre).
    weight_N : float
        The disk's weight (acts along -y).

    Returns
    -------
    reactions_N : (k,) array
        Non-negative reactions (a basic solution when there are more than two contacts).
    stable : bool
        True when the reactions balance the weight (relative residual below 1e-7).
    """
    n = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 2)
    f = np.zeros(len(n))
    if len(n) == 0:
        return f, False
    res = _statics(n[:, 0].copy(), n[:, 1].copy(), len(n), float(weight_N), f)
    return f, bool(res <= _STATICS_TOL)


# ---------------------------------------------------------------------------------------------
# Spatial grid
# ---------------------------------------------------------------------------------------------
@compiled_only
def _cell_col(x, cell, ncol):
    c = int(math.floor(x / cell))
    if c < 0:
        return 0
    if c >= ncol:
        return ncol - 1
    return c


@njit(cache=True, inline="always")
def _cell_window(cx, cy, reach, cell, ncol, nrow):
    """Columns and rows ``(c0, c1, r0, r1)`` of the grid cells within ``reach`` of ``(cx, cy)``."""
    return (
        _cell_col(cx - reach, cell, ncol),
        _cell_col(cx + reach, cell, ncol),
        _cell_col(cy - reach, cell, nrow),
        _cell_col(cy + reach, cell, nrow),
    )


@compiled_only
def _grid_insert(i, x, y, cell, ncol, nrow, head, nxt):
    cx = _cell_col(x, cell, ncol)
    cy = _cell_col(y, cell, nrow)
    c = cy * ncol + cx
    nxt[i] = head[c]
    head[c] = i


@kernel
def _build_grid(x, y, alive, cell, ncol, nrow, head, nxt):
    for c in range(head.shape[0]):
        head[c] = -1
    for i in range(x.shape[0]):
        nxt[i] = -1
        if alive[i]:
            _grid_insert(i, x[i], y[i], cell, ncol, nrow, head, nxt)


def build_grid(x_mm, y_mm, cell_mm, width_mm, height_mm, alive=None):
    """Linked-list grid of disks: returns ``(head, nxt, ncol, nrow)`` for the kernels below."""
    x = np.ascontiguousarray(x_mm, dtype=np.float64)
    y = np.ascontiguousarray(y_mm, dtype=np.float64)
    alive = np.ones(len(x), np.bool_) if alive is None else np.ascontiguousarray(alive, np.bool_)
    ncol = max(1, int(math.ceil(width_mm / cell_mm)))
    nrow = max(1, int(math.ceil(height_mm / cell_mm)) + 1)
    head = np.full(ncol * nrow, -1, np.int64)
    nxt = np.full(len(x), -1, np.int64)
    _build_grid(x, y, alive, float(cell_mm), ncol, nrow, head, nxt)
    return head, nxt, ncol, nrow


# ---------------------------------------------------------------------------------------------
# Fall (step 3) and roll (step 5)
# ---------------------------------------------------------------------------------------------
@kernel
def _fall(px, py, rp, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
    """Vertical fall from (px, py) to the first contact: returns (event, y_rest).

    ``event`` is the index of the disk touched or EVENT_FLOOR. Rows are scanned from the top down
    and the scan stops as soon as no disk in a lower row can be met above the best contact found.

    A disk touched at the start is left by the fall only when its centre is not below the falling
    disk's (the pivot left at its equator, a disk beside or above); one touched below the centre
    (contact normal with an upward component, as the pivot choice counts it) blocks the fall at
    once: ``y_rest = py``. A roll can end at a pivot's equator exactly on top of another disk.
    """
    best_y = rp  # the floor
    best = EVENT_FLOOR
    reach = rp + rmax
    c0 = _cell_col(px - reach, cell, ncol)
    c1 = _cell_col(px + reach, cell, ncol)
    row = _cell_col(py, cell, nrow)
    while row >= 0:
        if (row + 1) * cell + reach < best_y:
            break
        for cx in range(c0, c1 + 1):
            j = head[row * ncol + cx]
            while j >= 0:
                if alive[j]:
                    d = rp + r[j]
                    dx = px - x[j]
                    if abs(dx) < d:
                        yc = y[j] + math.sqrt(d * d - dx * dx)
                        if yc < py - 1e-12:
                            if yc > best_y:
                                best_y = yc
                                best = j
                        elif py - y[j] > 1e-12 * d and py > best_y:
                            # touching (or overlapping) it already, below the centre: moving
                            # down closes the gap, so the fall ends where it starts. (A contact
                            # at the start level with the centre not below is one we leave.)
                            best_y = py
                            best = j
                j = nxt[j]
        row -= 1
    return best, best_y


def first_fall_contact(px_mm, py_mm, rp_mm, x_mm, y_mm, r_mm, width_mm):
    """Where a disk of radius ``rp_mm`` dropped at ``(px_mm, py_mm)`` first touches (step 3).

    Returns ``(event, y_rest_mm)``: ``event`` is the index of the disk touched, or -2 for the floor.
    """
    x = np.ascontiguousarray(x_mm, dtype=np.float64)
    y = np.ascontiguousarray(y_mm, dtype=np.float64)
    r = np.ascontiguousarray(r_mm, dtype=np.float64)
    rmax = float(max(r.max() if len(r) else rp_mm, rp_mm))
    cell = 2.0 * rmax
    top = float(max(py_mm, (y + r).max() if len(r) else py_mm)) + cell
    head, nxt, ncol, nrow = build_grid(x, y, cell, width_mm, top)
    alive = np.ones(len(x), np.bool_)
    ev, yr = _fall(float(px_mm), float(py_mm), float(rp_mm), x, y, r, rmax, cell, ncol, nrow,
                   head, nxt, alive)
    return int(ev), float(yr)


@compiled_only
def _arc_s(theta, theta0, direction):
    """Angle travelled from theta0 to theta in the roll direction, in [0, 2 pi)."""
    s = direction * (theta - theta0)
    two_pi = 2.0 * math.pi
    s = s - two_pi * math.floor(s / two_pi)
    return s


@kernel
def _roll(px, py, rp, k, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
    """Roll the disk around pivot ``k`` downwards until the next event (step 5, Fig. 1c).

    The centre moves on the circle of radius ``L = rp + r[k]`` about disk ``k`` in the tangent
    direction that goes down. Events: a new disk contact, the floor, a wall, or the pivot's equator
    (EVENT_NONE: a frictionless disk leaves its pivot there and falls vertically).
    Returns (event, new_x, new_y).
    """
    ck_x = x[k]
    ck_y = y[k]
    big_l = rp + r[k]
    theta0 = math.atan2(py - ck_y, px - ck_x)
    if px >= ck_x:
        direction = -1.0
        theta_end = 0.0
    else:
        direction = 1.0
        theta_end = math.pi
    s_max = direction * (theta_end - theta0)
    if s_max < 0.0:
        s_max = 0.0
    best_s = s_max
    best = EVENT_NONE
    # floor: ck_y + L sin(theta) = rp
    sv = (rp - ck_y) / big_l
    if -1.0 <= sv <= 1.0:
        t1 = math.asin(sv)
        for th in (t1, math.pi - t1):
            s = _arc_s(th, theta0, direction)
            if _ANGLE_EPS < s < best_s:
                best_s = s
                best = EVENT_FLOOR
    # walls: ck_x + L cos(theta) = rp, or = width - rp (upper half of the circle only)
    for wall in range(2):
        target = rp if wall == 0 else width - rp
        cv = (target - ck_x) / big_l
        if -1.0 <= cv <= 1.0:
            th = math.acos(cv)
            s = _arc_s(th, theta0, direction)
            if _ANGLE_EPS < s < best_s:
                best_s = s
                best = EVENT_LEFT_WALL if wall == 0 else EVENT_RIGHT_WALL
    # disks: |C_k + L u(theta) - C_m| = rp + r[m]
    reach = big_l + rp + rmax
    c0, c1, r0, r1 = _cell_window(ck_x, ck_y, reach, cell, ncol, nrow)
    for cy in range(r0, r1 + 1):
        for cx in range(c0, c1 + 1):
            m = head[cy * ncol + cx]
            while m >= 0:
                if alive[m] and m != k:
                    vx = x[m] - ck_x
                    vy = y[m] - ck_y
                    e = math.sqrt(vx * vx + vy * vy)
                    dm = rp + r[m]
                    if e > 0.0 and e < big_l + dm:
                        c = (big_l * big_l + e * e - dm * dm) / (2.0 * big_l * e)
                        if -1.0 <= c <= 1.0:
                            phi = math.atan2(vy, vx)
                            half = math.acos(c)
                            for th in (phi - half, phi + half):
                                s = _arc_s(th, theta0, direction)
                                if _ANGLE_EPS < s < best_s:
                                    best_s = s
                                    best = m
                m = nxt[m]
    th = theta0 + direction * best_s
    nx_ = ck_x + big_l * math.cos(th)
    ny_ = ck_y + big_l * math.sin(th)
    if best == EVENT_FLOOR:
        ny_ = rp
    elif best == EVENT_LEFT_WALL:
        nx_ = rp
    elif best == EVENT_RIGHT_WALL:
        nx_ = width - rp
    return best, nx_, ny_


def roll_to_next_contact(px_mm, py_mm, rp_mm, pivot, x_mm, y_mm, r_mm, width_mm):
    """Roll a disk touching ``pivot`` down around it to the next contact (step 5, Fig. 1c).

    Returns ``(event, x_mm, y_mm)``: ``event`` is the index of the disk met, -2 floor, -3 left wall,
    -4 right wall, or -1 when the roll reached the pivot's equator without meeting anything.
    """
    x = np.ascontiguousarray(x_mm, dtype=np.float64)
    y = np.ascontiguousarray(y_mm, dtype=np.float64)
    r = np.ascontiguousarray(r_mm, dtype=np.float64)
    rmax = float(max(r.max(), rp_mm))
    cell = 2.0 * rmax
    top = float(max(py_mm, (y + r).max())) + cell
    head, nxt, ncol, nrow = build_grid(x, y, cell, width_mm, top)
    alive = np.ones(len(x), np.bool_)
    ev, nx_, ny_ = _roll(float(px_mm), float(py_mm), float(rp_mm), int(pivot), float(width_mm),
                         x, y, r, rmax, cell, ncol, nrow, head, nxt, alive)
    return int(ev), float(nx_), float(ny_)


# ---------------------------------------------------------------------------------------------
# Contacts and stability of one disk
# ---------------------------------------------------------------------------------------------
@compiled_only
def _contacts(px, py, rp, skip, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive,
              idx, cnx, cny):
    """Disks, floor and walls touching (px, py, rp): fills idx (disk or event code) and normals."""
    k = 0
    tol = _CONTACT_TOL_MM
    if py - rp <= tol:
        idx[k] = EVENT_FLOOR
        cnx[k] = 0.0
        cny[k] = 1.0
        k += 1
    if px - rp <= tol:
        idx[k] = EVENT_LEFT_WALL
        cnx[k] = 1.0
        cny[k] = 0.0
        k += 1
    if width - px - rp <= tol:
        idx[k] = EVENT_RIGHT_WALL
        cnx[k] = -1.0
        cny[k] = 0.0
        k += 1
    reach = rp + rmax + tol
    c0, c1, r0, r1 = _cell_window(px, py, reach, cell, ncol, nrow)
    for cy in range(r0, r1 + 1):
        for cx in range(c0, c1 + 1):
            j = head[cy * ncol + cx]
            while j >= 0:
                if alive[j] and j != skip and k < idx.shape[0]:
                    dx = px - x[j]
                    dy = py - y[j]
                    dd = math.sqrt(dx * dx + dy * dy)
                    if dd - rp - r[j] <= tol and dd > 0.0:
                        idx[k] = j
                        cnx[k] = dx / dd
                        cny[k] = dy / dd
                        k += 1
                j = nxt[j]
    return k


@compiled_only
def _sink_fraction(px, py, rp, ux, uy, i, width, x, y, r, rmax, cell, ncol, nrow, head, nxt,
                   alive, idx, f, k):
    """Step 6: the part t in [0, 1] of the sink move ``u`` made before the disk meets a body.

    The Eq. 1 move ``u`` only honours the loaded supports (``f > 0`` among the ``k`` contacts in
    ``idx``); any other disk, the floor or a wall closer than ``|u|`` along the way (or touching
    and approached) would be pushed into by up to ``|u|``, beyond every Hertz overlap. The move
    stops at the first such contact (the smallest root of ``|C + t u - C_j| = rp + r_j``).
    The overlap on a loaded support is concave in t with slope ``delta_c`` at 0, so it stays
    below ``t delta_c``.
    """
    t = 1.0
    uu = ux * ux + uy * uy
    if uu <= 0.0:
        return 1.0
    # a move closing on a body by less than this fraction of |u| is tangential (round-off of the
    # normals): the overlap it makes is below 1e-9 |u| (concavity), far under any Hertz overlap
    graze = 1e-9 * math.sqrt(uu)
    floor_loaded = False
    left_loaded = False
    right_loaded = False
    for c in range(k):
        if f[c] > 0.0:
            if idx[c] == EVENT_FLOOR:
                floor_loaded = True
            elif idx[c] == EVENT_LEFT_WALL:
                left_loaded = True
            elif idx[c] == EVENT_RIGHT_WALL:
                right_loaded = True
    # rigid floor and walls not carrying the disk: stop on them (loaded ones have n . u = 0)
    if uy < -graze and not floor_loaded:
        t = min(t, max(py - rp, 0.0) / -uy)
    if ux < -graze and not left_loaded:
        t = min(t, max(px - rp, 0.0) / -ux)
    if ux > graze and not right_loaded:
        t = min(t, max(width - rp - px, 0.0) / ux)
    reach = rp + rmax + math.sqrt(uu) + _CONTACT_TOL_MM
    c0, c1, r0, r1 = _cell_window(px, py, reach, cell, ncol, nrow)
    for cy in range(r0, r1 + 1):
        for cx in range(c0, c1 + 1):
            j = head[cy * ncol + cx]
            while j >= 0:
                if alive[j] and j != i:
                    loaded = False
                    for c in range(k):
                        if idx[c] == j and f[c] > 0.0:
                            loaded = True
                    dx = px - x[j]
                    dy = py - y[j]
                    b = dx * ux + dy * uy  # < 0: approaching j
                    dd = math.sqrt(dx * dx + dy * dy)
                    if not loaded and b < -graze * dd:
                        big_l = rp + r[j]
                        cc = dd * dd - big_l * big_l
                        if cc <= 0.0:
                            t = 0.0  # touching (or in) it already and moving closer
                        else:
                            disc = b * b - uu * cc
                            if disc >= 0.0:
                                tj = (-b - math.sqrt(disc)) / uu
                                if tj < t:
                                    t = tj
                j = nxt[j]
    if t < 0.0:
        t = 0.0
    return t


@compiled_only
def _stable_at(i, excluded, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
    """Is disk i stable under its own weight with its present contacts, ignoring disk `excluded`?"""
    idx = np.empty(_MAX_CONTACTS, np.int64)
    cnx = np.empty(_MAX_CONTACTS)
    cny = np.empty(_MAX_CONTACTS)
    was = alive[excluded] if excluded >= 0 else False
    if excluded >= 0:
        alive[excluded] = False
    k = _contacts(x[i], y[i], r[i], i, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive,
                  idx, cnx, cny)
    if excluded >= 0:
        alive[excluded] = was
    if k == 0:
        return False
    f = np.empty(k)
    return _statics(cnx, cny, k, 1.0, f) <= _STATICS_TOL


@kernel
def _stability(width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive, out):
    none = np.int64(-1)  # no particle excluded: typed int64, not the literal -1 (one compiled copy)
    for i in range(x.shape[0]):
        out[i] = _stable_at(i, none, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive) \
            if alive[i] else True


def stability(x_mm, y_mm, r_mm, width_mm, alive=None) -> np.ndarray:
    """Per disk: is it stable under its own weight on its present contacts (floor, walls, disks)?

    Frictionless statics of step 4 with the contacts found within 1e-7 mm (overlaps included).
    Dead disks (``alive`` False) are ignored as supports and reported stable.
    """
    x = np.ascontiguousarray(x_mm, dtype=np.float64)
    y = np.ascontiguousarray(y_mm, dtype=np.float64)
    r = np.ascontiguousarray(r_mm, dtype=np.float64)
    alive = np.ones(len(x), np.bool_) if alive is None else np.array(alive, np.bool_)
    out = np.ones(len(x), np.bool_)
    if len(x) == 0:
        return out
    rmax = float(r.max())
    cell = 2.0 * rmax
    top = float((y + r).max()) + cell
    head, nxt, ncol, nrow = build_grid(x, y, cell, width_mm, top, alive)
    _stability(float(width_mm), x, y, r, rmax, cell, ncol, nrow, head, nxt, alive, out)
    return out


@kernel
def _removable(p, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
    """Step 8: does every disk touching p stay stable under its own weight once p is gone?"""
    idx = np.empty(_MAX_CONTACTS, np.int64)
    cnx = np.empty(_MAX_CONTACTS)
    cny = np.empty(_MAX_CONTACTS)
    k = _contacts(x[p], y[p], r[p], p, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive,
                  idx, cnx, cny)
    for c in range(k):
        q = idx[c]
        if q >= 0:
            if not _stable_at(q, p, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
                return False
    return True


def removable(p, x_mm, y_mm, r_mm, width_mm, alive=None) -> bool:
    """Would removing disk ``p`` leave every disk that touches it stable (step 8)? Builds a grid."""
    x = np.ascontiguousarray(x_mm, dtype=np.float64)
    y = np.ascontiguousarray(y_mm, dtype=np.float64)
    r = np.ascontiguousarray(r_mm, dtype=np.float64)
    alive = np.ones(len(x), np.bool_) if alive is None else np.array(alive, np.bool_)
    rmax = float(r.max())
    cell = 2.0 * rmax
    top = float((y + r).max()) + cell
    head, nxt, ncol, nrow = build_grid(x, y, cell, width_mm, top, alive)
    return bool(_removable(int(p), float(width_mm), x, y, r, rmax, cell, ncol, nrow, head, nxt,
                           alive))


@kernel
def _first_removable(cands, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
    for c in range(cands.shape[0]):
        q = cands[c]
        if alive[q] and _removable(q, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive):
            return q
    return -1


def first_removable(cands, width_mm, x_mm, y_mm, r_mm, rmax, cell, ncol, nrow, head, nxt,
                    alive) -> int:
    """The first disk of ``cands`` (in that order) that :func:`removable` accepts, or -1.

    Takes a grid from :func:`build_grid` (cell ``cell >= 2 rmax``) so that the porosity correction
    (step 8) can try many candidates without rebuilding it; ``alive`` masks removed disks.
    """
    return int(_first_removable(np.ascontiguousarray(cands, np.int64), float(width_mm), x_mm,
                                y_mm, r_mm, float(rmax), float(cell), int(ncol), int(nrow), head,
                                nxt, alive))


@kernel
def _update_removable(p, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive, out):
    if p < 0:
        for q in range(x.shape[0]):
            out[q] = alive[q] and _removable(q, width, x, y, r, rmax, cell, ncol, nrow, head, nxt,
                                             alive)
        return
    out[p] = False
    # removing p changes the stability of its neighbours, hence the removability of theirs
    reach = 4.0 * rmax + 4.0 * _CONTACT_TOL_MM
    c0, c1, r0, r1 = _cell_window(x[p], y[p], reach, cell, ncol, nrow)
    for cy in range(r0, r1 + 1):
        for cx in range(c0, c1 + 1):
            q = head[cy * ncol + cx]
            while q >= 0:
                if alive[q]:
                    dx = x[q] - x[p]
                    dy = y[q] - y[p]
                    if dx * dx + dy * dy <= reach * reach:
                        out[q] = _removable(q, width, x, y, r, rmax, cell, ncol, nrow, head, nxt,
                                            alive)
                q = nxt[q]


def update_removable(p, width_mm, x_mm, y_mm, r_mm, rmax, cell, ncol, nrow, head, nxt, alive,
                     out) -> None:
    """Step 8 bookkeeping: ``out[q]`` = may disk q be removed (see :func:`removable)`?

    ``p < 0`` fills ``out`` for every disk; otherwise disk ``p`` has just been removed (``alive``
    already False) and only the disks within ``4 rmax`` of it, whose answer may change, are
    updated. Takes a grid from :func:`build_grid` (cell ``>= 2 rmax``).
    """
    _update_removable(int(p), float(width_mm), x_mm, y_mm, r_mm, float(rmax), float(cell),
                      int(ncol), int(nrow), head, nxt, alive, out)


# ---------------------------------------------------------------------------------------------
# The whole fall of a sequence of disks
# ---------------------------------------------------------------------------------------------
@compiled_only
def _drop_abscissa(u, rp, width, prof, dx_prof, top):
    """Step 2: inverse CDF of the curve w(x) = (drop height - bed height(x)) over [rp, width - rp].

    The drop height is the bed top plus the disk radius (the disk's centre when it just clears the
    highest point of the bed), so w > 0 everywhere and the lowest spots are the likeliest.
    """
    nb = prof.shape[0]
    lo = rp
    hi = width - rp
    if hi <= lo:
        return 0.5 * width
    b0 = int(math.ceil(lo / dx_prof - 0.5))
    b1 = int(math.floor(hi / dx_prof - 0.5))
    if b0 < 0:
        b0 = 0
    if b1 > nb - 1:
        b1 = nb - 1
    if b1 < b0:
        return lo + u * (hi - lo)
    drop = top + rp
    total = 0.0
    for b in range(b0, b1 + 1):
        total += drop - prof[b]
    target = u * total
    acc = 0.0
    for b in range(b0, b1 + 1):
        w = drop - prof[b]
        if acc + w >= target:
            # uniform within the bin, clipped to the admissible range
            frac = (target - acc) / w if w > 0.0 else 0.5
            xb = (b + frac) * dx_prof
            if xb < lo:
                xb = lo
            if xb > hi:
                xb = hi
            return xb
        acc += w
    return hi


@kernel
def _deposit(cls, class_r, class_w, class_f, adaptive, v_cls, u_x, width, stop_height, lid,
             max_strikes, modulus_MPa, rmax, cell, ncol, nrow, dx_prof, max_moves, x, y, state,
             hertz):
    """Drop disks in order (steps 2-6) until the bed is full. Returns (n_used, status).

    A disk whose resting top is above ``lid`` is struck off (state 2, not placed). Dropping stops
    when the bed surface is above ``stop_height`` at every abscissa, or after ``max_strikes``
    disks in a row were struck off. Writes x, y, state (1 placed, 2 struck off, 3 dropped: no rest
    found within ``max_moves`` moves) and hertz (largest self-weight overlap of each disk).

    Step 1: disk i has class ``cls[i]`` (radius ``class_r``, weight ``class_w``). With
    ``adaptive`` the class is drawn here from the uniform ``v_cls[i]`` with probabilities
    ``q_k ∝ max(f_k (A + a_mean) - A_k, 0) / a_k`` (``A_k`` the area of class k placed so far, A
    their sum), so the placed disks track the area fractions ``class_f``; at the start this is the
    plain number probability ``f_k / a_k``. Struck-off disks do not count as placed, and a class
    struck off is not drawn again until a disk has been placed (so that a run of large disks that
    no longer fit under the lid does not end the filling while smaller ones still would).
    """
    n = cls.shape[0]
    nk = class_r.shape[0]
    r = np.empty(n)
    class_a = np.empty(nk)
    placed_a = np.zeros(nk)
    blocked = np.zeros(nk, np.bool_)  # classes struck off since the last disk placed
    q = np.empty(nk)
    a_mean = 0.0
    fsum = 0.0
    for c in range(nk):
        class_a[c] = math.pi * class_r[c] * class_r[c]
        fsum += class_f[c] / class_a[c]
    for c in range(nk):
        a_mean += (class_f[c] / class_a[c]) / fsum * class_a[c]
    for i in range(n):
        r[i] = class_r[cls[i]]
    head = np.full(ncol * nrow, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    alive = np.zeros(n, np.bool_)
    nb = int(round(width / dx_prof))  # the caller makes width a whole number of bins
    prof = np.zeros(nb)
    top = 0.0
    idx = np.empty(_MAX_CONTACTS, np.int64)
    cnx = np.empty(_MAX_CONTACTS)
    cny = np.empty(_MAX_CONTACTS)
    f = np.empty(_MAX_CONTACTS)
    grid_top = nrow * cell
    strikes = 0
    for i in range(n):
        if adaptive:
            a_tot = 0.0
            for c in range(nk):
                a_tot += placed_a[c]
            qs = 0.0
            for c in range(nk):
                dfc = class_f[c] * (a_tot + a_mean) - placed_a[c]
                q[c] = dfc / class_a[c] if dfc > 0.0 and not blocked[c] else 0.0
                qs += q[c]
            if qs <= 0.0:
                for c in range(nk):
                    q[c] = class_f[c] / class_a[c] if not blocked[c] else 0.0
                    qs += q[c]
            if qs <= 0.0:
                for c in range(nk):
                    blocked[c] = False
                    q[c] = class_f[c] / class_a[c]
                    qs += q[c]
            target = v_cls[i] * qs
            acc = 0.0
            pick = nk - 1
            for c in range(nk):
                acc += q[c]
                if target < acc:
                    pick = c
                    break
            cls[i] = pick
            r[i] = class_r[pick]
        rp = r[i]
        weight_i = class_w[cls[i]]
        px = _drop_abscissa(u_x[i], rp, width, prof, dx_prof, top)
        py = top + rp + 1e-9
        fixed = False
        falling = True
        last = -1
        for _move in range(max_moves):
            if falling:
                ev, py = _fall(px, py, rp, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive)
                if ev >= 0:
                    last = ev
                falling = False
            k = _contacts(px, py, rp, i, width, x, y, r, rmax, cell, ncol, nrow, head, nxt, alive,
                          idx, cnx, cny)
            if k == 0:
                falling = True
                continue
            # Step 4: floor, walls and disks alike, as compressive normals. A floor contact is
            # always stable; a wall met while rolling downhill towards it is stable too, so this
            # fixes wall contacts as the paper does, without fixing a disk pulled away from a wall.
            res = _statics(cnx, cny, k, weight_i, f)
            if res <= _STATICS_TOL:
                # Step 6, Eq. 1: each supporting disk contact sinks by its Hertz overlap under its
                # own statics reaction; the centre moves by u with n_c . u = -delta_c (least
                # squares). Floor and walls are rigid: delta = 0, the disk stays on them.
                a11 = 0.0
                a12 = 0.0
                a22 = 0.0
                b1 = 0.0
                b2 = 0.0
                dmax = 0.0
                for c in range(k):
                    if f[c] > 0.0:
                        # a loaded floor or wall contact is kept (rigid: delta = 0)
                        d = 0.0
                        if idx[c] >= 0:
                            d = _hertz_overlap(f[c], rp, r[idx[c]], modulus_MPa)
                        if d > dmax:
                            dmax = d
                        a11 += cnx[c] * cnx[c]
                        a12 += cnx[c] * cny[c]
                        a22 += cny[c] * cny[c]
                        b1 -= d * cnx[c]
                        b2 -= d * cny[c]
                det = a11 * a22 - a12 * a12
                if det > 1e-12 * (a11 + a22) ** 2:
                    ux = (a22 * b1 - a12 * b2) / det
                    uy = (a11 * b2 - a12 * b1) / det
                elif a11 + a22 > 0.0:  # one active contact (or parallel ones): along the normal
                    ux = b1 / (a11 + a22)
                    uy = b2 / (a11 + a22)
                else:
                    ux = 0.0
                    uy = 0.0
                if ux * ux + uy * uy > 4.0 * dmax * dmax:
                    # nearly parallel supports make the solve ill-conditioned: sink straight
                    # down (along the resultant of the reactions) by the largest overlap instead
                    ux = 0.0
                    uy = -dmax
                # the sink stops where it meets a disk, the floor or a wall that does not carry
                # the disk (its loaded supports are what it sinks into); the overlap made is then
                # the fraction t of the planned one, at most t * dmax on every support
                t = _sink_fraction(px, py, rp, ux, uy, i, width, x, y, r, rmax, cell, ncol,
                                   nrow, head, nxt, alive, idx, f, k)
                qx = min(max(px + t * ux, rp), width - rp)  # round-off only: walls limit t
                qy = max(py + t * uy, rp)
                # keep the overlap only if the disk still rests stably where it sank to
                kq = _contacts(qx, qy, rp, i, width, x, y, r, rmax, cell, ncol, nrow, head, nxt,
                               alive, idx, cnx, cny)
                if kq > 0 and _statics(cnx, cny, kq, weight_i, f) <= _STATICS_TOL:
                    px = qx
                    py = qy
                    hertz[i] = t * dmax
                fixed = True
                break
            # Unstable: choose the pivot, the disk touched last first, that supports the disk
            # (normal pointing up) and whose downward roll does not push into another contact.
            pivot = -1
            for attempt in range(k + 1):
                if attempt == 0:
                    cand = -1
                    for c in range(k):
                        if idx[c] == last and last >= 0:
                            cand = c
                    if cand < 0:
                        continue
                else:
                    cand = attempt - 1
                    if idx[cand] == last or idx[cand] < 0:
                        continue
                if cny[cand] <= 1e-12:
                    continue
                # downward tangent of the circle about the pivot
                if cnx[cand] >= 0.0:
                    tx = cny[cand]
                    ty = -cnx[cand]
                else:
                    tx = -cny[cand]
                    ty = cnx[cand]
                ok = True
                for c in range(k):
                    if c != cand and tx * cnx[c] + ty * cny[c] < -1e-9:
                        ok = False
                if ok:
                    pivot = idx[cand]
                    break
            if pivot < 0:
                anyup = False
                for c in range(k):
                    if cny[c] > 1e-12:
                        anyup = True
                if anyup:
                    break  # jammed without a stable balance: give up on this disk
                falling = True  # nothing below the centre: free fall
                continue
            ev, px, py = _roll(px, py, rp, pivot, width, x, y, r, rmax, cell, ncol, nrow, head,
                               nxt, alive)
            if ev == EVENT_NONE:
                falling = True
            elif ev >= 0:
                last = ev
        x[i] = px
        y[i] = py
        if not fixed:
            state[i] = 3
            continue
        if py + rp > lid + 1e-9:
            state[i] = 2
            blocked[cls[i]] = True
            strikes += 1
            if strikes >= max_strikes:
                return i + 1, STATUS_FULL
            continue
        strikes = 0
        state[i] = 1
        placed_a[cls[i]] += class_a[cls[i]]
        for c in range(nk):
            blocked[c] = False
        if py > grid_top - cell:
            return i + 1, STATUS_GRID
        alive[i] = True
        _grid_insert(i, px, py, cell, ncol, nrow, head, nxt)
        # bed surface: upper envelope of the disks on the profile bins
        b0 = int(math.floor((px - rp) / dx_prof))
        b1 = int(math.ceil((px + rp) / dx_prof))
        if b0 < 0:
            b0 = 0
        if b1 > nb - 1:
            b1 = nb - 1
        for b in range(b0, b1 + 1):
            xb = (b + 0.5) * dx_prof
            ddx = xb - px
            if abs(ddx) < rp:
                hb = py + math.sqrt(rp * rp - ddx * ddx)
                if hb > prof[b]:
                    prof[b] = hb
        if py + rp > top:
            top = py + rp
        lowest = prof[0]
        for b in range(nb):
            if prof[b] < lowest:
                lowest = prof[b]
        if lowest >= stop_height:
            return i + 1, STATUS_FULL
    return n, STATUS_BUDGET


def deposit(class_r_mm, class_weight_N, cls, u_x, width_mm, stop_height_mm, modulus_MPa,
            grid_height_mm, lid_mm=math.inf, max_strikes=2**62, max_moves=500,
            class_fractions=None, v_cls=None):
    """Random fall of a sequence of disks (paper 2.1; docs/model.md, Stage 1).

    Parameters
    ----------
    class_r_mm, class_weight_N : (k,) arrays
        Total radius ``Rp`` and self-weight of each diameter class (the weight is what the
        statics shares among the supports, Eq. 1).
    cls : (n,) int array
        Class of each disk in drop order; ignored (overwritten) when ``v_cls`` is given.
    u_x : (n,) array
        Uniform numbers in [0, 1) that pick each drop abscissa from the x-probability curve.
    width_mm : float
        Box width.
    stop_height_mm : float
        Dropping stops once the bed surface is at least this high at every abscissa.
    modulus_MPa : float
        ``E*`` of the Hertz overlap (Eq. 1).
    grid_height_mm : float
        Height covered by the contact grid; a disk resting above it stops the fall (status 2).
    lid_mm : float
        A disk that comes to rest with its top above this line is struck off (not placed).
    max_strikes : int
        Dropping stops after this many disks in a row were struck off.
    max_moves : int
        Falls and rolls allowed to one disk before it is dropped as unplaceable.
    class_fractions, v_cls : (k,) and (n,) arrays, optional
        Area fractions and uniform numbers: draw each class so that the placed disks track the
        fractions (see ``_deposit``).

    Returns
    -------
    cls : (n_used,) int array
        The class of each disk dropped.
    x_mm, y_mm : (n_used,) arrays
        Rest positions (NaN for disks dropped without a rest).
    state : (n_used,) int64 array
        1 placed, 2 struck off at the lid, 3 dropped (no rest found).
    hertz_mm : (n_used,) array
        Largest self-weight overlap of each disk with its supports.
    status : int
        0 full (stop height or strikes), 1 the disks ran out, 2 the grid's top was reached.
    """
    class_r = np.ascontiguousarray(class_r_mm, dtype=np.float64)
    class_w = np.ascontiguousarray(class_weight_N, dtype=np.float64)
    cls = np.array(cls, dtype=np.int64)
    u = np.ascontiguousarray(u_x, dtype=np.float64)
    n = len(cls)
    adaptive = v_cls is not None
    v = np.ascontiguousarray(v_cls if adaptive else np.zeros(n), dtype=np.float64)
    f = np.ascontiguousarray(
        class_fractions if class_fractions is not None else np.ones(len(class_r)), np.float64
    )
    if not (len(u) == n and len(v) == n and len(class_w) == len(class_r) == len(f)):
        raise ValueError("cls, u_x (and v_cls) must have one entry per disk, classes one per class")
    if n == 0:
        e = np.empty(0)
        return np.zeros(0, np.int64), e, e.copy(), np.zeros(0, np.int64), e.copy(), 1
    if not adaptive and (cls.min() < 0 or cls.max() >= len(class_r)):
        raise ValueError("cls out of range")
    rmax = float(class_r.max())
    cell = 2.0 * rmax
    ncol = max(1, int(math.ceil(width_mm / cell)))
    nrow = max(2, int(math.ceil(grid_height_mm / cell)) + 1)
    nbins = max(4, int(math.ceil(width_mm / (float(class_r.min()) / 2.0))))
    dx_prof = width_mm / nbins
    x = np.full(n, np.nan)
    y = np.full(n, np.nan)
    state = np.zeros(n, np.int64)
    hertz = np.zeros(n)
    used, status = _deposit(cls, class_r, class_w, f, adaptive, v, u, float(width_mm),
                            float(stop_height_mm), float(lid_mm), int(min(max_strikes, 2**62)),
                            float(modulus_MPa), rmax, cell, ncol, nrow, dx_prof, int(max_moves),
                            x, y, state, hertz)
    return cls[:used], x[:used], y[:used], state[:used], hertz[:used], int(status)
