"""Compiled per-sample labeller: exact VO intervals with angular pruning.

The entry points (``kernel_arrays``, ``kernel_records``) read world-frame obstacles and turn
each into one *rounded rectangle* in the robot frame: a core rectangle (centre, orientation,
half sides ``hx``, ``hy`` >= 0) grown by ``R`` = obstacle radius + robot radius. A circle has
``hx = hy = 0``, a wall segment ``hy = 0``. ``S'`` below is that grown shape. Moving boxes
translate without turning; for them, as for everything else, the result is exact. A convex
polygon is one capsule per edge under the polygon's own Algorithm 1 rule (see
:func:`_polygon`).

Geometry (see ``shared/design/vo-geometry.md``), positions scaled by the horizon ``tau``:
the robot at velocity ``s*u`` hits the obstacle moving at ``w`` within ``tau`` iff the segment
from 0 to ``X(s) = W0 + s*U`` meets ``S'``, with ``W0 = -tau*w`` and ``U = tau*u``. That set
``tau*VO`` is ``S' ∪ (cone(S') ∩ H)``: the cone of tangent rays from the origin, cut by the
half-plane ``H`` beyond the chord through the two tangent points. Along the line ``X(s)`` the
first part is a line/rounded-rectangle interval and the second three linear constraints; since
``tau*VO`` is convex, the union of the two is one interval ``[a, b]``.

For a static obstacle (``w = 0``) the line passes through the origin and ``a`` is simply the
first-hit distance of the ray on ``S'`` over ``tau``: the cone part is never needed. The rays
are split by view angle into runs that hit one boundary piece (a corner arc or a flat side),
each with a closed form; see :func:`_static`.

Speed: the per-direction loops of disks, arcs and flats are branch-free over zero-based slices
so that LLVM vectorises them; moving boxes take a general scalar loop (slab test + corners).

Pruning: only the directions whose ray (cut at ``v_max``) can reach the VO are visited. For a
static obstacle that is the angular span of ``S' ∩ disk(tau*v_max)`` (the core is clipped along
its long axis first, which keeps long walls cheap). For a moving one it is the span, seen from
``W0``, of ``pentagon ∩ disk(W0, tau*v_max)``, where the pentagon contains
``cone(S') ∩ annulus(dist(0, S'), |W0| + tau*v_max)`` and so every reachable point of the VO.
Spans are supersets, so pruning never changes a label (tests compare against the dense
reference, which visits every direction).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vopdata.schema import (
    OBS_KIND,
    OBS_SIZE_X,
    OBS_SIZE_Y,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBS_YAW,
    ObstacleKind,
)

# Obstacle-row columns and kinds as plain ints: numba folds module globals into constants.
_KIND, _X, _Y, _YAW, _SX, _SY = OBS_KIND, OBS_X, OBS_Y, OBS_YAW, OBS_SIZE_X, OBS_SIZE_Y
_VX, _VY = OBS_VX, OBS_VY
_CIRCLE, _BOX = float(ObstacleKind.CIRCLE), float(ObstacleKind.BOX)
_POLYGON = float(ObstacleKind.POLYGON)

# Columns of a packed robot-frame obstacle row, shape (B, M, PACKED_FIELDS), as built by
# ``region.pack_scene`` for the dense reference.
P_X, P_Y, P_COS, P_SIN, P_HX, P_HY, P_R, P_WX, P_WY = range(9)
PACKED_FIELDS = 9

# Directions within this many index units outside a span are visited too (they are computed
# exactly, so widening only costs time); it absorbs rounding in the span edges.
_INDEX_SLACK = 1e-6
# A line this close to parallel to a box axis is treated as parallel (|U| = tau ~ 1).
_PARALLEL = 1e-12


@njit(cache=True, error_model="numpy")
def _line_disk(px, py, dx, dy, r):
    """t-interval where |p + t*d| <= r. Returns (hit, t0, t1)."""
    a = dx * dx + dy * dy
    bh = px * dx + py * dy
    c = px * px + py * py - r * r
    disc = bh * bh - a * c
    if disc < 0.0 or a == 0.0:
        return False, 0.0, 0.0
    sq = math.sqrt(disc)
    return True, (-bh - sq) / a, (-bh + sq) / a


@njit(cache=True, error_model="numpy")
def _line_rrect(px, py, dx, dy, hx, hy, r):
    """t-interval where p + t*d (box frame) is within r of the rectangle [-hx,hx]x[-hy,hy].

    Slab test on the rectangle grown by r, then each end that falls in a corner square is
    replaced by the hit on that corner's disk (a line that enters a corner square and misses
    its disk misses the rounded rectangle altogether).
    """
    if hx == 0.0 and hy == 0.0:
        return _line_disk(px, py, dx, dy, r)
    ex = hx + r
    ey = hy + r
    t0 = -np.inf
    t1 = np.inf
    if abs(dx) > _PARALLEL:
        ta = (-ex - px) / dx
        tb = (ex - px) / dx
        if ta > tb:
            ta, tb = tb, ta
        t0 = ta
        t1 = tb
    elif abs(px) > ex:
        return False, 0.0, 0.0
    if abs(dy) > _PARALLEL:
        ta = (-ey - py) / dy
        tb = (ey - py) / dy
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    elif abs(py) > ey:
        return False, 0.0, 0.0
    if t0 > t1:
        return False, 0.0, 0.0
    qx = px + t0 * dx
    qy = py + t0 * dy
    if abs(qx) > hx and abs(qy) > hy:
        kx = hx if qx > 0.0 else -hx
        ky = hy if qy > 0.0 else -hy
        hit, r0, _ = _line_disk(px - kx, py - ky, dx, dy, r)
        if not hit:
            return False, 0.0, 0.0
        t0 = r0
    qx = px + t1 * dx
    qy = py + t1 * dy
    if abs(qx) > hx and abs(qy) > hy:
        kx = hx if qx > 0.0 else -hx
        ky = hy if qy > 0.0 else -hy
        hit, _, r1 = _line_disk(px - kx, py - ky, dx, dy, r)
        if not hit:
            return False, 0.0, 0.0
        t1 = r1
    if t0 > t1:
        return False, 0.0, 0.0
    return True, t0, t1


@njit(cache=True, error_model="numpy")
def _index_range(ex1, ey1, ex2, ey2, step, d):
    """Unwrapped direction indices j whose angle -pi + j*step lies on the arc from e1 ccw to e2.

    e1, e2 are the extreme (clockwise, counter-clockwise) directions of a span shorter than pi.
    """
    th1 = math.atan2(ey1, ex1)
    th2 = math.atan2(ey2, ex2)
    if th2 < th1:
        th2 += 2.0 * math.pi
    j0 = int(math.ceil((th1 + math.pi) / step - _INDEX_SLACK))
    j1 = int(math.floor((th2 + math.pi) / step + _INDEX_SLACK))
    if j1 - j0 + 1 > d:
        j1 = j0 + d - 1
    return j0, j1


@njit(cache=True, error_model="numpy")
def _wrap(jj, d):
    if jj >= d:
        return jj - d
    if jj < 0:
        return jj + d
    return jj


@njit(cache=True, error_model="numpy")
def _disk_tangents(kx, ky, r):
    """Unit tangent rays from the origin to disk(K, r) (|K| > r), clockwise one first.

    Returns (e1x, e1y, e2x, e2y, L) with L the distance to either tangent point.
    """
    k2 = kx * kx + ky * ky
    ll = math.sqrt(max(k2 - r * r, 0.0))
    # K/|K| rotated by -+alpha, cos(alpha) = L/|K|, sin(alpha) = r/|K|; unit as L^2 + r^2 = |K|^2.
    ca = ll / k2
    sa = r / k2
    e1x = kx * ca + ky * sa
    e1y = -kx * sa + ky * ca
    e2x = kx * ca - ky * sa
    e2y = kx * sa + ky * ca
    return e1x, e1y, e2x, e2y, ll


@njit(cache=True, error_model="numpy")
def _rrect_tangents(gx, gy, ax, ay, bx, by, ha, hb, r):
    """Extreme tangent rays from the origin to rect(g; axes a, b; half sides ha, hb) ⊕ disk(r).

    The origin must lie outside the grown shape (then the span is shorter than pi and the
    angular order of the candidates is the sign of their cross product). Returns
    (e1x, e1y, e2x, e2y, l1, l2): the clockwise-most and counter-clockwise-most unit rays and
    the distances from the origin to their tangent points.
    """
    e1x = e1y = e2x = e2y = l1 = l2 = 0.0
    for k in range(4):
        sa = 1.0 if (k & 1) else -1.0
        sb = 1.0 if (k & 2) else -1.0
        kx = gx + sa * ha * ax + sb * hb * bx
        ky = gy + sa * ha * ay + sb * hb * by
        c1x, c1y, c2x, c2y, ll = _disk_tangents(kx, ky, r)
        if k == 0:
            e1x, e1y, e2x, e2y, l1, l2 = c1x, c1y, c2x, c2y, ll, ll
        else:
            if e1x * c1y - e1y * c1x < 0.0:
                e1x, e1y, l1 = c1x, c1y, ll
            if e2x * c2y - e2y * c2x > 0.0:
                e2x, e2y, l2 = c2x, c2y, ll
    return e1x, e1y, e2x, e2y, l1, l2


@njit(cache=True, error_model="numpy")
def _acc(px, py, have, mnx, mny, mxx, mxy):
    """Folds the point (px, py) into the running clockwise/counter-clockwise extremes."""
    if not have:
        return True, px, py, px, py
    if mnx * py - mny * px < 0.0:
        mnx, mny = px, py
    if mxx * py - mxy * px > 0.0:
        mxx, mxy = px, py
    return True, mnx, mny, mxx, mxy


@njit(cache=True, error_model="numpy")
def _edge_circle(ax, ay, bx, by, rho, have, mnx, mny, mxx, mxy):
    """Folds the crossings of edge A->B (relative to the circle centre) with |X| = rho."""
    dx = bx - ax
    dy = by - ay
    a = dx * dx + dy * dy
    if a == 0.0:
        return have, mnx, mny, mxx, mxy
    bh = ax * dx + ay * dy
    disc = bh * bh - a * (ax * ax + ay * ay - rho * rho)
    if disc < 0.0:
        return have, mnx, mny, mxx, mxy
    sq = math.sqrt(disc)
    for t in ((-bh - sq) / a, (-bh + sq) / a):
        if 0.0 <= t <= 1.0:
            have, mnx, mny, mxx, mxy = _acc(ax + t * dx, ay + t * dy, have, mnx, mny, mxx, mxy)
    return have, mnx, mny, mxx, mxy


@njit(cache=True, error_model="numpy")
def _arc_dirs(ja, jb, kx, ky, c2, tau2, ux_t, uy_t, hi):
    """hi[j] <- min(hi[j], first hit of ray j on disk(K, R)), j in [ja, jb); c2 = |K|^2 - R^2.

    The inner loops of this module index zero-based slices and use selects instead of
    branches, which lets LLVM vectorise them.
    """
    inv = 1.0 / tau2
    uxs = ux_t[ja:jb]
    uys = uy_t[ja:jb]
    his = hi[ja:jb]
    for j in range(uxs.shape[0]):
        b = uxs[j] * kx + uys[j] * ky
        disc = b * b - tau2 * c2
        ok = disc >= 0.0
        v = (b - math.sqrt(disc if ok else 0.0)) * inv
        v = v if ok else np.inf
        h = his[j]
        his[j] = v if v < h else h


@njit(cache=True, error_model="numpy")
def _flat_dirs(ja, jb, nx, ny, q, ux_t, uy_t, hi):
    """hi[j] <- min(hi[j], hit of ray j on the line n.X = q < 0), j in [ja, jb)."""
    uxs = ux_t[ja:jb]
    uys = uy_t[ja:jb]
    his = hi[ja:jb]
    for j in range(uxs.shape[0]):
        nu = nx * uxs[j] + ny * uys[j]
        v = q / nu
        v = v if nu < 0.0 else np.inf
        h = his[j]
        his[j] = v if v < h else h


@njit(cache=True, error_model="numpy")
def _piece(kind, ja, jb, p0, p1, p2, tau2, ux_t, uy_t, hi):
    """Applies one boundary piece (0 arc, 1 flat) to unwrapped directions [ja, jb], inclusive.

    Unwrapped indices lie in [0, 2d); a run past d-1 continues at 0. (One call site per loop
    keeps the compiled code, and the compile time, small.)
    """
    d = ux_t.shape[0]
    for part in range(2):
        if part == 0:
            a = ja
            b = min(jb, d - 1)
        else:
            a = max(ja, d) - d
            b = jb - d
        if b < a:
            continue
        if kind == 0:
            _arc_dirs(a, b + 1, p0, p1, p2, tau2, ux_t, uy_t, hi)
        else:
            _flat_dirs(a, b + 1, p0, p1, p2, ux_t, uy_t, hi)


@njit(cache=True, error_model="numpy")
def _static(cx, cy, c, s, hx, hy, r, ux_t, uy_t, tau, rho, hi, pieces):
    """Tightens hi[j] by the first-hit speed of a static obstacle on each ray it covers.

    The first hit of a ray from the origin lies on the part of S' visible from the origin: a
    chain of corner arcs and at most two flat sides, in angular order. Each direction is
    assigned to exactly one piece by the view angles of the flats' end points, and the piece's
    closed form is applied (a quadratic for an arc, one division for a flat side). On an arc
    the first hit is the hit on that corner's disk, as every corner disk lies inside S'.
    ux_t, uy_t are the (d,) direction vectors already scaled by the horizon; pieces is a
    (5, 5) float64 scratch array.
    """
    d = ux_t.shape[0]
    step = 2.0 * math.pi / d
    tau2 = tau * tau
    r2 = r * r
    if hx == 0.0 and hy == 0.0:
        e1x, e1y, e2x, e2y, _ = _disk_tangents(cx, cy, r)
        j0, j1 = _index_range(e1x, e1y, e2x, e2y, step, d)
        _piece(0, j0, j1, cx, cy, cx * cx + cy * cy - r2, tau2, ux_t, uy_t, hi)
        return
    # Span of the part that can come within rho: clip the core along its long axis.
    if hx >= hy:
        ax, ay, bx, by, hl, hs = c, s, -s, c, hx, hy
    else:
        ax, ay, bx, by, hl, hs = -s, c, c, s, hy, hx
    pa = cx * ax + cy * ay
    rr = rho + r + hs
    disc = pa * pa - (cx * cx + cy * cy - rr * rr)
    if disc < 0.0:
        return
    sq = math.sqrt(disc)
    tlo = max(-pa - sq, -hl)
    thi = min(-pa + sq, hl)
    if tlo > thi:
        return
    tm = 0.5 * (tlo + thi)
    e1x, e1y, e2x, e2y, _, _ = _rrect_tangents(
        cx + tm * ax, cy + tm * ay, ax, ay, bx, by, 0.5 * (thi - tlo), hs, r
    )
    # Index coordinates x = (angle + pi)/step, unwrapped from the clipped span's start.
    base = (math.atan2(e1y, e1x) + math.pi) / step
    inv_step = 1.0 / step
    x_hi = base + math.atan2(e1x * e2y - e1y * e2x, e1x * e2x + e1y * e2y) * inv_step
    j_lo = int(math.ceil(base - _INDEX_SLACK))
    j_hi = int(math.floor(x_hi + _INDEX_SLACK))
    if j_hi - j_lo + 1 > d:
        j_hi = j_lo + d - 1

    # Box frame: a = (c, s), b = (-s, c); the robot origin there is (ox, oy).
    ox = -(c * cx + s * cy)
    oy = s * cx - c * cy
    ex = hx + r
    ey = hy + r
    # Up to two visible flats, each: x of its first and second end (in angular order), its
    # line n.X = q, and the corners at its two ends.
    nflat = 0
    ax0 = ax1 = anx = any_ = aq = ak0x = ak0y = ak1x = ak1y = 0.0
    bx0 = bx1 = bnx = bny = bq = bk0x = bk0y = bk1x = bk1y = 0.0
    for side in range(4):
        if side == 0:
            vis, nbx, nby, q, hu, hv = ox > ex, 1.0, 0.0, ex - ox, hx, hy
        elif side == 1:
            vis, nbx, nby, q, hu, hv = ox < -ex, -1.0, 0.0, ex + ox, hx, hy
        elif side == 2:
            vis, nbx, nby, q, hu, hv = oy > ey, 0.0, 1.0, ey - oy, hy, hx
        else:
            vis, nbx, nby, q, hu, hv = oy < -ey, 0.0, -1.0, ey + oy, hy, hx
        if not vis:
            continue
        # Robot-frame normal n and tangent t (the box axes turned by (c, s)).
        nx = c * nbx - s * nby
        ny = s * nbx + c * nby
        tx = -ny
        ty = nx
        # End points P = g + (hu + r) n -+ hv t; their corners K = g + hu n -+ hv t.
        px = cx + (hu + r) * nx - hv * tx
        py = cy + (hu + r) * ny - hv * ty
        xm = base + math.atan2(e1x * py - e1y * px, e1x * px + e1y * py) * inv_step
        px = cx + (hu + r) * nx + hv * tx
        py = cy + (hu + r) * ny + hv * ty
        xp = base + math.atan2(e1x * py - e1y * px, e1x * px + e1y * py) * inv_step
        sg = -1.0 if xm <= xp else 1.0  # sign of the end that comes first
        k0x = cx + hu * nx + sg * hv * tx
        k0y = cy + hu * ny + sg * hv * ty
        k1x = cx + hu * nx - sg * hv * tx
        k1y = cy + hu * ny - sg * hv * ty
        x0 = min(xm, xp)
        x1 = max(xm, xp)
        if nflat == 0:
            ax0, ax1, anx, any_, aq, ak0x, ak0y, ak1x, ak1y = x0, x1, nx, ny, q, k0x, k0y, k1x, k1y
        else:
            bx0, bx1, bnx, bny, bq, bk0x, bk0y, bk1x, bk1y = x0, x1, nx, ny, q, k0x, k0y, k1x, k1y
        nflat += 1
    # Pieces in angular order: arc, flat, (arc, flat,) arc; piece i covers x in (x_i, x_i+1].
    # Columns: kind (0 arc, 1 flat), x where it ends, then corner x, y or normal x, y, and q.
    if nflat == 0:
        # The origin is in a corner region: only the nearest corner's arc is visible.
        fa = hx if ox > 0.0 else -hx
        fb = hy if oy > 0.0 else -hy
        kx = cx + fa * c - fb * s
        ky = cy + fa * s + fb * c
        pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3] = 0.0, np.inf, kx, ky
        npieces = 1
    else:
        if nflat == 2 and bx0 < ax0:
            ax0, ax1, anx, any_, aq, ak0x, ak0y, ak1x, ak1y, bx0, bx1, bnx, bny, bq, bk0x, bk0y, bk1x, bk1y = (
                bx0, bx1, bnx, bny, bq, bk0x, bk0y, bk1x, bk1y, ax0, ax1, anx, any_, aq, ak0x, ak0y, ak1x, ak1y
            )  # fmt: skip
        pieces[0, 0], pieces[0, 1], pieces[0, 2], pieces[0, 3] = 0.0, ax0, ak0x, ak0y
        pieces[1, 0], pieces[1, 1], pieces[1, 2], pieces[1, 3], pieces[1, 4] = (
            1.0,
            ax1,
            anx,
            any_,
            aq,
        )
        npieces = 2
        if nflat == 2:
            pieces[2, 0], pieces[2, 1], pieces[2, 2], pieces[2, 3] = 0.0, bx0, bk0x, bk0y
            pieces[3, 0], pieces[3, 1], pieces[3, 2], pieces[3, 3], pieces[3, 4] = (
                1.0,
                bx1,
                bnx,
                bny,
                bq,
            )
            npieces = 4
            ak1x, ak1y = bk1x, bk1y
        pieces[npieces, 0], pieces[npieces, 1] = 0.0, np.inf
        pieces[npieces, 2], pieces[npieces, 3] = ak1x, ak1y
        npieces += 1
    j = j_lo
    for i in range(npieces):
        x_end = pieces[i, 1]
        je = j_hi if x_end == np.inf else min(j_hi, int(math.floor(x_end)))
        if pieces[i, 0] == 0.0:
            kx = pieces[i, 2]
            ky = pieces[i, 3]
            _piece(0, j, je, kx, ky, kx * kx + ky * ky - r2, tau2, ux_t, uy_t, hi)
        else:
            _piece(1, j, je, pieces[i, 2], pieces[i, 3], pieces[i, 4], tau2, ux_t, uy_t, hi)
        j = max(j, je + 1)


@njit(cache=True, error_model="numpy")
def _circle_dirs(
    ja,
    jb,
    px,
    py,
    cc,
    tau2,
    e1x,
    e1y,
    e2x,
    e2y,
    nx,
    ny,
    k1,
    k2,
    k3,
    zero_in,
    v_max,
    ux_t,
    uy_t,
    lo,
    hi,
):
    """Directions ja <= j < jb of a moving disk, branch-free so that LLVM vectorises it.

    (px, py) = W0 - centre, cc = |W0 - centre|^2 - R^2, tau2 = tau^2; the rest as in
    :func:`_moving`. Masked lanes may divide by zero; their values are never selected.
    """
    inv = 1.0 / tau2
    uxs = ux_t[ja:jb]
    uys = uy_t[ja:jb]
    los = lo[ja:jb]
    his = hi[ja:jb]
    for j in range(uxs.shape[0]):
        ux = uxs[j]
        uy = uys[j]
        # X(s) = W0 + s*U in the grown disk: a quadratic in s.
        bh = px * ux + py * uy
        disc = bh * bh - cc * tau2
        hit_a = disc >= 0.0
        sq = math.sqrt(disc if hit_a else 0.0)
        a0 = (-bh - sq) * inv
        a1 = (-bh + sq) * inv
        # cone ∩ H: three constraints alpha*s + beta >= 0.
        al1 = e1x * uy - e1y * ux
        al2 = ux * e2y - uy * e2x
        al3 = nx * ux + ny * uy
        q1 = -k1 / al1
        q2 = -k2 / al2
        q3 = -k3 / al3
        l1 = q1 if al1 > 0.0 else -np.inf
        l2 = q2 if al2 > 0.0 else -np.inf
        l3 = q3 if al3 > 0.0 else -np.inf
        u1 = q1 if al1 < 0.0 else np.inf
        u2 = q2 if al2 < 0.0 else np.inf
        u3 = q3 if al3 < 0.0 else np.inf
        blo = l1 if l1 > l2 else l2
        blo = blo if blo > l3 else l3
        bhi = u1 if u1 < u2 else u2
        bhi = bhi if bhi < u3 else u3
        bad = (
            ((al1 == 0.0) & (k1 < 0.0)) | ((al2 == 0.0) & (k2 < 0.0)) | ((al3 == 0.0) & (k3 < 0.0))
        )
        hit_b = (blo <= bhi) & (not bad)
        both = hit_a & hit_b
        amin = a0 if a0 < blo else blo
        bmax = a1 if a1 > bhi else bhi
        a = amin if both else (a0 if hit_a else blo)
        b = bmax if both else (a1 if hit_a else bhi)
        hit = hit_a | hit_b
        if zero_in:
            # Safe speeds are [b, v_max]: faster than the obstacle can catch up.
            v = b if b > 0.0 else 0.0
            v = v if v < v_max else v_max
            v = v if hit else 0.0
            h = los[j]
            los[j] = v if v > h else h
        else:
            v = a if a > 0.0 else 0.0
            v = v if (hit & (b > 0.0)) else np.inf
            h = his[j]
            his[j] = v if v < h else h


@njit(cache=True, error_model="numpy")
def _moving(cx, cy, c, s, hx, hy, r, r1, wx, wy, ux_t, uy_t, rho, tau, v_max, lo, hi, force_zero):
    """Applies Algorithm 1's per-obstacle rule for a moving obstacle to lo/hi.

    ``force_zero`` applies the 0-in-VO rule even when this shape alone does not reach the
    standing robot: a polygon's edge pieces take the rule of the whole polygon.
    """
    d = ux_t.shape[0]
    step = 2.0 * math.pi / d
    # Tangent rays from the origin to S' and their tangent points T1 = l1*e1, T2 = l2*e2.
    if hx == 0.0 and hy == 0.0:
        e1x, e1y, e2x, e2y, l1 = _disk_tangents(cx, cy, r)
        l2 = l1
    else:
        e1x, e1y, e2x, e2y, l1, l2 = _rrect_tangents(cx, cy, c, s, -s, c, hx, hy, r)
    t1x = l1 * e1x
    t1y = l1 * e1y
    # Chord normal, pointing away from the origin; H = {X : n.X >= ch}.
    nx = l2 * e2y - t1y
    ny = -(l2 * e2x - t1x)
    ch = nx * t1x + ny * t1y
    w0x = -tau * wx
    w0y = -tau * wy
    k1 = e1x * w0y - e1y * w0x  # cross(e1, W0)
    k2 = w0x * e2y - w0y * e2x  # cross(W0, e2)
    k3 = nx * w0x + ny * w0y - ch
    # W0 in the box frame.
    pwx = c * (w0x - cx) + s * (w0y - cy)
    pwy = -s * (w0x - cx) + c * (w0y - cy)
    exw = max(abs(pwx) - hx, 0.0)
    eyw = max(abs(pwy) - hy, 0.0)
    zero_in = (
        force_zero or (exw * exw + eyw * eyw <= r * r) or (k1 >= 0.0 and k2 >= 0.0 and k3 >= 0.0)
    )

    j0 = 0
    j1 = d - 1
    mx_ = e1x + e2x
    my_ = e1y + e2y
    mn_ = math.sqrt(mx_ * mx_ + my_ * my_)
    cosb = (mx_ * e1x + my_ * e1y) / mn_ if mn_ > 0.0 else 0.0
    if not zero_in and cosb > 1e-3:
        # Pentagon (ccw) holding cone(S') ∩ annulus(r1, |W0| + rho), relative to W0.
        r2 = math.sqrt(w0x * w0x + w0y * w0y) + rho
        ra = r2 / (cosb * mn_)
        v0x, v0y = r1 * e1x - w0x, r1 * e1y - w0y
        v1x, v1y = r2 * e1x - w0x, r2 * e1y - w0y
        v2x, v2y = ra * mx_ - w0x, ra * my_ - w0y
        v3x, v3y = r2 * e2x - w0x, r2 * e2y - w0y
        v4x, v4y = r1 * e2x - w0x, r1 * e2y - w0y
        # W0 (now the origin) inside the pentagon: no pruning.
        inside = (
            (v1x - v0x) * (-v0y) - (v1y - v0y) * (-v0x) >= 0.0
            and (v2x - v1x) * (-v1y) - (v2y - v1y) * (-v1x) >= 0.0
            and (v3x - v2x) * (-v2y) - (v3y - v2y) * (-v2x) >= 0.0
            and (v4x - v3x) * (-v3y) - (v4y - v3y) * (-v3x) >= 0.0
            and (v0x - v4x) * (-v4y) - (v0y - v4y) * (-v4x) >= 0.0
        )
        if not inside:
            # Span, seen from W0, of pentagon ∩ disk(W0, rho): its vertices inside the disk and
            # its edges' crossings with the circle.
            have = False
            mnx = mny = mxx = mxy = 0.0
            rho2 = rho * rho
            if v0x * v0x + v0y * v0y <= rho2:
                have, mnx, mny, mxx, mxy = _acc(v0x, v0y, have, mnx, mny, mxx, mxy)
            if v1x * v1x + v1y * v1y <= rho2:
                have, mnx, mny, mxx, mxy = _acc(v1x, v1y, have, mnx, mny, mxx, mxy)
            if v2x * v2x + v2y * v2y <= rho2:
                have, mnx, mny, mxx, mxy = _acc(v2x, v2y, have, mnx, mny, mxx, mxy)
            if v3x * v3x + v3y * v3y <= rho2:
                have, mnx, mny, mxx, mxy = _acc(v3x, v3y, have, mnx, mny, mxx, mxy)
            if v4x * v4x + v4y * v4y <= rho2:
                have, mnx, mny, mxx, mxy = _acc(v4x, v4y, have, mnx, mny, mxx, mxy)
            have, mnx, mny, mxx, mxy = _edge_circle(
                v0x, v0y, v1x, v1y, rho, have, mnx, mny, mxx, mxy
            )
            have, mnx, mny, mxx, mxy = _edge_circle(
                v1x, v1y, v2x, v2y, rho, have, mnx, mny, mxx, mxy
            )
            have, mnx, mny, mxx, mxy = _edge_circle(
                v2x, v2y, v3x, v3y, rho, have, mnx, mny, mxx, mxy
            )
            have, mnx, mny, mxx, mxy = _edge_circle(
                v3x, v3y, v4x, v4y, rho, have, mnx, mny, mxx, mxy
            )
            have, mnx, mny, mxx, mxy = _edge_circle(
                v4x, v4y, v0x, v0y, rho, have, mnx, mny, mxx, mxy
            )
            if not have:
                return  # the VO lies beyond every reachable velocity
            j0, j1 = _index_range(mnx, mny, mxx, mxy, step, d)

    if hx == 0.0 and hy == 0.0:
        px = w0x - cx
        py = w0y - cy
        cc = px * px + py * py - r * r
        tau2 = tau * tau
        for part in range(2):  # [j0, j1] may run past d-1 and continue at 0
            ja = j0 if part == 0 else 0
            jb = min(j1 + 1, d) if part == 0 else j1 + 1 - d
            if jb > ja:
                _circle_dirs(ja, jb, px, py, cc, tau2, e1x, e1y, e2x, e2y, nx, ny, k1, k2, k3, zero_in, v_max, ux_t, uy_t, lo, hi)  # fmt: skip
        return
    for jj in range(j0, j1 + 1):
        j = _wrap(jj, d)
        ux = ux_t[j]
        uy = uy_t[j]
        hit_a, a0, a1 = _line_rrect(pwx, pwy, c * ux + s * uy, -s * ux + c * uy, hx, hy, r)
        # cone ∩ H along X(s) = W0 + s*U: alpha*s + beta >= 0 for three (alpha, beta).
        blo = -np.inf
        bhi = np.inf
        hit_b = True
        al = e1x * uy - e1y * ux
        if al > 0.0:
            blo = max(blo, -k1 / al)
        elif al < 0.0:
            bhi = min(bhi, -k1 / al)
        elif k1 < 0.0:
            hit_b = False
        al = ux * e2y - uy * e2x
        if al > 0.0:
            blo = max(blo, -k2 / al)
        elif al < 0.0:
            bhi = min(bhi, -k2 / al)
        elif k2 < 0.0:
            hit_b = False
        al = nx * ux + ny * uy
        if al > 0.0:
            blo = max(blo, -k3 / al)
        elif al < 0.0:
            bhi = min(bhi, -k3 / al)
        elif k3 < 0.0:
            hit_b = False
        if blo > bhi:
            hit_b = False
        if hit_a and hit_b:
            a = min(a0, blo)
            b = max(a1, bhi)
        elif hit_a:
            a = a0
            b = a1
        elif hit_b:
            a = blo
            b = bhi
        else:
            continue
        if zero_in:
            # Safe speeds are [b, v_max]: faster than the obstacle can catch up.
            v = min(max(b, 0.0), v_max)
            if v > lo[j]:
                lo[j] = v
        elif b > 0.0:
            v = max(a, 0.0)
            if v < hi[j]:
                hi[j] = v


@njit(cache=True, error_model="numpy")
def _obstacle(cx, cy, c, s, hx, hy, r, wx, wy, ux_t, uy_t, v_max, tau, lo, hi, pieces, force_zero):
    """Folds one robot-frame rounded rectangle into lo/hi. Returns True if it overlaps now."""
    # Distance from the robot origin to the core, in the box frame.
    ex = max(abs(c * cx + s * cy) - hx, 0.0)
    ey = max(abs(s * cx - c * cy) - hy, 0.0)
    dist2 = ex * ex + ey * ey
    if dist2 <= r * r:
        return True
    rho = tau * v_max
    r1 = math.sqrt(dist2) - r
    if wx == 0.0 and wy == 0.0:
        if r1 <= rho:
            _static(cx, cy, c, s, hx, hy, r, ux_t, uy_t, tau, rho, hi, pieces)
    elif r1 <= rho + tau * math.sqrt(wx * wx + wy * wy):
        _moving(
            cx, cy, c, s, hx, hy, r, r1, wx, wy, ux_t, uy_t, rho, tau, v_max, lo, hi, force_zero
        )
    return False


@njit(cache=True, error_model="numpy")
def _seg_dist2(ax, ay, bx, by, px, py):
    """Squared distance from the point P to the segment A-B."""
    dx = bx - ax
    dy = by - ay
    ll = dx * dx + dy * dy
    t = 0.0
    if ll > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / ll, 0.0), 1.0)
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return ex * ex + ey * ey


@njit(cache=True, error_model="numpy")
def _path_meets_capsule(wx, wy, ax, ay, bx, by, r):
    """Whether the segment from the origin to W comes within r of the segment A-B."""
    # Proper crossing: A, B on opposite sides of 0-W and 0, W on opposite sides of A-B.
    ca = wx * ay - wy * ax
    cb = wx * by - wy * bx
    co = (bx - ax) * (-ay) - (by - ay) * (-ax)
    cw = (bx - ax) * (wy - ay) - (by - ay) * (wx - ax)
    if ca * cb < 0.0 and co * cw < 0.0:
        return True
    r2 = r * r
    return (
        _seg_dist2(ax, ay, bx, by, 0.0, 0.0) <= r2
        or _seg_dist2(ax, ay, bx, by, wx, wy) <= r2
        or _seg_dist2(0.0, 0.0, wx, wy, ax, ay) <= r2
        or _seg_dist2(0.0, 0.0, wx, wy, bx, by) <= r2
    )


@njit(cache=True, error_model="numpy")
def _front_flat(pxy, i, k, r):
    """Edge i (vertex i -> i+1) of a ccw polygon: (front, flat seen, mx, my, c).

    ``front``: the origin lies beyond the edge's line (m.a < 0, m the outward unit normal);
    ``flat seen``: also beyond its outward offset m.X = c = m.a + r, so that the flat is hit.
    """
    j = i + 1 if i + 1 < k else 0
    ex, ey = pxy[j, 0] - pxy[i, 0], pxy[j, 1] - pxy[i, 1]
    ln = math.sqrt(ex * ex + ey * ey)
    if ln == 0.0:
        return False, False, 0.0, 0.0, 0.0
    mx, my = ey / ln, -ex / ln
    ma = mx * pxy[i, 0] + my * pxy[i, 1]
    return ma < 0.0, ma + r < 0.0, mx, my, ma + r


@njit(cache=True, error_model="numpy")
def _ccw_range(e1x, e1y, e2x, e2y, step, d):
    """Unwrapped direction indices on the arc from unit ray e1 ccw to e2, e2 at most pi ahead.

    The span comes from one atan2 of (cross, dot), so rounding can never turn a tiny or empty
    arc into a full circle (as two separate atan2 calls can); an e2 behind e1 is empty.
    """
    span = math.atan2(e1x * e2y - e1y * e2x, e1x * e2x + e1y * e2y)
    x0 = (math.atan2(e1y, e1x) + math.pi) / step
    j0 = int(math.ceil(x0 - _INDEX_SLACK))
    j1 = int(math.floor(x0 + max(span, 0.0) / step + _INDEX_SLACK))
    if j1 - j0 + 1 > d:
        j1 = j0 + d - 1
    return j0, j1


@njit(cache=True, error_model="numpy")
def _static_polygon(pxy, k, r, ux_t, uy_t, tau, rho, hi):
    """Tightens hi[j] by the first-hit speed of a static convex polygon grown by r.

    ``pxy`` (>= k, 2) holds the robot-frame ccw vertices; the origin is outside ``S'``. A ray
    from outside enters ``S'`` through the outward-offset flat of a front edge (the origin
    beyond the edge's line) or the arc of one of its end vertices; a vertex between two other
    edges is never entered. Seen from the origin the front chain runs clockwise, flat, arc,
    flat, ..., so each flat covers the view angles of its end points and each arc those
    between its neighbouring flats' ends (or its disk's tangent where no flat is seen). Every
    piece lies in ``S'``, so the minimum over the pieces is the first hit, exactly; the
    ranges are widened by the index slack, never narrowed.
    """
    d = ux_t.shape[0]
    step = 2.0 * math.pi / d
    tau2 = tau * tau
    r2 = r * r
    for i in range(k):
        front, seen, mx, my, c = _front_flat(pxy, i, k, r)
        j = i + 1 if i + 1 < k else 0
        if seen and -c <= rho:
            ax, ay, bx, by = pxy[i, 0], pxy[i, 1], pxy[j, 0], pxy[j, 1]
            p1x, p1y = ax + r * mx, ay + r * my
            p2x, p2y = bx + r * mx, by + r * my
            n1 = math.sqrt(p1x * p1x + p1y * p1y)
            n2 = math.sqrt(p2x * p2x + p2y * p2y)
            # Seen from outside, a ccw edge runs clockwise: its flat spans P2 -> P1 ccw.
            j0, j1 = _ccw_range(p2x / n2, p2y / n2, p1x / n1, p1y / n1, step, d)
            _piece(1, j0, j1, mx, my, c, tau2, ux_t, uy_t, hi)
    for i in range(k):  # vertex i: edge i-1 ends at it, edge i starts at it
        h = i - 1 if i > 0 else k - 1
        f_prev, s_prev, mpx, mpy, _ = _front_flat(pxy, h, k, r)
        f_next, s_next, mnx, mny, _ = _front_flat(pxy, i, k, r)
        if not (f_prev or f_next):
            continue
        vx, vy = pxy[i, 0], pxy[i, 1]
        c2 = vx * vx + vy * vy - r2
        if c2 <= 0.0 or math.sqrt(vx * vx + vy * vy) - r > rho:
            continue
        e1x, e1y, e2x, e2y, _ = _disk_tangents(vx, vy, r)  # clockwise tangent first
        if s_next:  # ccw, the arc starts where edge i's flat starts
            qx, qy = vx + r * mnx, vy + r * mny
            nq = math.sqrt(qx * qx + qy * qy)
            e1x, e1y = qx / nq, qy / nq
        if s_prev:  # and ends where edge i-1's flat ends
            qx, qy = vx + r * mpx, vy + r * mpy
            nq = math.sqrt(qx * qx + qy * qy)
            e2x, e2y = qx / nq, qy / nq
        # Empty at a straight vertex between two seen flats: its arc is hidden there.
        j0, j1 = _ccw_range(e1x, e1y, e2x, e2y, step, d)
        _piece(0, j0, j1, vx, vy, c2, tau2, ux_t, uy_t, hi)


@njit(cache=True, error_model="numpy")
def _polygon(rx, ry, cr, sr, verts, vx, vy, r, ux_t, uy_t, v_max, tau, lo, hi, pieces, pxy):
    """Folds one world-frame convex polygon into lo/hi. Returns True if it overlaps now.

    ``verts`` is (K, 2), counter-clockwise, NaN rows after the last vertex; the polygon moves
    (without turning) at the world-frame (vx, vy); ``pxy`` is (>= K, 2) scratch. ``S'`` =
    polygon ⊕ disk(r) is the polygon plus one capsule (a rounded rectangle with hy = 0) per
    edge. A segment from the robot (outside ``S'``) that meets ``S'`` enters it through a
    front edge's capsule (the origin beyond the edge's line), so those capsules give the VO:
    the union of their VOs, one interval per direction. Algorithm 1's rule is the whole
    polygon's, so when the polygon reaches the standing robot every capsule takes the
    0-in-VO rule (``force_zero``). A static polygon takes :func:`_static_polygon`.
    """
    k = 0
    while k < verts.shape[0] and verts[k, 0] == verts[k, 0]:
        k += 1
    for i in range(k):  # robot frame
        dx = verts[i, 0] - rx
        dy = verts[i, 1] - ry
        pxy[i, 0] = cr * dx + sr * dy
        pxy[i, 1] = -sr * dx + cr * dy
    if vx == 0.0 and vy == 0.0:
        wx = 0.0
        wy = 0.0
    else:
        wx = cr * vx + sr * vy  # robot frame
        wy = -sr * vx + cr * vy
    w0x = -tau * wx
    w0y = -tau * wy
    moving = wx != 0.0 or wy != 0.0
    inside = True
    zero_in = False
    dmin2 = np.inf
    for i in range(k):
        j = i + 1 if i + 1 < k else 0
        ax, ay, bx, by = pxy[i, 0], pxy[i, 1], pxy[j, 0], pxy[j, 1]
        if (bx - ax) * (-ay) - (by - ay) * (-ax) < 0.0:
            inside = False  # the origin is right of a ccw edge
        dmin2 = min(dmin2, _seg_dist2(ax, ay, bx, by, 0.0, 0.0))
        if moving and not zero_in:
            zero_in = _path_meets_capsule(w0x, w0y, ax, ay, bx, by, r)
    if inside or dmin2 <= r * r:
        return True
    rho = tau * v_max
    if not moving:
        if math.sqrt(dmin2) - r <= rho:
            _static_polygon(pxy, k, r, ux_t, uy_t, tau, rho, hi)
        return False
    for i in range(k):
        j = i + 1 if i + 1 < k else 0
        ax, ay, bx, by = pxy[i, 0], pxy[i, 1], pxy[j, 0], pxy[j, 1]
        ln = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        if ln == 0.0 or (by - ay) * ax - (bx - ax) * ay >= 0.0:
            continue  # a back edge (m.a >= 0, m the outward normal): never entered first
        _obstacle(
            0.5 * (ax + bx), 0.5 * (ay + by), (bx - ax) / ln, (by - ay) / ln, 0.5 * ln, 0.0, r,
            wx, wy, ux_t, uy_t, v_max, tau, lo, hi, pieces, zero_in,
        )  # fmt: skip
    return False


@njit(cache=True, error_model="numpy")
def _finish(b, blocked, lo, hi, out):
    for j in range(lo.shape[0]):
        if blocked or hi[j] <= lo[j]:
            out[b, j, 0] = 0.0
            out[b, j, 1] = 0.0
        else:
            out[b, j, 0] = lo[j]
            out[b, j, 1] = hi[j]


@njit(cache=True, error_model="numpy")
def _world_obstacle(
    rx, ry, cr, sr, x, y, cy_, sy_, hx, hy, rad, vx, vy, r_a, ux_t, uy_t, v_max, tau, lo, hi, pieces
):
    """World-frame rounded rectangle (yaw given as cos/sin) -> robot frame -> _obstacle.

    Position p' = R(yaw_r)^T (p - p_r), velocity v' = R(yaw_r)^T v, yaw' = yaw - yaw_r; the
    radius grows by the robot radius (the Minkowski sum with the robot disk).
    """
    dx = x - rx
    dy = y - ry
    cx = cr * dx + sr * dy
    cy = -sr * dx + cr * dy
    c = cy_ * cr + sy_ * sr
    s = sy_ * cr - cy_ * sr
    if vx == 0.0 and vy == 0.0:
        wx = 0.0
        wy = 0.0
    else:
        wx = cr * vx + sr * vy
        wy = -sr * vx + cr * vy
    return _obstacle(
        cx, cy, c, s, hx, hy, rad + r_a, wx, wy, ux_t, uy_t, v_max, tau, lo, hi, pieces, False
    )


@njit(cache=True, error_model="numpy")
def _box_part(x, y, yaw, sx, sy, k, corners):
    """World-frame rounded-rectangle parameters of a box, or of its corner k (corners model).

    Returns (x, y, cos yaw, sin yaw, hx, hy). The paper's corner model replaces a box by four
    point obstacles at its corners, moving with the box.
    """
    cb = math.cos(yaw)
    sb = math.sin(yaw)
    hx = 0.5 * sx
    hy = 0.5 * sy
    if not corners:
        return x, y, cb, sb, hx, hy
    fa = 1.0 if (k & 1) else -1.0
    fb = 1.0 if (k & 2) else -1.0
    return x + fa * hx * cb - fb * hy * sb, y + fa * hx * sb + fb * hy * cb, 1.0, 0.0, 0.0, 0.0


@njit(cache=True, error_model="numpy")
def kernel_arrays(
    robots, circles, boxes, segments, polygons, poly_vel, corners, r_a, ux_t, uy_t, v_max, tau, out
):
    """Labels for world-frame obstacle arrays (see ``safe_velocity_regions``).

    Args:
        robots: (B, 3) x, y, yaw. circles: (B, Nc, 5). boxes: (B, Nb, 7). segments: (B, Ns, 4).
            A NaN x (column 0) marks an absent obstacle. polygons: (B, P, K, 2) ccw convex
            vertices, NaN-padded (a NaN first vertex: absent); poly_vel: (B, P, 2).
        corners: True for box_model="corners". r_a: robot radius.
        ux_t, uy_t: (d,) robot-frame direction vectors times the horizon tau.
        out: (B, d, 2) float32, written in place; empty intervals are (0, 0).
    """
    n_b = robots.shape[0]
    d = ux_t.shape[0]
    lo = np.empty(d)
    hi = np.empty(d)
    pieces = np.zeros((5, 5))
    pxy = np.empty((max(polygons.shape[2], 1), 2))  # a polygon's robot-frame vertices
    n_c = circles.shape[1]
    n_x = boxes.shape[1]
    n_s = segments.shape[1]
    n_sub = 4 if corners else 1
    for b in range(n_b):
        lo[:] = 0.0
        hi[:] = v_max
        rx = robots[b, 0]
        ry = robots[b, 1]
        cr = math.cos(robots[b, 2])
        sr = math.sin(robots[b, 2])
        blocked = False
        # One flat loop over circles, box parts and segments, with a single call site.
        for i in range(n_c + n_x * n_sub + n_s):
            if i < n_c:
                x = circles[b, i, 0]
                if x != x:
                    continue
                y, ca, sa, hx, hy = circles[b, i, 1], 1.0, 0.0, 0.0, 0.0
                rad, vx, vy = circles[b, i, 2], circles[b, i, 3], circles[b, i, 4]
            elif i < n_c + n_x * n_sub:
                m = (i - n_c) // n_sub
                if boxes[b, m, 0] != boxes[b, m, 0]:
                    continue
                x, y, ca, sa, hx, hy = _box_part(
                    boxes[b, m, 0], boxes[b, m, 1], boxes[b, m, 2], boxes[b, m, 3],
                    boxes[b, m, 4], (i - n_c) % n_sub, corners,
                )  # fmt: skip
                rad, vx, vy = 0.0, boxes[b, m, 5], boxes[b, m, 6]
            else:
                m = i - n_c - n_x * n_sub
                x0 = segments[b, m, 0]
                if x0 != x0:
                    continue
                y0 = segments[b, m, 1]
                x1 = segments[b, m, 2]
                y1 = segments[b, m, 3]
                ln = math.sqrt((x1 - x0) ** 2 + (y1 - y0) ** 2)
                ca = (x1 - x0) / ln if ln > 0.0 else 1.0
                sa = (y1 - y0) / ln if ln > 0.0 else 0.0
                x, y, hx, hy = 0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * ln, 0.0
                rad, vx, vy = 0.0, 0.0, 0.0
            if _world_obstacle(
                rx, ry, cr, sr, x, y, ca, sa, hx, hy, rad, vx, vy, r_a, ux_t, uy_t, v_max, tau,
                lo, hi, pieces,
            ):  # fmt: skip
                blocked = True
                break
        for m in range(polygons.shape[1]):
            if blocked:
                break
            if polygons[b, m, 0, 0] != polygons[b, m, 0, 0]:
                continue
            blocked = _polygon(
                rx, ry, cr, sr, polygons[b, m], poly_vel[b, m, 0], poly_vel[b, m, 1], r_a,
                ux_t, uy_t, v_max, tau, lo, hi, pieces, pxy,
            )  # fmt: skip
        _finish(b, blocked, lo, hi, out)


@njit(cache=True, error_model="numpy")
def kernel_records(robots, obstacles, footprints, corners, r_a, ux_t, uy_t, v_max, tau, out):
    """Labels for stored rows: robots (B, >=3) x, y, yaw...; obstacles (B, M, OBSTACLE_FIELDS) OBS_* rows.

    Kinds: 0 circle (size_x = diameter), 1 box (full sides), 2 segment (centre, yaw along the
    wall, size_x = length; never split into corners), 3 polygon (its world-frame ccw vertices
    in ``footprints[b, m]``, (B, M, K, 2) NaN-padded; velocity from the row). A NaN OBS_X
    marks an absent row.
    """
    n_b = robots.shape[0]
    n_m = obstacles.shape[1]
    d = ux_t.shape[0]
    lo = np.empty(d)
    hi = np.empty(d)
    pieces = np.zeros((5, 5))
    pxy = np.empty((max(footprints.shape[2], 1), 2))  # a polygon's robot-frame vertices
    n_sub = 4 if corners else 1
    for b in range(n_b):
        lo[:] = 0.0
        hi[:] = v_max
        rx = robots[b, 0]
        ry = robots[b, 1]
        cr = math.cos(robots[b, 2])
        sr = math.sin(robots[b, 2])
        blocked = False
        for i in range(n_m * n_sub):
            m = i // n_sub
            k = i % n_sub
            if obstacles[b, m, _X] != obstacles[b, m, _X]:
                continue
            kind = obstacles[b, m, _KIND]
            if kind != _BOX and k > 0:
                continue  # only boxes split into corners
            sx = obstacles[b, m, _SX]
            vx = obstacles[b, m, _VX]
            vy = obstacles[b, m, _VY]
            if kind == _POLYGON:
                if _polygon(
                    rx, ry, cr, sr, footprints[b, m], vx, vy, r_a, ux_t, uy_t, v_max, tau,
                    lo, hi, pieces, pxy,
                ):  # fmt: skip
                    blocked = True
                    break
                continue
            if kind == _CIRCLE:
                x, y, ca, sa, hx, hy = obstacles[b, m, _X], obstacles[b, m, _Y], 1.0, 0.0, 0.0, 0.0
                rad = 0.5 * sx
            else:
                sy = obstacles[b, m, _SY] if kind == _BOX else 0.0
                x, y, ca, sa, hx, hy = _box_part(
                    obstacles[b, m, _X], obstacles[b, m, _Y], obstacles[b, m, _YAW], sx, sy, k,
                    corners and kind == _BOX,
                )  # fmt: skip
                rad = 0.0
            if _world_obstacle(
                rx, ry, cr, sr, x, y, ca, sa, hx, hy, rad, vx, vy, r_a, ux_t, uy_t, v_max, tau,
                lo, hi, pieces,
            ):  # fmt: skip
                blocked = True
                break
        _finish(b, blocked, lo, hi, out)
