"""Hindsight obstacles: the scene estimated offline from scans and robot poses alone.

A causal tracker (baseline 2, :mod:`vopdata.evaluate.baselines`) knows at each instant only the
frames before it. Offline the whole episode is there, so each moving obstacle is tracked forward
*and backward*:

1. **Detect**: every scan is cut into clusters at range jumps and a circle is fitted to each
   small cluster (baseline 2's detection step, :func:`~vopdata.detect.cluster_scan`,
   compiled and batched, with finer jumps), moved into the world frame by the robot pose of its
   frame. Optionally (``static_s`` > 0) the returns in world cells hit for ``static_s`` seconds
   over the episode are cut out first, so moving clusters never touch static structure.
2. **Associate** over the episode, frame by frame: each live track's constant-velocity
   prediction takes its nearest detection within ``gate_m`` (greedy, nearest pairs first); an
   unmatched detection starts a track; a track unmatched for ``max_miss_s`` ends.
3. **Smooth**: each track of at least ``min_frames`` detections is filtered by a
   constant-velocity Kalman filter (white acceleration ``accel_sigma``, detection noise
   ``meas_sigma``) over every frame of its span (frames without a detection are predicted) and
   smoothed backward by Rauch-Tung-Striebel: position and velocity at every frame of its span,
   the radius the median fitted radius.
4. **Static structure**: a track whose median smoothed speed is below ``moving_speed``, or that
   ends less than ``min_travel`` from where it began, is not an obstacle of its own; the static world is the scan's returns, kept as static points (CIRCLE of
   diameter 0, as ``vopdata collect bag`` does) wherever they lie farther than ``radius +
   static_margin`` from every moving track of that frame.

The rows (:data:`vopdata.schema.OBSTACLE_FIELDS`, world frame) then go through the exact labeller
(:func:`vopdata.labels.labels_from_records`). What it misses: obstacles never seen (the label
calls their space free), a person standing still (static points: right geometry, no motion),
two people walking close together (one cluster), and structure seen only in other frames.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from vopdata.errors import ConfigError
from vopdata.schema import (
    OBS_DYNAMIC,
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_SIZE_X,
    OBS_SIZE_Y,
    OBS_VISIBLE,
    OBS_VX,
    OBS_VY,
    OBS_X,
    OBS_Y,
    OBSTACLE_FIELDS,
    ObstacleKind,
)

if TYPE_CHECKING:
    from vopdata.detect import ClusterTrackConfig
    from vopdata.labels.config import LabelConfig
    from vopdata.records import LabelMeta

__all__ = [
    "HindsightConfig", "HindsightTrack", "estimated_rows", "hindsight_meta",
    "hindsight_obstacles", "provenance", "shard_obstacles", "track_detections",
]  # fmt: skip

STATIC_ID_BASE = 100_000  # static point ids: base + beam index, as the bag collector's
CIRCLE = int(ObstacleKind.CIRCLE)  # a compile-time constant for the kernels
SUFFIX = "_hindsight"  # a hindsight label set's id: the label config's id and this


def _cluster_config() -> ClusterTrackConfig:
    from vopdata.detect import ClusterTrackConfig

    # Finer range jumps than baseline 2's (0.2 m + 5 %): people walking close to one another
    # or to a post stay clusters of their own (tuned on held-out dev sets, docs/labels.md).
    return ClusterTrackConfig(jump_abs=0.1, jump_rel=0.03)


@dataclass(frozen=True)
class HindsightConfig:
    """Parameters of the hindsight tracker (recorded with what it produces).

    Attributes:
        gate_m: association gate around a track's predicted position, m, plus
            ``gate_speed`` times the frame period.
        gate_speed: m/s, see ``gate_m``. The default gate is all of this kind, so it fits the
            frame rate: 0.1 m at the sim's 50 Hz, 0.5 m at a 10 Hz LiDAR.
        max_miss_s: a track unmatched this long ends, s.
        min_frames: tracks with fewer detections are clutter (their returns stay static points).
        moving_speed: median smoothed speed above which a track is a moving obstacle, m/s.
        accel_sigma: white-acceleration noise of the constant-velocity model, m/s^2.
        meas_sigma: detection noise of a fitted circle's centre, m.
        static_margin: returns this close to a moving track's circle are that obstacle, m.
        static_s: a world cell (``static_cell`` m square) whose returns add up to this long
            over the episode (s) is static structure: its returns are cut from the scans
            before detection, so a person passing a wall is a cluster of their own. 0: off.
        static_cell: side of those cells, m (a return is static when its cell or one of the
            8 around it is).
        min_travel: a moving obstacle's smoothed track also ends at least this far from where
            it began, m (a piece of wall or a fidgeting leg wanders, but goes nowhere).
        cluster: baseline 2's :class:`~vopdata.detect.ClusterTrackConfig` (the
            detection step's jumps, cluster sizes and radius bounds).
    """

    gate_m: float = 0.0
    gate_speed: float = 5.0
    max_miss_s: float = 0.5
    min_frames: int = 5
    moving_speed: float = 0.2
    accel_sigma: float = 1.0
    meas_sigma: float = 0.05
    static_margin: float = 0.1
    static_s: float = 0.0
    static_cell: float = 0.05
    min_travel: float = 0.5
    cluster: ClusterTrackConfig = field(default_factory=_cluster_config)

    def __post_init__(self) -> None:
        for name in ("max_miss_s", "accel_sigma", "meas_sigma", "static_cell"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"HindsightConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("moving_speed", "static_margin", "static_s", "min_travel", "gate_m",
                     "gate_speed"):  # fmt: skip
            if not getattr(self, name) >= 0:
                raise ConfigError(f"HindsightConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not self.gate_m + self.gate_speed > 0:
            raise ConfigError("HindsightConfig.gate_m + gate_speed must be > 0, got 0")
        if self.min_frames < 2:
            raise ConfigError(f"HindsightConfig.min_frames must be >= 2, got {self.min_frames}")


@dataclass(frozen=True)
class HindsightTrack:
    """One smoothed track: every frame of its span (world frame, m and m/s)."""

    frames: np.ndarray  # (L,) int64 frame indices, consecutive
    xy: np.ndarray  # (L, 2)
    v: np.ndarray  # (L, 2)
    radius: float
    detections: int
    speed: float  # median smoothed speed, m/s


@numba.njit(cache=True)
def _associate_kernel(
    t_s: np.ndarray,
    start: np.ndarray,
    z: np.ndarray,
    gate: float,
    gate_speed: float,
    max_miss: float,
) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """:func:`_associate_reference` compiled. Detections of frame ``f`` are ``z[start[f]:
    start[f + 1]]`` (x, y, r). Returns each detection's track and each track's end rank (the
    reference's order of chains: tracks in the order they end, then those still live)."""
    n_det = z.shape[0]
    track = np.full(n_det, -1, np.int64)
    px, py = np.empty(n_det), np.empty(n_det)  # at the track's last detection
    vx, vy, tl = np.empty(n_det), np.empty(n_det), np.empty(n_det)
    rank = np.full(n_det, -1, np.int64)
    live = np.empty(n_det, np.int64)  # live tracks, in the order they started
    n_live, n_tracks, n_ended = 0, 0, 0
    for f in range(len(t_s)):
        t = t_s[f]
        keep = 0
        for q in range(n_live):  # tracks unmatched too long end, in live order
            j = live[q]
            if t - tl[j] > max_miss:
                rank[j] = n_ended
                n_ended += 1
            else:
                live[keep] = j
                keep += 1
        n_live = keep
        a, b = start[f], start[f + 1]
        k = b - a
        g = gate + gate_speed * (t - t_s[f - 1] if f else 0.0)  # the gate at this frame rate
        if n_live and k:
            # Candidate pairs within the gate, nearest first (ties: the reference's flat order).
            dist = np.empty(k * n_live)
            flat = np.empty(k * n_live, np.int64)
            m = 0
            for i in range(k):
                for q in range(n_live):
                    j = live[q]
                    dt = t - tl[j]
                    d = math.hypot(z[a + i, 0] - (px[j] + vx[j] * dt),
                                   z[a + i, 1] - (py[j] + vy[j] * dt))  # fmt: skip
                    if d <= g:
                        dist[m], flat[m] = d, i * n_live + q
                        m += 1
            order = np.argsort(dist[:m], kind="mergesort")
            used = np.zeros(n_live, np.bool_)
            for o in order:
                i, q = flat[o] // n_live, flat[o] % n_live
                if track[a + i] >= 0 or used[q]:
                    continue
                used[q] = True
                j = live[q]
                track[a + i] = j
                dt = max(t - tl[j], 1e-6)
                vx[j] = 0.5 * vx[j] + 0.5 * (z[a + i, 0] - px[j]) / dt
                vy[j] = 0.5 * vy[j] + 0.5 * (z[a + i, 1] - py[j]) / dt
                px[j], py[j], tl[j] = z[a + i, 0], z[a + i, 1], t
        for i in range(k):  # an unmatched detection starts a track
            if track[a + i] < 0:
                j = n_tracks
                n_tracks += 1
                track[a + i] = j
                px[j], py[j], vx[j], vy[j], tl[j] = z[a + i, 0], z[a + i, 1], 0.0, 0.0, t
                live[n_live] = j
                n_live += 1
    for q in range(n_live):
        rank[live[q]] = n_ended
        n_ended += 1
    return track, rank[:n_tracks]


def _associate(t_s: np.ndarray, dets: list[np.ndarray], cfg: HindsightConfig) -> list[np.ndarray]:
    """Detections chained into tracks (compiled): per track a (K, 4) array of frame, x, y, r,
    in frame order; tracks in the order :func:`_associate_reference` gives them."""
    counts = np.array([len(d) for d in dets], np.int64)
    start = np.r_[0, np.cumsum(counts)]
    z = np.concatenate([np.asarray(d, np.float64).reshape(-1, 3) for d in dets]) if dets else (
        np.zeros((0, 3)))  # fmt: skip
    track, rank = _associate_kernel(np.ascontiguousarray(t_s, np.float64), start,
                                    np.ascontiguousarray(z), cfg.gate_m, cfg.gate_speed,
                                    cfg.max_miss_s)  # fmt: skip
    frame = np.repeat(np.arange(len(dets)), counts)
    order = np.lexsort((np.arange(len(z)), rank[track])) if len(z) else np.zeros(0, np.int64)
    obs = np.column_stack([frame, z])[order]  # (D, 4) grouped by track, frame order within
    cuts = np.flatnonzero(np.diff(rank[track][order])) + 1
    return np.split(obs, cuts) if len(z) else []


def _associate_reference(
    t_s: np.ndarray, dets: list[np.ndarray], cfg: HindsightConfig
) -> list[list[Any]]:
    """Detections chained into tracks: lists of (frame, x, y, r). The plain reference of
    :func:`_associate`."""
    live: list[dict[str, Any]] = []  # obs, position and velocity at its last detection, last time
    done: list[list[Any]] = []
    for f, z in enumerate(dets):
        t = t_s[f]
        done += [tr["obs"] for tr in live if t - tr["t"] > cfg.max_miss_s]
        live = [tr for tr in live if t - tr["t"] <= cfg.max_miss_s]
        taken = np.zeros(len(z), bool)
        if live and len(z):
            pred = np.array([tr["p"] + tr["v"] * (t - tr["t"]) for tr in live])  # (L, 2)
            d = np.hypot(z[:, None, 0] - pred[None, :, 0], z[:, None, 1] - pred[None, :, 1])
            gate = cfg.gate_m + cfg.gate_speed * (t - t_s[f - 1] if f else 0.0)
            used = np.zeros(len(live), bool)
            for flat in np.argsort(d, axis=None, kind="stable").tolist():
                i, j = divmod(flat, len(live))
                if d[i, j] > gate:
                    break
                if taken[i] or used[j]:
                    continue
                taken[i] = used[j] = True
                tr = live[j]
                dt = t - tr["t"]
                p = z[i, :2]
                # The association's velocity: a blend of the last one and this step's.
                tr["v"] = 0.5 * tr["v"] + 0.5 * (p - tr["p"]) / max(dt, 1e-6)
                tr["p"], tr["t"] = p, t
                tr["obs"].append((f, z[i, 0], z[i, 1], z[i, 2]))
        for i in np.flatnonzero(~taken).tolist():
            live.append({"p": z[i, :2].copy(), "v": np.zeros(2), "t": t,
                         "obs": [(f, z[i, 0], z[i, 1], z[i, 2])]})  # fmt: skip
    return done + [tr["obs"] for tr in live]


@numba.njit(cache=True)
def _kf_rts_axis(
    t: np.ndarray,
    z: np.ndarray,
    has: np.ndarray,
    accel_var: float,
    meas_var: float,
    v_var: float,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """One axis of the constant-velocity Kalman filter and RTS smoother (the axes decouple:
    block-diagonal model and noise). t (L,) s, z (L,) m, has (L,) a detection; out (L, 2)
    smoothed position, velocity. Scalar 2 x 2 algebra of :func:`_smooth_reference`."""
    n = t.shape[0]
    xf = np.empty((n, 2))  # filtered
    pf = np.empty((n, 3))  # filtered covariance p00, p01, p11
    xp = np.empty((n, 2))  # predicted
    pp = np.empty((n, 3))
    dts = np.zeros(n)
    x0, x1 = z[0], 0.0
    p00, p01, p11 = meas_var, 0.0, v_var
    for k in range(n):
        if k:
            dt = t[k] - t[k - 1]
            dts[k] = dt
            x0 = x0 + dt * x1
            p00, p01 = p00 + 2 * dt * p01 + dt * dt * p11, p01 + dt * p11
            p00 += accel_var * dt**3 / 3
            p01 += accel_var * dt**2 / 2
            p11 += accel_var * dt
        xp[k, 0], xp[k, 1] = x0, x1
        pp[k, 0], pp[k, 1], pp[k, 2] = p00, p01, p11
        if has[k]:
            s = p00 + meas_var
            k0, k1 = p00 / s, p01 / s
            e = z[k] - x0
            x0, x1 = x0 + k0 * e, x1 + k1 * e
            p00, p01, p11 = p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01
        xf[k, 0], xf[k, 1] = x0, x1
        pf[k, 0], pf[k, 1], pf[k, 2] = p00, p01, p11
    out[n - 1, 0], out[n - 1, 1] = xf[n - 1, 0], xf[n - 1, 1]
    for k in range(n - 2, -1, -1):
        dt = dts[k + 1]
        # C = P_k F^T inv(Pp_{k+1}), F = [[1, dt], [0, 1]]
        a00 = pf[k, 0] + dt * pf[k, 1]
        a01 = pf[k, 1]
        a10 = pf[k, 1] + dt * pf[k, 2]
        a11 = pf[k, 2]
        q00, q01, q11 = pp[k + 1, 0], pp[k + 1, 1], pp[k + 1, 2]
        det = q00 * q11 - q01 * q01
        i00, i01, i11 = q11 / det, -q01 / det, q00 / det
        c00, c01 = a00 * i00 + a01 * i01, a00 * i01 + a01 * i11
        c10, c11 = a10 * i00 + a11 * i01, a10 * i01 + a11 * i11
        d0, d1 = out[k + 1, 0] - xp[k + 1, 0], out[k + 1, 1] - xp[k + 1, 1]
        out[k, 0] = xf[k, 0] + c00 * d0 + c01 * d1
        out[k, 1] = xf[k, 1] + c10 * d0 + c11 * d1


def _smooth(t_s: np.ndarray, obs: list[Any], cfg: HindsightConfig) -> HindsightTrack:
    """One track's smoothed states over its span (:func:`_smooth_kernel` of one chain)."""
    o = np.asarray(obs, np.float64)  # (K, 4) frame, x, y, r
    at, frames, state, radius, speed = _smooth_kernel(np.ascontiguousarray(t_s, np.float64), o,
                                               np.array([0, len(o)]), cfg.accel_sigma**2,
                                               cfg.meas_sigma**2, 1.0)  # fmt: skip
    return HindsightTrack(frames, state[:, :2], state[:, 2:], float(radius[0]), len(o),
                          float(speed[0]))  # fmt: skip


def _smooth_reference(t_s: np.ndarray, obs: list[Any], cfg: HindsightConfig) -> HindsightTrack:
    """Constant-velocity Kalman filter over the track's span, then the RTS smoother: the dense
    4-state reference of :func:`_smooth` (numpy matrices, as the textbook writes them)."""
    f0, f1 = obs[0][0], obs[-1][0]
    frames = np.arange(f0, f1 + 1)
    z = {o[0]: (o[1], o[2]) for o in obs}
    n = len(frames)
    h = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    r = np.eye(2) * cfg.meas_sigma**2
    q = cfg.accel_sigma**2
    xs, ps, xp, pp, fs = (np.zeros((n, 4)), np.zeros((n, 4, 4)), np.zeros((n, 4)),
                          np.zeros((n, 4, 4)), np.zeros((n, 4, 4)))  # fmt: skip
    x = np.array([*z[f0], 0.0, 0.0])
    p = np.diag([cfg.meas_sigma**2] * 2 + [1.0, 1.0])  # 1 m/s: a walking speed, unknown way
    for k, f in enumerate(frames):
        if k:
            dt = t_s[f] - t_s[f - 1]
            a = np.eye(4)
            a[0, 2] = a[1, 3] = dt
            qa = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * q
            qm = np.zeros((4, 4))
            qm[np.ix_([0, 2], [0, 2])] = qa
            qm[np.ix_([1, 3], [1, 3])] = qa
            x, p = a @ x, a @ p @ a.T + qm
            fs[k] = a
        xp[k], pp[k] = x, p
        if f in z:
            s = h @ p @ h.T + r
            g = p @ h.T @ np.linalg.inv(s)
            x = x + g @ (np.asarray(z[f]) - h @ x)
            p = (np.eye(4) - g @ h) @ p
        xs[k], ps[k] = x, p
    for k in range(n - 2, -1, -1):  # Rauch-Tung-Striebel, backward
        c = ps[k] @ fs[k + 1].T @ np.linalg.inv(pp[k + 1])
        xs[k] = xs[k] + c @ (xs[k + 1] - xp[k + 1])
        ps[k] = ps[k] + c @ (ps[k + 1] - pp[k + 1]) @ c.T
    radius = float(np.median([o[3] for o in obs]))
    speed = float(np.median(np.hypot(xs[:, 2], xs[:, 3])))
    return HindsightTrack(frames, xs[:, :2], xs[:, 2:], radius, len(obs), speed)


def track_detections(t_s: np.ndarray, dets: list[np.ndarray],
                     cfg: HindsightConfig | None = None) -> list[HindsightTrack]:  # fmt: skip
    """Tracks of one episode's detections, smoothed forward and backward.

    Args:
        t_s: (F,) increasing frame times, s.
        dets: per frame a (k, 3) array of world-frame circle detections x, y (m), radius (m).
        cfg: the :class:`HindsightConfig`.

    Returns:
        Every track of at least ``cfg.min_frames`` detections (moving or not).
    """
    cfg = cfg or HindsightConfig()
    t_s = np.ascontiguousarray(t_s, np.float64)
    chains = [c for c in _associate(t_s, dets, cfg) if len(c) >= cfg.min_frames]
    if not chains:
        return []
    obs = np.ascontiguousarray(np.concatenate(chains))
    starts = np.r_[0, np.cumsum([len(c) for c in chains])]
    at, frames, state, radius, speed = _smooth_kernel(t_s, obs, starts, cfg.accel_sigma**2,
                                                      cfg.meas_sigma**2, 1.0)  # fmt: skip
    return [HindsightTrack(frames[a:b], state[a:b, :2], state[a:b, 2:], float(radius[k]),
                           int(starts[k + 1] - starts[k]), float(speed[k]))
            for k, (a, b) in enumerate(zip(at[:-1], at[1:], strict=True))]  # fmt: skip


@numba.njit(cache=True)
def _smooth_kernel(
    t_s: np.ndarray,
    obs: np.ndarray,
    starts: np.ndarray,
    accel_var: float,
    meas_var: float,
    v_var: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover
    """:func:`_smooth` of every chain at once: chain ``k`` is ``obs[starts[k]:starts[k + 1]]``
    (frame, x, y, r rows in frame order). Returns span offsets, frames, (x, y, vx, vy) per
    frame of each span, and each track's median radius."""
    n_tr = len(starts) - 1
    at = np.zeros(n_tr + 1, np.int64)
    for k in range(n_tr):
        at[k + 1] = at[k] + int(obs[starts[k + 1] - 1, 0]) - int(obs[starts[k], 0]) + 1
    frames = np.empty(at[-1], np.int64)
    state = np.empty((at[-1], 4))
    radius, speed = np.empty(n_tr), np.empty(n_tr)
    for k in range(n_tr):
        a, b = starts[k], starts[k + 1]
        f0 = int(obs[a, 0])
        n = at[k + 1] - at[k]
        has = np.zeros(n, np.bool_)
        zx, zy = np.zeros(n), np.zeros(n)
        for i in range(a, b):
            q = int(obs[i, 0]) - f0
            has[q], zx[q], zy[q] = True, obs[i, 1], obs[i, 2]
        t = t_s[f0 : f0 + n].copy()
        out = np.empty((n, 2))
        _kf_rts_axis(t, zx, has, accel_var, meas_var, v_var, out)
        state[at[k] : at[k + 1], 0], state[at[k] : at[k + 1], 2] = out[:, 0], out[:, 1]
        _kf_rts_axis(t, zy, has, accel_var, meas_var, v_var, out)
        state[at[k] : at[k + 1], 1], state[at[k] : at[k + 1], 3] = out[:, 0], out[:, 1]
        frames[at[k] : at[k + 1]] = np.arange(f0, f0 + n)
        radius[k] = np.median(obs[a:b, 3])
        sl = state[at[k] : at[k + 1]]
        speed[k] = np.median(np.sqrt(sl[:, 2] ** 2 + sl[:, 3] ** 2))
    return at, frames, state, radius, speed


def _detect(
    scans: np.ndarray, poses: np.ndarray, range_max: float, cfg: HindsightConfig
) -> list[np.ndarray]:
    """Per frame (k, 3) world-frame circles (baseline 2's detection, batched)."""
    from vopdata.detect import cluster_frames

    circ, nc, _, _ = cluster_frames(scans, poses, range_max, cfg.cluster)
    return [circ[i, : nc[i]] for i in range(len(scans))]


def hindsight_obstacles(
    time_ns: np.ndarray,
    scans: np.ndarray,
    robot: np.ndarray,
    range_max: float,
    cfg: HindsightConfig | None = None,
    reach: float = math.inf,
) -> tuple[np.ndarray, list[HindsightTrack]]:
    """World-frame obstacle rows of one episode, estimated from its scans and poses alone.

    Args:
        time_ns: (F,) increasing frame stamps, int ns.
        scans: (F, N) robot-frame ranges, m (beam ``j`` at ``-pi + j * 2*pi / N``; +inf or
            ``>= range_max`` no return, NaN unseen).
        robot: (F, ROBOT_FIELDS) world-frame robot rows (x, y, yaw used).
        range_max: m, the scan's range limit.
        cfg: the :class:`HindsightConfig`.
        reach: static returns farther than this from the robot (m) are left out: a label of
            speeds up to ``v_max`` over ``horizon`` never meets a still point farther than
            ``v_max * horizon + robot_radius``, so they cannot change it (and cost time).

    Returns:
        ``(rows, tracks)``: (F, M, OBSTACLE_FIELDS) float64 rows, NaN-padded (moving tracks as
        dynamic CIRCLEs first, then static points), and the moving :class:`HindsightTrack` list.
    """
    from vopdata.schema import ROBOT_X, ROBOT_Y, ROBOT_YAW

    cfg = cfg or HindsightConfig()
    time_ns = np.asarray(time_ns, np.int64)
    t_s = (time_ns - time_ns[0]).astype(np.float64) * 1e-9
    poses = np.asarray(robot, np.float64)[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]
    seen = scans
    if cfg.static_s > 0:  # static structure cut out: +inf is "no return" to the detector
        still = _static_returns(poses, np.ascontiguousarray(scans, np.float64), t_s,
                                float(range_max), cfg.static_cell, cfg.static_s)  # fmt: skip
        seen = np.where(still, np.inf, scans)
    dets = _detect(seen, poses, range_max, cfg)
    tracks = [t for t in track_detections(t_s, dets, cfg) if t.speed >= cfg.moving_speed
              and math.dist(t.xy[0], t.xy[-1]) >= cfg.min_travel]  # fmt: skip
    return _rows(poses, scans, range_max, tracks, cfg.static_margin, reach), tracks


@numba.njit(cache=True)
def _static_returns(
    poses: np.ndarray,
    r: np.ndarray,
    t_s: np.ndarray,
    range_max: float,
    cell: float,
    static_s: float,
) -> np.ndarray:  # pragma: no cover - compiled
    """(F, N) bool: returns in world cells hit for ``static_s`` seconds or more in all.

    Each frame counts its duration (to the next frame, at most 0.2 s) once per cell it hits;
    a return is static when its cell or one of the 8 around it reaches ``static_s``. A person
    standing still that long becomes structure too (right geometry, no motion).
    """
    f_n, n_beams = r.shape
    ang = -np.pi + np.arange(n_beams) * (2.0 * np.pi / n_beams)  # schema.beam_angles
    cos_b, sin_b = np.cos(ang), np.sin(ang)
    ix, iy = np.zeros((f_n, n_beams), np.int64), np.zeros((f_n, n_beams), np.int64)
    ok = np.zeros((f_n, n_beams), np.bool_)
    x0, y0, x1, y1 = np.inf, np.inf, -np.inf, -np.inf
    for f in range(f_n):
        c, s = np.cos(poses[f, 2]), np.sin(poses[f, 2])
        for j in range(n_beams):
            if np.isfinite(r[f, j]) and r[f, j] < range_max:
                x = poses[f, 0] + r[f, j] * (c * cos_b[j] - s * sin_b[j])
                y = poses[f, 1] + r[f, j] * (s * cos_b[j] + c * sin_b[j])
                ix[f, j], iy[f, j] = int(np.floor(x / cell)), int(np.floor(y / cell))
                ok[f, j] = True
                x0, y0 = min(x0, ix[f, j]), min(y0, iy[f, j])
                x1, y1 = max(x1, ix[f, j]), max(y1, iy[f, j])
    still = np.zeros((f_n, n_beams), np.bool_)
    if x1 < x0:
        return still
    nx, ny = int(x1 - x0) + 3, int(y1 - y0) + 3  # a border cell each side for the 3 x 3 look
    if nx * ny > 50_000_000:  # a sparse, huge extent: no cell holds still returns long enough
        return still
    dur = np.zeros((nx, ny))
    last = np.full((nx, ny), -1, np.int64)
    for f in range(f_n):
        w = min(t_s[f + 1] - t_s[f], 0.2) if f + 1 < f_n else (
            min(t_s[f] - t_s[f - 1], 0.2) if f else 0.0)  # fmt: skip
        for j in range(n_beams):
            if ok[f, j]:
                a, b = ix[f, j] - int(x0) + 1, iy[f, j] - int(y0) + 1
                if last[a, b] != f:
                    last[a, b] = f
                    dur[a, b] += w
    for f in range(f_n):
        for j in range(n_beams):
            if ok[f, j]:
                a, b = ix[f, j] - int(x0) + 1, iy[f, j] - int(y0) + 1
                m = 0.0
                for da in range(-1, 2):
                    for db in range(-1, 2):
                        m = max(m, dur[a + da, b + db])
                still[f, j] = m >= static_s
    return still


def _track_arrays(tracks: list[HindsightTrack]) -> tuple[np.ndarray, ...]:
    """The tracks' rows flat: frame, track index, x, y, vx, vy; and each track's radius."""
    if not tracks:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 4)), np.zeros(0)
    frame = np.concatenate([tr.frames for tr in tracks]).astype(np.int64)
    k = np.repeat(np.arange(len(tracks)), [len(tr.frames) for tr in tracks])
    state = np.concatenate([np.concatenate([tr.xy, tr.v], axis=1) for tr in tracks])
    return frame, k, np.ascontiguousarray(state), np.array([tr.radius for tr in tracks])


def _rows(
    poses: np.ndarray,
    scans: np.ndarray,
    range_max: float,
    tracks: list[HindsightTrack],
    margin: float,
    reach: float,
) -> np.ndarray:
    """The episode's obstacle rows (compiled; :func:`_rows_reference` is its plain version)."""
    frame, k, state, radius = _track_arrays(tracks)
    return _rows_kernel(np.ascontiguousarray(poses), np.ascontiguousarray(scans, np.float64),
                        float(range_max), frame, k, state, radius, float(margin), float(reach))  # fmt: skip


@numba.njit(cache=True)
def _rows_kernel(
    poses: np.ndarray,
    r: np.ndarray,
    range_max: float,
    frame: np.ndarray,
    k: np.ndarray,
    state: np.ndarray,
    radius: np.ndarray,
    margin: float,
    reach: float,
) -> np.ndarray:  # pragma: no cover - compiled
    """Rows per frame: the tracks in track order, then the static returns in beam order."""
    f_n, n_beams = r.shape
    ang = -np.pi + np.arange(n_beams) * (2.0 * np.pi / n_beams)  # schema.beam_angles
    cos_b, sin_b = np.cos(ang), np.sin(ang)
    px, py = np.empty((f_n, n_beams)), np.empty((f_n, n_beams))
    static = np.zeros((f_n, n_beams), np.bool_)
    for f in range(f_n):
        c, s = np.cos(poses[f, 2]), np.sin(poses[f, 2])
        for j in range(n_beams):  # robot frame -> world: p_w = R(yaw) p_r + (x, y)
            px[f, j] = poses[f, 0] + r[f, j] * (c * cos_b[j] - s * sin_b[j])
            py[f, j] = poses[f, 1] + r[f, j] * (s * cos_b[j] + c * sin_b[j])
            static[f, j] = np.isfinite(r[f, j]) and r[f, j] < range_max and r[f, j] <= reach
    count = np.zeros(f_n, np.int64)
    for d in range(len(frame)):  # returns that are this obstacle are no static points
        f = frame[d]
        count[f] += 1
        lim = radius[k[d]] + margin
        dc = math.hypot(state[d, 0] - poses[f, 0], state[d, 1] - poses[f, 1])
        for j in range(n_beams):  # |r - dc| > lim: too near or far to be within lim
            if static[f, j] and abs(r[f, j] - dc) <= lim:
                if math.hypot(px[f, j] - state[d, 0], py[f, j] - state[d, 1]) <= lim:
                    static[f, j] = False
    m = 1
    for f in range(f_n):
        m = max(m, count[f] + static[f].sum())
    out = np.full((f_n, m, OBSTACLE_FIELDS), np.nan)
    fill = np.zeros(f_n, np.int64)
    # track rows are grouped by track, in frame order: slots follow the track order per frame
    for d in range(len(frame)):
        f = frame[d]
        o = out[f, fill[f]]
        o[:] = 0.0  # fields a circle does not use (yaw) are 0
        o[OBS_ID], o[OBS_KIND] = k[d], CIRCLE
        o[OBS_OBJECT] = k[d]  # each row its own object (schema 1.3.0)
        o[OBS_X], o[OBS_Y] = state[d, 0], state[d, 1]
        o[OBS_SIZE_X] = o[OBS_SIZE_Y] = 2.0 * radius[k[d]]
        o[OBS_VX], o[OBS_VY], o[OBS_DYNAMIC] = state[d, 2], state[d, 3], 1.0
        o[OBS_VISIBLE] = np.nan  # not judged
        fill[f] += 1
    for f in range(f_n):
        for j in range(n_beams):
            if static[f, j]:
                o = out[f, fill[f]]
                o[:] = 0.0  # a still point: size, velocity, yaw 0
                o[OBS_ID], o[OBS_KIND] = STATIC_ID_BASE + j, CIRCLE
                o[OBS_OBJECT] = STATIC_ID_BASE + j
                o[OBS_X], o[OBS_Y], o[OBS_VISIBLE] = px[f, j], py[f, j], 1.0
                fill[f] += 1
    return out


def _rows_reference(
    poses: np.ndarray,
    scans: np.ndarray,
    range_max: float,
    tracks: list[HindsightTrack],
    margin: float,
    reach: float,
) -> np.ndarray:
    """:func:`_rows` in numpy: rows as flat (frame, rank) lists, ordered and scattered."""
    from vopdata.schema import beam_angles

    f_n, n_beams = scans.shape
    r = np.asarray(scans, np.float64)
    a = poses[:, 2:3] + beam_angles(n_beams)[None, :]  # (F, N) world-frame beam directions
    with np.errstate(invalid="ignore"):
        px, py = poses[:, 0:1] + r * np.cos(a), poses[:, 1:2] + r * np.sin(a)  # (F, N)
        static = np.isfinite(r) & (r < range_max) & (r <= reach)  # (F, N) returns
    n_dyn = sum(len(tr.frames) for tr in tracks)
    dyn = np.zeros((n_dyn, OBSTACLE_FIELDS))  # fields a circle does not use (yaw) are 0
    d_frame, d_rank = np.zeros(n_dyn, np.int64), np.zeros(n_dyn, np.int64)
    at = 0
    for k, tr in enumerate(tracks):  # the track's rows, and the returns that are this obstacle
        f, sl = tr.frames, slice(at, at + len(tr.frames))
        d_frame[sl], d_rank[sl] = f, k
        dyn[sl, OBS_ID], dyn[sl, OBS_KIND] = k, ObstacleKind.CIRCLE
        dyn[sl, OBS_OBJECT] = k
        dyn[sl, OBS_X], dyn[sl, OBS_Y] = tr.xy[:, 0], tr.xy[:, 1]
        dyn[sl, OBS_SIZE_X] = dyn[sl, OBS_SIZE_Y] = 2.0 * tr.radius
        dyn[sl, OBS_VX], dyn[sl, OBS_VY], dyn[sl, OBS_DYNAMIC] = tr.v[:, 0], tr.v[:, 1], 1
        dyn[sl, OBS_VISIBLE] = np.nan  # not judged
        at += len(f)
        near = np.hypot(px[f] - tr.xy[:, :1], py[f] - tr.xy[:, 1:]) <= tr.radius + margin
        static[f] &= ~near
    fi, j = np.nonzero(static)
    st = np.zeros((len(fi), OBSTACLE_FIELDS))  # a still point: size, velocity, yaw 0
    st[:, OBS_ID], st[:, OBS_KIND] = STATIC_ID_BASE + j, ObstacleKind.CIRCLE
    st[:, OBS_OBJECT] = STATIC_ID_BASE + j
    st[:, OBS_X], st[:, OBS_Y], st[:, OBS_VISIBLE] = px[fi, j], py[fi, j], 1.0
    frame = np.concatenate([d_frame, fi])
    order = np.lexsort((np.concatenate([d_rank, len(tracks) + j]), frame))
    frame = frame[order]
    slot = np.arange(len(frame)) - np.searchsorted(frame, frame)  # place within its frame
    m = int(slot.max()) + 1 if len(slot) else 1
    out = np.full((f_n, m, OBSTACLE_FIELDS), np.nan)
    out[frame, slot] = np.concatenate([dyn, st])[order]
    return out


def estimated_rows(obstacles: np.ndarray) -> np.ndarray:
    """The estimated obstacles of hindsight rows: their moving tracks, without the static points.

    What ``vopdata label --hindsight`` writes on ``/env_*/estimates/ID`` (the static points are
    the scan's own returns, so they are not stored twice).

    Args:
        obstacles: (n, M, OBSTACLE_FIELDS) rows of :func:`shard_obstacles` (tracks first).

    Returns:
        (n, K, OBSTACLE_FIELDS) the dynamic rows, NaN-padded, K the most in one sample.
    """
    dyn = obstacles[..., OBS_DYNAMIC] == 1  # (n, M); NaN padding compares False
    k = int(dyn.sum(axis=1).max()) if len(dyn) else 0
    out = np.array(obstacles[:, :k], np.float64)  # tracks come first in every sample
    out[~dyn[:, :k]] = np.nan
    return out


def hindsight_meta(config: LabelConfig) -> LabelMeta:
    """The :class:`~vopdata.records.LabelMeta` of ``config``'s hindsight label set: its id is the
    config's with ``_hindsight`` appended, so it sits beside the exact set of the same config."""
    from dataclasses import replace

    meta = config.to_meta()
    return replace(meta, config_id=meta.config_id + SUFFIX)


def provenance(cfg: HindsightConfig) -> dict[str, Any]:
    """JSON-able record of how a hindsight label set was made (kept in the manifest)."""
    from dataclasses import asdict

    return {"source": "hindsight", "parameters": asdict(cfg)}


def shard_obstacles(
    arrays: Mapping[str, np.ndarray],
    range_max: float,
    cfg: HindsightConfig | None = None,
    reach: float = math.inf,
) -> np.ndarray:
    """Hindsight obstacle rows of every sample of a decoded shard (its logged ones unread).

    Each (env, episode) run is tracked on its own, in time order.

    Args:
        arrays: a decoded shard's columns (``env``, ``episode``, ``time_ns``, ``scans``,
            ``robot``).
        range_max: m, the shard's scan range limit.
        cfg: the :class:`HindsightConfig`.
        reach: static returns farther than this from the robot are left out
            (:func:`hindsight_obstacles`).

    Returns:
        (n, M, OBSTACLE_FIELDS) float64 world-frame rows in the shard's row order, NaN-padded.
    """
    env = np.asarray(arrays["env"], np.int64)
    ep = np.asarray(arrays["episode"], np.int64)
    t = np.asarray(arrays["time_ns"], np.int64)
    scans, robot = np.asarray(arrays["scans"]), np.asarray(arrays["robot"])
    order = np.lexsort((t, ep, env))  # one sort, then each (env, episode) run in time order
    cuts = np.flatnonzero((np.diff(env[order]) != 0) | (np.diff(ep[order]) != 0)) + 1
    parts = []
    for rows in np.split(order, cuts):
        if len(rows):
            ob, _ = hindsight_obstacles(t[rows], scans[rows], robot[rows], range_max, cfg, reach)
            parts.append((rows, ob))
    m = max((ob.shape[1] for _, ob in parts), default=1)
    out = np.full((len(t), m, OBSTACLE_FIELDS), np.nan)
    for rows, ob in parts:
        out[rows, : ob.shape[1]] = ob
    return out
