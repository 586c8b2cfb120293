"""Detection in one LiDAR scan: clusters at range jumps, a circle fitted to each small cluster
and a polyline of wall pieces to each large one.

The detection step of baseline 2 (``cluster-track-VO``, :mod:`vopdata.evaluate.baselines`) and of
hindsight labels (:mod:`vopdata.labels.hindsight`); both stages use it, so it sits under
neither. Frames: scans are robot-frame (beam ``j`` at ``-pi + j * 2*pi/N``); ``_cluster_rows``
moves a frame's clusters into the world frame with that frame's pose,
``p_w = R(yaw) p_r + (x, y)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from vopdata.errors import ConfigError
from vopdata.records import ScanGeometry
from vopdata.schema import beam_angles

__all__ = ["ClusterTrackConfig", "cluster_frames", "cluster_scan"]


@dataclass(frozen=True)
class ClusterTrackConfig:
    """Parameters of the detect-track-VO baseline.

    Attributes:
        jump_abs, jump_rel: adjacent returns farther apart than ``jump_abs + jump_rel * r``
            (m, r the nearer range) start a new cluster.
        min_points: clusters with fewer returns are dropped (noise).
        max_radius: clusters whose half chord exceeds this (m) are walls, not circles.
        min_radius: radius floor of a fitted circle (m).
        wall_points: returns per straight piece of a wall polyline.
        gate_abs: association gate (m) on top of ``max_speed * dt``.
        max_speed: speeds above this (m/s) are clipped; also the gate's speed.
        static_speed: estimated speeds below this (m/s) are set to 0 (noise).
        max_circles, max_walls: per-scan capacities (extra clusters are dropped).
    """

    jump_abs: float = 0.2
    jump_rel: float = 0.05
    min_points: int = 2
    max_radius: float = 0.8
    min_radius: float = 0.1
    wall_points: int = 6
    gate_abs: float = 0.25
    max_speed: float = 2.5
    static_speed: float = 0.1
    max_circles: int = 48
    max_walls: int = 128

    def __post_init__(self) -> None:
        for name in ("jump_abs", "max_radius", "min_radius", "gate_abs", "max_speed"):
            if not getattr(self, name) > 0:
                raise ConfigError(
                    f"ClusterTrackConfig.{name} must be > 0, got {getattr(self, name)}"
                )
        for name in ("jump_rel", "static_speed"):
            if not getattr(self, name) >= 0:
                raise ConfigError(
                    f"ClusterTrackConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        for name in ("min_points", "wall_points", "max_circles", "max_walls"):
            if getattr(self, name) < 1:
                raise ConfigError(
                    f"ClusterTrackConfig.{name} must be >= 1, got {getattr(self, name)}"
                )


@numba.njit(cache=True)
def _fit_circle(px, py, a, b, r_near, max_radius):  # pragma: no cover - compiled
    """Algebraic least-squares circle (Kasa) through returns a..b; (ok, cx, cy, radius).

    Solves x^2 + y^2 + D x + E y + F = 0 in the least-squares sense, centred on the returns'
    mean for conditioning. Refused (ok False) with < 4 returns, a near-singular system
    (collinear returns), a radius above ``max_radius`` or a centre on the sensor's side.
    """
    m = b - a + 1
    if m < 4:
        return False, 0.0, 0.0, 0.0
    mx = 0.0
    my = 0.0
    for i in range(a, b + 1):
        mx += px[i]
        my += py[i]
    mx /= m
    my /= m
    suu = suv = svv = suuu = svvv = suvv = svuu = 0.0
    for i in range(a, b + 1):
        u = px[i] - mx
        v = py[i] - my
        suu += u * u
        suv += u * v
        svv += v * v
        suuu += u * u * u
        svvv += v * v * v
        suvv += u * v * v
        svuu += v * u * u
    det = suu * svv - suv * suv
    if det <= 1e-12 * (suu + svv) * (suu + svv):
        return False, 0.0, 0.0, 0.0
    r1 = 0.5 * (suuu + suvv)
    r2 = 0.5 * (svvv + svuu)
    uc = (r1 * svv - r2 * suv) / det
    vc = (r2 * suu - r1 * suv) / det
    cr = math.sqrt(uc * uc + vc * vc + (suu + svv) / m)
    cx = uc + mx
    cy = vc + my
    if cr > max_radius or math.hypot(cx, cy) <= r_near:
        return False, 0.0, 0.0, 0.0
    return True, cx, cy, cr


@numba.njit(cache=True)
def _emit_cluster(
    px, py, rr, start, length, max_radius, min_radius, wall_points, circ, nc, segs, ns
):  # pragma: no cover - compiled
    """Turn returns px[start:start+length] into a circle or wall pieces; returns (nc, ns)."""
    a = start
    b = start + length - 1
    chord = math.hypot(px[b] - px[a], py[b] - py[a])
    radius = max(min_radius, 0.5 * chord)
    if radius <= max_radius:
        if nc < circ.shape[0]:
            k = a
            for i in range(a, b + 1):
                if rr[i] < rr[k]:
                    k = i
            ok, cx, cy, cr = _fit_circle(px, py, a, b, rr[k], max_radius)
            if ok and cr >= 0.5 * min_radius:
                circ[nc, 0] = cx
                circ[nc, 1] = cy
                circ[nc, 2] = cr
            else:
                # Too few or collinear returns (a box face): the nearest return lies on the
                # line to a circle's centre, so push it back by the half-chord radius.
                circ[nc, 0] = px[k] * (rr[k] + radius) / rr[k]
                circ[nc, 1] = py[k] * (rr[k] + radius) / rr[k]
                circ[nc, 2] = radius
            nc += 1
        return nc, ns
    i = a
    while i < b and ns < segs.shape[0]:
        j = min(i + wall_points, b)
        segs[ns, 0] = px[i]
        segs[ns, 1] = py[i]
        segs[ns, 2] = px[j]
        segs[ns, 3] = py[j]
        ns += 1
        i = j
    return nc, ns


@numba.njit(cache=True)
def _cluster_kernel(ranges, cos_b, sin_b, range_max, jump_abs, jump_rel, min_points, max_radius,
                    min_radius, wall_points, circ, segs):  # pragma: no cover - compiled  # fmt: skip
    """Cluster one scan; fills circ (K, 3) and segs (S, 4) in the robot frame; returns counts."""
    nb = ranges.shape[0]
    valid = np.empty(nb, np.bool_)
    for j in range(nb):
        valid[j] = ranges[j] > 0.0 and ranges[j] < range_max
    brk = np.empty(nb, np.bool_)  # brk[j]: the cluster ends between beam j and beam j+1
    any_brk = False
    for j in range(nb):
        j1 = (j + 1) % nb
        if not (valid[j] and valid[j1]):
            brk[j] = True
        else:
            gap = math.hypot(
                ranges[j] * cos_b[j] - ranges[j1] * cos_b[j1],
                ranges[j] * sin_b[j] - ranges[j1] * sin_b[j1],
            )
            brk[j] = gap > jump_abs + jump_rel * min(ranges[j], ranges[j1])
        any_brk = any_brk or brk[j]
    first = 0
    if any_brk:
        for j in range(nb):
            if brk[j]:
                first = (j + 1) % nb
                break
    # Walk the ring once from just after a break, so no cluster straddles the start.
    px = np.empty(nb)
    py = np.empty(nb)
    rr = np.empty(nb)
    nc = 0
    ns = 0
    m = 0  # returns in the walk so far
    start = 0  # walk position where the open cluster began
    for i in range(nb):
        j = (first + i) % nb
        if valid[j]:
            px[m] = ranges[j] * cos_b[j]
            py[m] = ranges[j] * sin_b[j]
            rr[m] = ranges[j]
            m += 1
        if brk[j] or i == nb - 1:
            length = m - start
            if length >= min_points:
                nc, ns = _emit_cluster(px, py, rr, start, length, max_radius, min_radius,
                                       wall_points, circ, nc, segs, ns)  # fmt: skip
            start = m
    return nc, ns


@numba.njit(cache=True)
def _cluster_rows(scans, cos_b, sin_b, poses, range_max, jump_abs, jump_rel, min_points, max_radius,
                  min_radius, wall_points, circ, ncirc, segs, nsegs):  # pragma: no cover - compiled  # fmt: skip
    """Cluster every row of scans (U, N); outputs world-frame circles and walls per row."""
    k_max = circ.shape[1]
    s_max = segs.shape[1]
    c_tmp = np.empty((k_max, 3))
    s_tmp = np.empty((s_max, 4))
    for u in range(scans.shape[0]):
        nc, ns = _cluster_kernel(scans[u], cos_b, sin_b, range_max, jump_abs, jump_rel,
                                 min_points, max_radius, min_radius, wall_points, c_tmp, s_tmp)  # fmt: skip
        x, y, yaw = poses[u, 0], poses[u, 1], poses[u, 2]
        c, s = math.cos(yaw), math.sin(yaw)
        for q in range(nc):
            circ[u, q, 0] = x + c * c_tmp[q, 0] - s * c_tmp[q, 1]
            circ[u, q, 1] = y + s * c_tmp[q, 0] + c * c_tmp[q, 1]
            circ[u, q, 2] = c_tmp[q, 2]
        for q in range(ns):
            segs[u, q, 0] = x + c * s_tmp[q, 0] - s * s_tmp[q, 1]
            segs[u, q, 1] = y + s * s_tmp[q, 0] + c * s_tmp[q, 1]
            segs[u, q, 2] = x + c * s_tmp[q, 2] - s * s_tmp[q, 3]
            segs[u, q, 3] = y + s * s_tmp[q, 2] + c * s_tmp[q, 3]
        ncirc[u] = nc
        nsegs[u] = ns


def _beam_trig(beams: int):
    ang = beam_angles(beams)  # (N,) robot frame
    return np.cos(ang), np.sin(ang)


def cluster_scan(
    ranges: np.ndarray,
    geometry: ScanGeometry | None = None,
    params: ClusterTrackConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Cluster one robot-frame scan into circles and wall pieces (the detection step).

    Args:
        ranges: (N,) ranges in metres; inf/NaN/>= range_max mean no return.
        geometry: scan layout (default ``ScanGeometry(beams=N)``).
        params: the :class:`ClusterTrackConfig`.

    Returns:
        circles (nc, 3) robot-frame x, y, radius and walls (ns, 4) robot-frame x0, y0, x1, y1.
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    geometry = geometry or ScanGeometry(beams=ranges.shape[0])
    # The pose (0, 0, 0) keeps the detections in the robot frame.
    circ, nc, segs, ns = cluster_frames(ranges[None], np.zeros((1, 3)), geometry.range_max, params)
    return circ[0, : nc[0]].copy(), segs[0, : ns[0]].copy()


def cluster_frames(
    scans: np.ndarray,
    poses: np.ndarray,
    range_max: float,
    params: ClusterTrackConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cluster many scans in one compiled call, each seen from its own pose.

    Args:
        scans: (U, N) ranges in metres, robot frame (beam layout :func:`~vopdata.schema.beam_angles`).
        poses: (U, 3) each scan's world-frame robot pose x, y (m), yaw (rad).
        range_max: metres; returns at or beyond it are no returns.
        params: the :class:`ClusterTrackConfig`.

    Returns:
        ``(circles, n_circles, walls, n_walls)``: circles (U, K, 3) world x, y, radius and walls
        (U, S, 4) world x0, y0, x1, y1, NaN-padded, with their counts (U,) per scan.
    """
    params = params or ClusterTrackConfig()
    scans = np.ascontiguousarray(scans, np.float64)
    u = scans.shape[0]
    cos_b, sin_b = _beam_trig(scans.shape[1])
    circ = np.full((u, params.max_circles, 3), np.nan)
    segs = np.full((u, params.max_walls, 4), np.nan)
    nc, ns = np.zeros(u, np.int64), np.zeros(u, np.int64)
    _cluster_rows(scans, cos_b, sin_b, np.ascontiguousarray(poses, np.float64), float(range_max),
                  params.jump_abs, params.jump_rel, params.min_points, params.max_radius,
                  params.min_radius, params.wall_points, circ, nc, segs, ns)  # fmt: skip
    return circ, nc, segs, ns
