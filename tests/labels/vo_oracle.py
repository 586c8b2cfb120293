"""Brute-force oracle for safe velocity labels, independent of vopdata.labels' geometry.

It never forms a Minkowski sum or a velocity obstacle. For each direction it tries every
speed on a grid (``step`` m/s apart) and decides collision with each obstacle by the closest
approach, over t in [0, tau], between the robot centre and the obstacle's TRUE shape (disk,
rectangle, segment or convex polygon), all in the world frame; contact means closest distance <= r_A. The
distance to a convex shape along a straight relative path is convex in t, so a golden-section
search finds its minimum. Algorithm 1's rules are then applied to each obstacle's colliding
speeds, and boundaries are placed half-way between grid speeds (error <= step/2).
"""

from __future__ import annotations

import numpy as np

_GOLD = (np.sqrt(5.0) - 1.0) / 2.0


def _dist_disk(px, py, r):
    return np.hypot(px, py) - r


def _dist_rect(px, py, hx, hy):
    return np.hypot(np.maximum(np.abs(px) - hx, 0.0), np.maximum(np.abs(py) - hy, 0.0))


def _dist_segment(px, py, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    ll = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / ll, 0.0, 1.0) if ll > 0 else 0.0
    return np.hypot(px - ax - t * dx, py - ay - t * dy)


def _dist_polygon(px, py, verts):
    """Distance to a convex ccw polygon (k, 2): 0 inside, else to the nearest edge."""
    d = np.full(np.shape(px), np.inf)
    inside = np.ones(np.shape(px), dtype=bool)
    for i in range(len(verts)):
        (ax, ay), (bx, by) = verts[i], verts[(i + 1) % len(verts)]
        d = np.minimum(d, _dist_segment(px, py, ax, ay, bx, by))
        inside &= (bx - ax) * (py - ay) - (by - ay) * (px - ax) >= 0.0
    return np.where(inside, 0.0, d)


def _min_over_t(dist_at, tau, iters=32):
    """min over t in [0, tau] of a convex function, vectorised over its array argument."""
    lo = np.zeros_like(dist_at(0.0))
    hi = np.full_like(lo, tau)
    for _ in range(iters):
        m1 = hi - _GOLD * (hi - lo)
        m2 = lo + _GOLD * (hi - lo)
        left = dist_at(m1) < dist_at(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    t = 0.5 * (lo + hi)
    return np.minimum(np.minimum(dist_at(t), dist_at(0.0)), dist_at(tau))


def _collides(robot_xy, vel, obstacle, tau, r_a):
    """(K,) contact within tau for robot velocities vel (K, 2), world frame."""
    kind = obstacle[0]
    if kind == "circle":
        _, x, y, rad, vx, vy = obstacle
        rel = robot_xy - np.array([x, y])
        rv = vel - np.array([vx, vy])

        def f(t):
            return _dist_disk(rel[0] + t * rv[:, 0], rel[1] + t * rv[:, 1], rad)

    elif kind == "box":
        _, x, y, yaw, sx, sy, vx, vy = obstacle
        c, s = np.cos(yaw), np.sin(yaw)
        rel = robot_xy - np.array([x, y])
        rv = vel - np.array([vx, vy])
        # Into the box's own frame, where the rectangle is axis-aligned.
        bx0, by0 = c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]
        bvx, bvy = c * rv[:, 0] + s * rv[:, 1], -s * rv[:, 0] + c * rv[:, 1]

        def f(t):
            return _dist_rect(bx0 + t * bvx, by0 + t * bvy, 0.5 * sx, 0.5 * sy)

    elif kind == "polygon":
        _, verts, vx, vy = obstacle
        rel = robot_xy
        rv = vel - np.array([vx, vy])  # the polygon stands still in its own moving frame

        def f(t):
            return _dist_polygon(rel[0] + t * rv[:, 0], rel[1] + t * rv[:, 1], verts)

    else:
        _, x0, y0, x1, y1 = obstacle

        def f(t):
            return _dist_segment(
                robot_xy[0] + t * vel[:, 0], robot_xy[1] + t * vel[:, 1], x0, y0, x1, y1
            )

    return _min_over_t(f, tau) <= r_a


def oracle_region(robot, obstacles, directions, v_max, tau, r_a, which=None, step=0.002):
    """Brute-force label of one scene on the directions ``which`` (default: all).

    Args:
        robot: world pose (x, y, yaw).
        obstacles: list of ("circle", x, y, r, vx, vy), ("box", x, y, yaw, sx, sy, vx, vy)
            ("segment", x0, y0, x1, y1) or ("polygon", vertices (k, 2), vx, vy) tuples,
            world frame.
        directions, v_max, tau, r_a: the label configuration.
        which: direction indices to compute.
        step: speed grid spacing, m/s.

    Returns:
        (len(which), 2) float64 (lo, hi), empty intervals as (0, 0).
    """
    which = np.arange(directions) if which is None else np.asarray(which)
    speeds = np.arange(0.0, v_max + 0.5 * step, step)  # (K,)
    robot_xy = np.array(robot[:2], dtype=float)
    ang = robot[2] - np.pi + which * 2.0 * np.pi / directions  # (J,) world-frame angles
    unit = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (J, 2)
    vel = (unit[:, None, :] * speeds[None, :, None]).reshape(-1, 2)  # (J*K, 2)
    lo = np.zeros(len(which))
    hi = np.full(len(which), float(v_max))
    for ob in obstacles:
        hits = _collides(robot_xy, vel, ob, tau, r_a).reshape(len(which), -1)  # (J, K)
        for row in range(len(which)):
            h = hits[row]
            if not h.any():
                continue
            if h[0]:
                free = np.flatnonzero(~h)
                lo[row] = np.inf if free.size == 0 else max(lo[row], speeds[free[0]] - 0.5 * step)
            else:
                hi[row] = min(hi[row], speeds[np.flatnonzero(h)[0]] - 0.5 * step)
    empty = ~(hi > lo)
    return np.stack([np.where(empty, 0.0, lo), np.where(empty, 0.0, hi)], axis=-1)


def scene_to_oracle(robot, circles, boxes, segments):
    """Array scene (one sample, NaN rows absent) -> oracle obstacle tuples."""
    obs = []
    for row in circles:
        if not np.isnan(row).all():
            obs.append(("circle", *row))
    for row in boxes:
        if not np.isnan(row).all():
            obs.append(("box", *row))
    for row in segments:
        if not np.isnan(row).all():
            obs.append(("segment", *row))
    return obs
