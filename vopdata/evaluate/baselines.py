"""Non-learned baselines that turn LiDAR scans into safe-velocity labels.

* **static** (baseline 3, the static-world label): every LiDAR return is a static point
  obstacle. Along direction ``u`` the robot disk (radius r_A) first touches a point ``p`` after
  travelling ``s(p, u) = p.u - sqrt(r_A^2 - (p x u)^2)`` (for ``p.u > 0`` and
  ``|p x u| < r_A``), so the safe interval is ``[0, min(v_max, h(u) / tau)]`` with
  ``h(u) = min_p s(p, u)``; a return closer than r_A empties every direction. This is exact for
  point obstacles (the labeller's VO of a radius-0 static circle) and ignores all motion.
* **cluster** (baseline 2, detect-track-VO as in DRL-VO/NavRL): segment the current scan into
  clusters at range jumps between adjacent beams, fit a circle to each small cluster and a
  polyline of static walls to each large one, associate the circles with those of the
  previous frames of the history (greedy nearest neighbour in the world frame, using the
  robot's odometry, within a speed gate), estimate each circle's velocity by a least-squares
  fit over the matched frames, and compute the exact labels of that estimated scene with
  :func:`vopdata.labels.safe_velocity_regions`. It uses only LiDAR and odometry, never the
  ground-truth obstacle states.

Baseline 1, the single-frame model, is a training config (``history: 1``), not code.

Frames: scans are robot-frame (beam ``j`` at ``-pi + j * 2*pi/N``); clusters are moved into the
world frame with the robot pose of their own frame, ``p_w = R(yaw) p_r + (x, y)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vopdata.detect import ClusterTrackConfig, cluster_frames, cluster_scan
from vopdata.errors import ConfigError
from vopdata.records import LabelMeta, SampleArrays, ScanGeometry
from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW, beam_angles

__all__ = [
    "ClusterTrackConfig",
    "static_world_regions",
    "static_world_labels",
    "cluster_scan",
    "estimate_scene",
    "cluster_track_labels",
]


# --------------------------------------------------------------------------- baseline 3


@numba.njit(cache=True)
def _static_kernel(
    scans, cos_b, sin_b, range_min, range_max, d, v_max, tau, r, out
):  # pragma: no cover - compiled
    n, nb = scans.shape
    inc = 2.0 * math.pi / d
    reach = v_max * tau  # a point farther than reach + r cannot limit any speed <= v_max
    h = np.empty(d)
    for b in range(n):
        for k in range(d):
            h[k] = reach
        overlap = False
        for j in range(nb):
            rho = scans[b, j]
            if not (rho > range_min and rho < range_max):  # NaN, inf, no return
                continue
            if rho <= r:
                overlap = True
                break
            if rho - r >= reach:
                continue
            px = rho * cos_b[j]
            py = rho * sin_b[j]
            theta = math.atan2(py, px)
            alpha = math.asin(r / rho)  # directions within alpha of the point can touch it
            k_lo = int(math.ceil((theta - alpha + math.pi) / inc))
            k_hi = int(math.floor((theta + alpha + math.pi) / inc))
            for kk in range(k_lo, k_hi + 1):
                k = kk % d
                phi = -math.pi + k * inc
                cu = math.cos(phi)
                su = math.sin(phi)
                along = px * cu + py * su
                across = px * su - py * cu
                c2 = r * r - across * across
                if along <= 0.0 or c2 <= 0.0:
                    continue
                s = along - math.sqrt(c2)
                if s < h[k]:
                    h[k] = s
        for k in range(d):
            v = h[k] / tau
            if overlap or v <= 0.0:
                out[b, k, 0] = 0.0
                out[b, k, 1] = 0.0
            else:
                out[b, k, 0] = 0.0
                out[b, k, 1] = min(v, v_max)


def static_world_regions(
    scans: np.ndarray, config, geometry: ScanGeometry | None = None
) -> np.ndarray:
    """Static-world labels of robot-frame scans: every return a static point obstacle.

    Args:
        scans: (B, N) ranges in metres; inf/NaN/<= range_min/>= range_max mean no return.
        config: a :class:`vopdata.labels.LabelConfig` (or :class:`LabelMeta`).
        geometry: the scan layout (default ``ScanGeometry(beams=N)``).

    Returns:
        (B, d, 2) float32; ``v_lo`` is always 0.
    """
    scans = np.ascontiguousarray(scans, dtype=np.float64)
    if scans.ndim != 2:
        raise ConfigError(f"scans must have shape (B, N), got {scans.shape}")
    geometry = geometry or ScanGeometry(beams=scans.shape[1])
    ang = beam_angles(scans.shape[1])  # (N,) robot frame; every ScanGeometry starts at -pi
    out = np.empty((scans.shape[0], config.directions, 2), dtype=np.float32)  # (B, d, 2)
    _static_kernel(
        scans,
        np.cos(ang),
        np.sin(ang),
        0.0,  # any positive return counts: a return below range_min is still something there
        float(geometry.range_max),
        int(config.directions),
        float(config.v_max),
        float(config.horizon),
        float(config.robot_radius),
        out,
    )
    return out


def static_world_labels(arr: SampleArrays, rows: np.ndarray, meta: LabelMeta) -> np.ndarray:
    """Baseline 3 on samples ``rows`` of ``arr`` (their current scan only); (n, d, 2)."""
    return static_world_regions(arr.scans[np.asarray(rows)], meta, arr.geometry)


# --------------------------------------------------------------------------- baseline 2


@numba.njit(cache=True)
def _ls_slope(ts, xs, m):  # pragma: no cover - compiled
    tm = 0.0
    xm = 0.0
    for i in range(m):
        tm += ts[i]
        xm += xs[i]
    tm /= m
    xm /= m
    num = 0.0
    den = 0.0
    for i in range(m):
        num += (ts[i] - tm) * (xs[i] - xm)
        den += (ts[i] - tm) * (ts[i] - tm)
    return num / den if den > 0.0 else 0.0


@numba.njit(cache=True)
def _track_kernel(
    hist, circ, ncirc, t_s, gate_abs, max_speed, static_speed, vel
):  # pragma: no cover - compiled
    """Velocity of every current-frame circle of every sample, by greedy association backwards.

    hist (n, T) indexes rows of circ (U, K, 3) / ncirc (U,) / t_s (U,) seconds; vel (n, K, 2).
    """
    n, t_len = hist.shape
    ts = np.empty(t_len)
    xs = np.empty(t_len)
    ys = np.empty(t_len)
    for i in range(n):
        cur = hist[i, t_len - 1]
        for k in range(ncirc[cur]):
            ts[0] = t_s[cur]
            xs[0] = circ[cur, k, 0]
            ys[0] = circ[cur, k, 1]
            m = 1
            vx = 0.0
            vy = 0.0
            prev = cur
            for t in range(t_len - 2, -1, -1):
                row = hist[i, t]
                if row == prev:  # the history repeats the episode's first frame
                    break
                dt = t_s[prev] - t_s[row]
                if dt <= 0.0:
                    break
                qx = xs[m - 1] - vx * dt  # where the track should have been at that frame
                qy = ys[m - 1] - vy * dt
                best = -1
                best_d = gate_abs + max_speed * dt
                for q in range(ncirc[row]):
                    dd = math.hypot(circ[row, q, 0] - qx, circ[row, q, 1] - qy)
                    if dd < best_d:
                        best_d = dd
                        best = q
                if best < 0:
                    break
                ts[m] = t_s[row]
                xs[m] = circ[row, best, 0]
                ys[m] = circ[row, best, 1]
                m += 1
                vx = _ls_slope(ts, xs, m)
                vy = _ls_slope(ts, ys, m)
                prev = row
            sp = math.hypot(vx, vy)
            if sp < static_speed:
                vx = 0.0
                vy = 0.0
            elif sp > max_speed:
                vx *= max_speed / sp
                vy *= max_speed / sp
            vel[i, k, 0] = vx
            vel[i, k, 1] = vy


def estimate_scene(
    arr: SampleArrays, rows: np.ndarray, params: ClusterTrackConfig | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detect and track obstacles from LiDAR and odometry: the scene baseline 2 labels.

    Args:
        arr: the samples (scans, robot poses, times and history rows are used; never the
            ground-truth obstacles).
        rows: (n,) sample rows.
        params: the :class:`ClusterTrackConfig`.

    Returns:
        robots (n, 3) world pose x, y, yaw of each sample's current frame; circles (n, K, 5)
        world x, y, radius, vx, vy; walls (n, S, 4) world x0, y0, x1, y1 (static). Absent
        entries are all-NaN rows.
    """
    params = params or ClusterTrackConfig()
    rows = np.asarray(rows, dtype=np.int64)
    k_max = params.max_circles
    hist = arr.history[rows]  # (n, T) rows, oldest first
    uniq, inv = np.unique(hist, return_inverse=True)
    hist_c = inv.reshape(hist.shape).astype(np.int64)  # (n, T) into uniq
    u = uniq.size
    poses = arr.robot[uniq][:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]
    circ, nc, segs, ns = cluster_frames(arr.scans[uniq], poses, arr.geometry.range_max, params)
    times = arr.time_ns[uniq].astype(np.int64)
    t_s = (times - (times.min() if u else 0)).astype(np.float64) * 1e-9  # (U,) seconds
    vel = np.zeros((rows.size, k_max, 2))
    _track_kernel(
        hist_c, circ, nc, t_s, params.gate_abs, params.max_speed, params.static_speed, vel
    )
    cur = hist_c[:, -1]  # (n,) each sample's current frame
    circles = np.concatenate([circ[cur], vel], axis=-1)  # (n, K, 5) x, y, r, vx, vy
    circles[np.isnan(circles[..., 0])] = np.nan
    return poses[cur], circles, segs[cur]


def cluster_track_labels(
    arr: SampleArrays,
    rows: np.ndarray,
    meta: LabelMeta,
    params: ClusterTrackConfig | None = None,
    chunk: int = 4096,
) -> np.ndarray:
    """Baseline 2 on samples ``rows`` of ``arr``: detect, track over the history, label.

    Args:
        arr: the samples (see :func:`estimate_scene`).
        rows: (n,) sample rows.
        meta: the label configuration to compute labels with.
        params: the :class:`ClusterTrackConfig`.
        chunk: samples per batch (bounds memory).

    Returns:
        (n, d, 2) float32 exact labels of the estimated scene.
    """
    from vopdata.labels import LabelConfig, safe_velocity_regions

    config = LabelConfig.from_meta(meta)
    rows = np.asarray(rows, dtype=np.int64)
    out = np.empty((rows.size, meta.directions, 2), dtype=np.float32)  # (n, d, 2)
    for s in range(0, rows.size, chunk):
        robots, circles, walls = estimate_scene(arr, rows[s : s + chunk], params)
        out[s : s + len(robots)] = safe_velocity_regions(
            robots, circles=circles, segments=walls, config=config
        )
    return out
