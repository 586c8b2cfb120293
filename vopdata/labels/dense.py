"""Dense numpy reference for the labeller: the same exact maths, no pruning, no compilation.

Every (sample, obstacle, direction) triple is evaluated with the general moving-obstacle
formula (also for static obstacles, where the compiled kernel takes a ray-cast shortcut), so
it doubles as a cross-check of the kernel's pruning and static path. It is the baseline of
``bench/bench_labels.py``; use :func:`vopdata.labels.safe_velocity_regions` for real work.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vopdata.labels._kernel import P_COS, P_HX, P_HY, P_R, P_SIN, P_WX, P_WY, P_X, P_Y
from vopdata.labels.config import LabelConfig
from vopdata.labels.region import (
    _check_polygons,
    _check_robots,
    _to_robot_frame,
    direction_angles,
    pack_scene,
    polygon_rows,
)

__all__ = ["safe_velocity_regions_dense", "regions_dense_packed"]

_PARALLEL = 1e-12


def _line_disk(
    px: np.ndarray, py: np.ndarray, dx: np.ndarray, dy: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Broadcast t-interval where |p + t*d| <= r: (hit, t0, t1)."""
    a = dx * dx + dy * dy
    bh = px * dx + py * dy
    disc = bh * bh - a * (px * px + py * py - r * r)
    hit = disc >= 0.0
    sq = np.sqrt(np.where(hit, disc, 0.0))
    return hit, (-bh - sq) / a, (-bh + sq) / a


def _line_rrect(
    px: np.ndarray,
    py: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    hx: np.ndarray,
    hy: np.ndarray,
    r: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Broadcast t-interval where p + t*d is within r of the box [-hx,hx]x[-hy,hy]."""
    t0 = np.full(np.broadcast(px, dx).shape, -np.inf)
    t1 = np.full_like(t0, np.inf)
    hit = np.ones(t0.shape, dtype=bool)
    for p, dd, h in ((px, dx, hx), (py, dy, hy)):
        e = h + r
        par = np.abs(dd) <= _PARALLEL
        safe_d = np.where(par, 1.0, dd)
        ta = (-e - p) / safe_d
        tb = (e - p) / safe_d
        t0 = np.where(par, t0, np.maximum(t0, np.minimum(ta, tb)))
        t1 = np.where(par, t1, np.minimum(t1, np.maximum(ta, tb)))
        hit &= ~(par & (np.abs(p) > e))
    hit &= t0 <= t1
    t0 = np.where(hit, t0, 0.0)
    t1 = np.where(hit, t1, 0.0)
    for end in (0, 1):
        t = t0 if end == 0 else t1
        qx = px + t * dx
        qy = py + t * dy
        corner = hit & (np.abs(qx) > hx) & (np.abs(qy) > hy)
        kx = np.where(qx > 0.0, hx, -hx)
        ky = np.where(qy > 0.0, hy, -hy)
        chit, c0, c1 = _line_disk(px - kx, py - ky, dx, dy, r)
        hit &= ~corner | chit
        if end == 0:
            t0 = np.where(corner, c0, t0)
        else:
            t1 = np.where(corner, c1, t1)
    hit &= t0 <= t1
    return hit, t0, t1


def _fold(
    ob: np.ndarray,
    disk: bool,
    config: LabelConfig,
    ux: np.ndarray,
    uy: np.ndarray,
    force_zero: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-obstacle safe-interval bounds for packed rows ob (B, M, 9), all present.

    Returns (lo (B, M, d), hi (B, M, d), overlap (B, M)). ``disk`` says every row has
    hx = hy = 0, which allows the plain line/disk formula and two tangent rays. ``force_zero``
    (B, M) rows take the 0-in-VO rule whatever their own shape says (a polygon's edges).
    """
    tau, v_max = config.horizon, config.v_max
    cx, cy, c, s = ob[..., P_X], ob[..., P_Y], ob[..., P_COS], ob[..., P_SIN]  # (B, M)
    hx, hy, r = ob[..., P_HX], ob[..., P_HY], ob[..., P_R]
    wx, wy = ob[..., P_WX], ob[..., P_WY]

    ox = -(c * cx + s * cy)
    oy = s * cx - c * cy
    dist = np.hypot(np.maximum(np.abs(ox) - hx, 0.0), np.maximum(np.abs(oy) - hy, 0.0))
    overlap = dist <= r  # (B, M)
    r = np.where(overlap, 0.5 * dist, r)  # keeps the tangent maths finite; masked below

    if disk:
        dc2 = cx * cx + cy * cy
        ll = np.sqrt(dc2 - r * r)
        e1x, e1y = (cx * ll + cy * r) / dc2, (-cx * r + cy * ll) / dc2
        e2x, e2y = (cx * ll - cy * r) / dc2, (cx * r + cy * ll) / dc2
        l1 = l2 = ll
    else:
        # Tangent rays: extreme angles of the four corner disks around the centre direction.
        sa = np.array([-1.0, 1.0, -1.0, 1.0])
        sb = np.array([-1.0, -1.0, 1.0, 1.0])
        kx = cx[..., None] + sa * hx[..., None] * c[..., None] - sb * hy[..., None] * s[..., None]
        ky = cy[..., None] + sa * hx[..., None] * s[..., None] + sb * hy[..., None] * c[..., None]
        kn2 = kx * kx + ky * ky  # (B, M, 4)
        ug = np.hypot(cx, cy)[..., None]
        ugx, ugy = cx[..., None] / ug, cy[..., None] / ug
        delta = np.arctan2(ugx * ky - ugy * kx, ugx * kx + ugy * ky)
        alpha = np.arcsin(np.minimum(r[..., None] / np.sqrt(kn2), 1.0))
        tl = np.sqrt(np.maximum(kn2 - r[..., None] ** 2, 0.0))
        i_lo = np.argmin(delta - alpha, axis=-1)[..., None]
        i_hi = np.argmax(delta + alpha, axis=-1)[..., None]
        thg = np.arctan2(cy, cx)
        th1 = thg + np.take_along_axis(delta - alpha, i_lo, -1)[..., 0]
        th2 = thg + np.take_along_axis(delta + alpha, i_hi, -1)[..., 0]
        l1 = np.take_along_axis(tl, i_lo, -1)[..., 0]
        l2 = np.take_along_axis(tl, i_hi, -1)[..., 0]
        e1x, e1y, e2x, e2y = np.cos(th1), np.sin(th1), np.cos(th2), np.sin(th2)
    nx = l2 * e2y - l1 * e1y
    ny = -(l2 * e2x - l1 * e1x)
    ch = nx * l1 * e1x + ny * l1 * e1y
    w0x, w0y = -tau * wx, -tau * wy
    k1 = e1x * w0y - e1y * w0x
    k2 = w0x * e2y - w0y * e2x
    k3 = nx * w0x + ny * w0y - ch
    pwx = c * (w0x - cx) + s * (w0y - cy)
    pwy = -s * (w0x - cx) + c * (w0y - cy)
    d_w = np.hypot(np.maximum(np.abs(pwx) - hx, 0.0), np.maximum(np.abs(pwy) - hy, 0.0))
    zero_in = force_zero | (d_w <= r) | ((k1 >= 0) & (k2 >= 0) & (k3 >= 0))  # (B, M)

    def e(a: np.ndarray) -> np.ndarray:  # (B, M) -> (B, M, 1) to broadcast against directions
        return a[..., None]

    dx = e(c) * ux + e(s) * uy  # (B, M, d)
    dy = -e(s) * ux + e(c) * uy
    if disk:
        hit_a, a0, a1 = _line_disk(e(pwx), e(pwy), dx, dy, e(r))
    else:
        hit_a, a0, a1 = _line_rrect(e(pwx), e(pwy), dx, dy, e(hx), e(hy), e(r))
    blo = np.full(hit_a.shape, -np.inf)
    bhi = np.full(hit_a.shape, np.inf)
    hit_b = np.ones(hit_a.shape, dtype=bool)
    for al, be in (
        (e(e1x) * uy - e(e1y) * ux, e(k1)),
        (ux * e(e2y) - uy * e(e2x), e(k2)),
        (e(nx) * ux + e(ny) * uy, e(k3)),
    ):
        with np.errstate(divide="ignore", invalid="ignore"):
            root = -be / al
        blo = np.where(al > 0, np.maximum(blo, root), blo)
        bhi = np.where(al < 0, np.minimum(bhi, root), bhi)
        hit_b &= ~((al == 0) & (be < 0))
    hit_b &= blo <= bhi
    a = np.where(hit_a & hit_b, np.minimum(a0, blo), np.where(hit_a, a0, blo))
    b = np.where(hit_a & hit_b, np.maximum(a1, bhi), np.where(hit_a, a1, bhi))
    hit = hit_a | hit_b
    zi = e(zero_in)
    lo_i = np.where(hit & zi, np.clip(b, 0.0, v_max), 0.0)
    hi_i = np.where(hit & ~zi & (b > 0), np.clip(a, 0.0, v_max), v_max)
    return lo_i, hi_i, overlap


def regions_dense_packed(
    packed: np.ndarray,
    config: LabelConfig,
    force_zero: np.ndarray | None = None,
    blocked: np.ndarray | None = None,
) -> np.ndarray:
    """Labels from packed robot-frame rows (B, M, 9), every triple evaluated.

    Args:
        packed: (B, M, 9) rows (columns ``_kernel.P_*``), NaN = absent.
        config: the label configuration.
        force_zero: (B, M) bool rows that take the 0-in-VO rule; None: none.
        blocked: (B,) bool samples already overlapping an obstacle; None: none.

    Returns:
        (B, d, 2) float32, identical in meaning to the kernel's output.
    """
    v_max = config.v_max
    ang = direction_angles(config.directions)
    ux, uy = config.horizon * np.cos(ang), config.horizon * np.sin(ang)  # (d,)
    n = packed.shape[0]
    lo = np.zeros((n, config.directions))  # (B, d)
    hi = np.full((n, config.directions), v_max)
    blocked = np.zeros(n, dtype=bool) if blocked is None else np.array(blocked, dtype=bool)
    force_zero = np.zeros(packed.shape[:2], bool) if force_zero is None else force_zero
    present = ~np.isnan(packed[..., P_X])  # (B, M)
    is_disk = (packed[..., P_HX] == 0) & (packed[..., P_HY] == 0)
    used = present.any(axis=0)  # (M,) columns with at least one present row
    disk_cols = used & (is_disk | ~present).all(axis=0)
    for disk, cols in (
        (True, np.flatnonzero(disk_cols)),
        (False, np.flatnonzero(used & ~disk_cols)),
    ):
        if cols.size == 0:
            continue
        ob = packed[:, cols]
        pres = present[:, cols]
        # Absent rows get a harmless far static disk, masked out of the result below.
        ob = np.where(pres[..., None], ob, np.array([100.0, 0, 1, 0, 0, 0, 1, 0, 0]))
        lo_i, hi_i, overlap = _fold(ob, disk, config, ux, uy, force_zero[:, cols])
        pres3 = pres[..., None]
        lo = np.maximum(lo, np.where(pres3, lo_i, 0.0).max(axis=1))
        hi = np.minimum(hi, np.where(pres3, hi_i, v_max).min(axis=1))
        blocked |= (overlap & pres).any(axis=1)
    empty = (hi <= lo) | blocked[:, None]
    out = np.stack([np.where(empty, 0.0, lo), np.where(empty, 0.0, hi)], axis=-1)
    return out.astype(np.float32)  # (B, d, 2)


def _seg_dist(
    ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray, px: np.ndarray, py: np.ndarray
) -> np.ndarray:
    """Broadcast distance from points P to segments A-B."""
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(ll > 0, ((px - ax) * dx + (py - ay) * dy) / ll, 0.0), 0.0, 1.0)
    return np.hypot(ax + t * dx - px, ay + t * dy - py)


def _polygon_rules(
    robots: np.ndarray, polygons: np.ndarray, velocities: np.ndarray, config: LabelConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Per polygon (B, P): the robot inside it now, and the polygon reaching the standing robot.

    World frame. Reaching: the relative path from the robot's position p to p - tau*w comes
    within the robot radius of an edge (or crosses one).
    """
    k = polygons.shape[2]
    idx = np.arange(k)
    count = (~np.isnan(polygons[..., 0])).sum(-1)  # (B, P)
    nxt = np.where(idx + 1 < count[..., None], idx + 1, 0)
    a = polygons
    b = np.take_along_axis(polygons, nxt[..., None].repeat(2, -1), axis=-2)  # (B, P, K, 2)
    edge = idx < count[..., None]  # (B, P, K)
    px = robots[:, 0, None, None]
    py = robots[:, 1, None, None]
    side = (b[..., 0] - a[..., 0]) * (py - a[..., 1]) - (b[..., 1] - a[..., 1]) * (px - a[..., 0])
    inside = (count > 0) & np.where(edge, side >= 0.0, True).all(-1)
    qx = px - config.horizon * velocities[..., 0, None]  # (B, P, 1) end of the relative path
    qy = py - config.horizon * velocities[..., 1, None]
    # Proper crossing of p-q with a-b, else the closest of the four end-point distances.
    c1 = (qx - px) * (a[..., 1] - py) - (qy - py) * (a[..., 0] - px)
    c2 = (qx - px) * (b[..., 1] - py) - (qy - py) * (b[..., 0] - px)
    c4 = (b[..., 0] - a[..., 0]) * (qy - a[..., 1]) - (b[..., 1] - a[..., 1]) * (qx - a[..., 0])
    cross = (c1 * c2 < 0) & (side * c4 < 0)
    dist = np.minimum.reduce([
        _seg_dist(a[..., 0], a[..., 1], b[..., 0], b[..., 1], px, py),
        _seg_dist(a[..., 0], a[..., 1], b[..., 0], b[..., 1], qx, qy),
        _seg_dist(px, py, qx, qy, a[..., 0], a[..., 1]),
        _seg_dist(px, py, qx, qy, b[..., 0], b[..., 1]),
    ])  # fmt: skip
    reach = ((cross | (dist <= config.robot_radius)) & edge).any(-1)  # (B, P)
    return inside, reach


def safe_velocity_regions_dense(
    robots: ArrayLike,
    circles: ArrayLike | None = None,
    boxes: ArrayLike | None = None,
    segments: ArrayLike | None = None,
    config: LabelConfig | None = None,
    chunk: int = 64,
    *,
    polygons: ArrayLike | None = None,
    polygon_velocities: ArrayLike | None = None,
) -> np.ndarray:
    """Same contract as :func:`vopdata.labels.safe_velocity_regions`, dense numpy maths.

    ``chunk`` samples are evaluated at a time (all their obstacles x all directions). A
    polygon is its edge capsules (see :func:`vopdata.labels.region.polygon_rows`) under the
    polygon's own Algorithm 1 rule, with its inside checked separately.
    """
    config = LabelConfig() if config is None else config
    packed = pack_scene(robots, circles, boxes, segments, config)
    n = packed.shape[0]
    polys, vel = _check_polygons(polygons, polygon_velocities, n)
    r = _check_robots(robots)
    edges = _to_robot_frame(r, polygon_rows(polys, vel), config.robot_radius)  # (B, P*K, 9)
    inside, reach = _polygon_rules(r, polys, vel, config)
    packed = np.concatenate([packed, edges], axis=1)
    force = np.zeros(packed.shape[:2], dtype=bool)
    force[:, packed.shape[1] - edges.shape[1] :] = np.repeat(reach, polys.shape[2], axis=1)
    blocked = np.asarray(inside.any(axis=1))  # (B,)
    out = np.empty((n, config.directions, 2), dtype=np.float32)  # (B, d, 2)
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        out[sl] = regions_dense_packed(packed[sl], config, force[sl], blocked[sl])
    return out
