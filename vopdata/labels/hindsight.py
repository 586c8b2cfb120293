"""Hindsight obstacles: the scene estimated offline from scans and robot poses alone.

A causal tracker (baseline 2, :mod:`vopdata.evaluate.baselines`) knows at each instant only the
frames before it. Offline the whole episode is there, so each moving obstacle is tracked forward
*and backward*:

1. **Detect**: every scan is cut into clusters at range jumps and a circle is fitted to each
   small cluster (baseline 2's detection step, :func:`~vopdata.detect.cluster_scan`,
   compiled and batched), moved into the world frame by the robot pose of its frame.
2. **Associate** over the episode, frame by frame: each live track's constant-velocity
   prediction takes its nearest detection within ``gate_m`` (greedy, nearest pairs first); an
   unmatched detection starts a track; a track unmatched for ``max_miss_s`` ends.
3. **Smooth**: each track of at least ``min_frames`` detections is filtered by a
   constant-velocity Kalman filter (white acceleration ``accel_sigma``, detection noise
   ``meas_sigma``) over every frame of its span (frames without a detection are predicted) and
   smoothed backward by Rauch-Tung-Striebel: position and velocity at every frame of its span,
   the radius the median fitted radius.
4. **Static structure**: a track whose median smoothed speed is below ``moving_speed`` is not an
   obstacle of its own; the static world is the scan's returns, kept as static points (CIRCLE of
   diameter 0, as ``vopdata collect bag`` does) wherever they lie farther than ``radius +
   static_margin`` from every moving track of that frame.

The rows (:data:`vopdata.schema.OBSTACLE_FIELDS`, world frame) then go through the exact labeller
(:func:`vopdata.labels.labels_from_records`). What it misses: obstacles never seen (the label
calls their space free), a person standing still (static points: right geometry, no motion),
two people walking close together (one cluster), and structure seen only in other frames.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

from vopdata.errors import ConfigError

if TYPE_CHECKING:
    from vopdata.detect import ClusterTrackConfig
    from vopdata.labels.config import LabelConfig
    from vopdata.records import LabelMeta

__all__ = [
    "HindsightConfig", "HindsightTrack", "estimated_rows", "hindsight_meta",
    "hindsight_obstacles", "provenance", "shard_obstacles", "track_detections",
]  # fmt: skip

STATIC_ID_BASE = 100_000  # static point ids: base + beam index, as the bag collector's
SUFFIX = "_hindsight"  # a hindsight label set's id: the label config's id and this


def _cluster_config() -> ClusterTrackConfig:
    from vopdata.detect import ClusterTrackConfig

    return ClusterTrackConfig()


@dataclass(frozen=True)
class HindsightConfig:
    """Parameters of the hindsight tracker (recorded with what it produces).

    Attributes:
        gate_m: association gate around a track's predicted position, m.
        max_miss_s: a track unmatched this long ends, s.
        min_frames: tracks with fewer detections are clutter (their returns stay static points).
        moving_speed: median smoothed speed above which a track is a moving obstacle, m/s.
        accel_sigma: white-acceleration noise of the constant-velocity model, m/s^2.
        meas_sigma: detection noise of a fitted circle's centre, m.
        static_margin: returns this close to a moving track's circle are that obstacle, m.
        cluster: baseline 2's :class:`~vopdata.detect.ClusterTrackConfig` (the
            detection step's jumps, cluster sizes and radius bounds).
    """

    gate_m: float = 0.5
    max_miss_s: float = 0.5
    min_frames: int = 5
    moving_speed: float = 0.2
    accel_sigma: float = 2.0
    meas_sigma: float = 0.05
    static_margin: float = 0.1
    cluster: ClusterTrackConfig = field(default_factory=_cluster_config)

    def __post_init__(self) -> None:
        for name in ("gate_m", "max_miss_s", "accel_sigma", "meas_sigma"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"HindsightConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("moving_speed", "static_margin"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"HindsightConfig.{name} must be >= 0, got {getattr(self, name)}")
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

    @property
    def speed(self) -> float:
        """Median smoothed speed, m/s."""
        return float(np.median(np.hypot(self.v[:, 0], self.v[:, 1])))


def _associate(t_s: np.ndarray, dets: list[np.ndarray], cfg: HindsightConfig) -> list[list[Any]]:
    """Detections chained into tracks: lists of (frame, x, y, r)."""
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
            used = np.zeros(len(live), bool)
            for flat in np.argsort(d, axis=None).tolist():
                i, j = divmod(flat, len(live))
                if d[i, j] > cfg.gate_m:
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
    """The track's smoothed states over its span (compiled, per axis)."""
    f0, f1 = obs[0][0], obs[-1][0]
    frames = np.arange(f0, f1 + 1)
    o = np.asarray(obs, np.float64)  # (K, 4) frame, x, y, r
    has = np.zeros(len(frames), np.bool_)
    z = np.zeros((len(frames), 2))
    idx = o[:, 0].astype(np.int64) - f0
    has[idx], z[idx] = True, o[:, 1:3]
    t = np.ascontiguousarray(np.asarray(t_s, np.float64)[frames])
    out = np.empty((2, len(frames), 2))
    for ax in range(2):
        _kf_rts_axis(t, np.ascontiguousarray(z[:, ax]), has, cfg.accel_sigma**2,
                     cfg.meas_sigma**2, 1.0, out[ax])  # fmt: skip
    xy = np.stack([out[0, :, 0], out[1, :, 0]], axis=1)
    v = np.stack([out[0, :, 1], out[1, :, 1]], axis=1)
    return HindsightTrack(frames, xy, v, float(np.median(o[:, 3])), len(obs))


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
    return HindsightTrack(frames, xs[:, :2], xs[:, 2:], radius, len(obs))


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
    chains = _associate(np.asarray(t_s, np.float64), dets, cfg)
    return [_smooth(t_s, c, cfg) for c in chains if len(c) >= cfg.min_frames]


def _detect(
    scans: np.ndarray, poses: np.ndarray, range_max: float, cfg: HindsightConfig
) -> list[np.ndarray]:
    """Per frame (k, 3) world-frame circles (baseline 2's detection, batched)."""
    from vopdata.detect import _beam_trig, _cluster_rows

    c = cfg.cluster
    u = len(scans)
    cos_b, sin_b = _beam_trig(scans.shape[1])
    circ = np.full((u, c.max_circles, 3), np.nan)
    segs = np.full((u, c.max_walls, 4), np.nan)
    nc, ns = np.zeros(u, np.int64), np.zeros(u, np.int64)
    _cluster_rows(np.ascontiguousarray(scans, np.float64), cos_b, sin_b,
                  np.ascontiguousarray(poses, np.float64), float(range_max), c.jump_abs,
                  c.jump_rel, c.min_points, c.max_radius, c.min_radius, c.wall_points, circ, nc,
                  segs, ns)  # fmt: skip
    return [circ[i, : nc[i]] for i in range(u)]


def hindsight_obstacles(
    time_ns: np.ndarray,
    scans: np.ndarray,
    robot: np.ndarray,
    range_max: float,
    cfg: HindsightConfig | None = None,
) -> tuple[np.ndarray, list[HindsightTrack]]:
    """World-frame obstacle rows of one episode, estimated from its scans and poses alone.

    Args:
        time_ns: (F,) increasing frame stamps, int ns.
        scans: (F, N) robot-frame ranges, m (beam ``j`` at ``-pi + j * 2*pi / N``; +inf or
            ``>= range_max`` no return, NaN unseen).
        robot: (F, ROBOT_FIELDS) world-frame robot rows (x, y, yaw used).
        range_max: m, the scan's range limit.
        cfg: the :class:`HindsightConfig`.

    Returns:
        ``(rows, tracks)``: (F, M, OBSTACLE_FIELDS) float64 rows, NaN-padded (moving tracks as
        dynamic CIRCLEs first, then static points), and the moving :class:`HindsightTrack` list.
    """
    from vopdata.schema import (
        OBS_DYNAMIC,
        OBS_ID,
        OBS_KIND,
        OBS_SIZE_X,
        OBS_SIZE_Y,
        OBS_VISIBLE,
        OBS_VX,
        OBS_VY,
        OBS_X,
        OBS_Y,
        OBSTACLE_FIELDS,
        ROBOT_X,
        ROBOT_Y,
        ROBOT_YAW,
        ObstacleKind,
        beam_angles,
    )

    cfg = cfg or HindsightConfig()
    time_ns = np.asarray(time_ns, np.int64)
    t_s = (time_ns - time_ns[0]).astype(np.float64) * 1e-9
    poses = np.asarray(robot, np.float64)[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]
    dets = _detect(scans, poses, range_max, cfg)
    tracks = [t for t in track_detections(t_s, dets, cfg) if t.speed >= cfg.moving_speed]
    f_n, n_beams = len(time_ns), scans.shape[1]
    r = np.asarray(scans, np.float64)
    a = poses[:, 2:3] + beam_angles(n_beams)[None, :]  # (F, N) world-frame beam directions
    with np.errstate(invalid="ignore"):
        px, py = poses[:, 0:1] + r * np.cos(a), poses[:, 1:2] + r * np.sin(a)  # (F, N)
    static = np.isfinite(r) & (r < range_max)  # (F, N) returns
    # Rows as flat (frame, rank) lists, never (frames x tracks): a long recording has many
    # tracks, each present in few frames. Rank orders a frame's rows: tracks, then beams.
    n_dyn = sum(len(tr.frames) for tr in tracks)
    dyn = np.zeros((n_dyn, OBSTACLE_FIELDS))  # fields a circle does not use (yaw) are 0
    d_frame, d_rank = np.zeros(n_dyn, np.int64), np.zeros(n_dyn, np.int64)
    at = 0
    for k, tr in enumerate(tracks):  # the track's rows, and the returns that are this obstacle
        f, sl = tr.frames, slice(at, at + len(tr.frames))
        d_frame[sl], d_rank[sl] = f, k
        dyn[sl, OBS_ID], dyn[sl, OBS_KIND] = k, ObstacleKind.CIRCLE
        dyn[sl, OBS_X], dyn[sl, OBS_Y] = tr.xy[:, 0], tr.xy[:, 1]
        dyn[sl, OBS_SIZE_X] = dyn[sl, OBS_SIZE_Y] = 2.0 * tr.radius
        dyn[sl, OBS_VX], dyn[sl, OBS_VY], dyn[sl, OBS_DYNAMIC] = tr.v[:, 0], tr.v[:, 1], 1
        dyn[sl, OBS_VISIBLE] = np.nan  # not judged
        at += len(f)
        near = np.hypot(px[f] - tr.xy[:, :1], py[f] - tr.xy[:, 1:]) <= tr.radius + cfg.static_margin
        static[f] &= ~near
    fi, j = np.nonzero(static)
    st = np.zeros((len(fi), OBSTACLE_FIELDS))  # a still point: size, velocity, yaw 0
    st[:, OBS_ID], st[:, OBS_KIND] = STATIC_ID_BASE + j, ObstacleKind.CIRCLE
    st[:, OBS_X], st[:, OBS_Y], st[:, OBS_VISIBLE] = px[fi, j], py[fi, j], 1.0
    frame = np.concatenate([d_frame, fi])
    order = np.lexsort((np.concatenate([d_rank, len(tracks) + j]), frame))
    frame = frame[order]
    slot = np.arange(len(frame)) - np.searchsorted(frame, frame)  # place within its frame
    m = int(slot.max()) + 1 if len(slot) else 1
    out = np.full((f_n, m, OBSTACLE_FIELDS), np.nan)
    out[frame, slot] = np.concatenate([dyn, st])[order]
    return out, tracks


def estimated_rows(obstacles: np.ndarray) -> np.ndarray:
    """The estimated obstacles of hindsight rows: their moving tracks, without the static points.

    What ``vopdata label --hindsight`` writes on ``/env_*/estimates/ID`` (the static points are
    the scan's own returns, so they are not stored twice).

    Args:
        obstacles: (n, M, OBSTACLE_FIELDS) rows of :func:`shard_obstacles` (tracks first).

    Returns:
        (n, K, OBSTACLE_FIELDS) the dynamic rows, NaN-padded, K the most in one sample.
    """
    from vopdata.schema import OBS_DYNAMIC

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
    arrays: Mapping[str, np.ndarray], range_max: float, cfg: HindsightConfig | None = None
) -> np.ndarray:
    """Hindsight obstacle rows of every sample of a decoded shard (its logged ones unread).

    Each (env, episode) run is tracked on its own, in time order.

    Args:
        arrays: a decoded shard's columns (``env``, ``episode``, ``time_ns``, ``scans``,
            ``robot``).
        range_max: m, the shard's scan range limit.
        cfg: the :class:`HindsightConfig`.

    Returns:
        (n, M, OBSTACLE_FIELDS) float64 world-frame rows in the shard's row order, NaN-padded.
    """
    from vopdata.schema import OBSTACLE_FIELDS

    env = np.asarray(arrays["env"], np.int64)
    ep = np.asarray(arrays["episode"], np.int64)
    t = np.asarray(arrays["time_ns"], np.int64)
    key = env << 32 | ep
    parts = []
    for k in np.unique(key):
        rows = np.flatnonzero(key == k)
        rows = rows[np.argsort(t[rows], kind="stable")]
        ob, _ = hindsight_obstacles(t[rows], np.asarray(arrays["scans"])[rows],
                                    np.asarray(arrays["robot"])[rows], range_max, cfg)  # fmt: skip
        parts.append((rows, ob))
    m = max((ob.shape[1] for _, ob in parts), default=1)
    out = np.full((len(t), m, OBSTACLE_FIELDS), np.nan)
    for rows, ob in parts:
        out[rows, : ob.shape[1]] = ob
    return out
