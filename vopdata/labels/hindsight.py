"""Hindsight obstacles: the scene estimated offline from scans and robot poses alone.

A causal tracker (baseline 2, :mod:`vopdata.evaluate.baselines`) knows at each instant only the
frames before it. Offline the whole episode is there, so each moving obstacle is tracked forward
*and backward*:

1. **Detect**: every scan is cut into clusters at range jumps and a circle is fitted to each
   small cluster (baseline 2's detection step, :func:`~vopdata.evaluate.baselines.cluster_scan`,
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

from dataclasses import dataclass, field

import numpy as np

from vopdata.errors import ConfigError

__all__ = [
    "HindsightConfig", "HindsightTrack", "hindsight_meta", "hindsight_obstacles",
    "provenance", "shard_obstacles", "track_detections",
]  # fmt: skip

STATIC_ID_BASE = 100_000  # static point ids: base + beam index, as the bag collector's
SUFFIX = "_hindsight"  # a hindsight label set's id: the label config's id and this


def _cluster_config():
    from vopdata.evaluate.baselines import ClusterTrackConfig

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
        cluster: baseline 2's :class:`~vopdata.evaluate.baselines.ClusterTrackConfig` (the
            detection step's jumps, cluster sizes and radius bounds).
    """

    gate_m: float = 0.5
    max_miss_s: float = 0.5
    min_frames: int = 5
    moving_speed: float = 0.2
    accel_sigma: float = 2.0
    meas_sigma: float = 0.05
    static_margin: float = 0.1
    cluster: object = field(default_factory=_cluster_config)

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


def _associate(t_s: np.ndarray, dets: list[np.ndarray], cfg: HindsightConfig) -> list[list]:
    """Detections chained into tracks: lists of (frame, x, y, r)."""
    live: list[dict] = []  # obs, position and velocity at its last detection, last time
    done: list[list] = []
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


def _smooth(t_s: np.ndarray, obs: list, cfg: HindsightConfig) -> HindsightTrack:
    """Constant-velocity Kalman filter over the track's span, then the RTS smoother."""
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


def _detect(scans, poses, range_max: float, cfg: HindsightConfig) -> list[np.ndarray]:
    """Per frame (k, 3) world-frame circles (baseline 2's detection, batched)."""
    from vopdata.evaluate.baselines import _beam_trig, _cluster_rows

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


def hindsight_obstacles(time_ns, scans, robot, range_max: float,
                        cfg: HindsightConfig | None = None):  # fmt: skip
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
    )  # fmt: skip

    cfg = cfg or HindsightConfig()
    time_ns = np.asarray(time_ns, np.int64)
    t_s = (time_ns - time_ns[0]).astype(np.float64) * 1e-9
    poses = np.asarray(robot, np.float64)[:, [ROBOT_X, ROBOT_Y, ROBOT_YAW]]
    dets = _detect(scans, poses, range_max, cfg)
    tracks = [t for t in track_detections(t_s, dets, cfg) if t.speed >= cfg.moving_speed]
    f_n = len(time_ns)
    ang = beam_angles(scans.shape[1])
    per: list[np.ndarray] = []
    for f in range(f_n):
        rows = []
        for k, tr in enumerate(tracks):
            i = f - int(tr.frames[0])
            if 0 <= i < len(tr.frames):
                row = np.zeros(OBSTACLE_FIELDS)
                row[[OBS_ID, OBS_KIND, OBS_X, OBS_Y]] = (k, ObstacleKind.CIRCLE, *tr.xy[i])
                row[[OBS_SIZE_X, OBS_SIZE_Y]] = 2.0 * tr.radius
                row[[OBS_VX, OBS_VY, OBS_DYNAMIC, OBS_VISIBLE]] = (*tr.v[i], 1, np.nan)
                rows.append(row)
        r = np.asarray(scans[f], np.float64)
        j = np.flatnonzero(np.isfinite(r) & (r < range_max))
        a = poses[f, 2] + ang[j]  # world-frame beam directions
        px, py = poses[f, 0] + r[j] * np.cos(a), poses[f, 1] + r[j] * np.sin(a)
        if rows:
            dyn = np.array(rows)
            d = np.hypot(px[:, None] - dyn[None, :, OBS_X], py[:, None] - dyn[None, :, OBS_Y])
            far = (d > dyn[None, :, OBS_SIZE_X] / 2 + cfg.static_margin).all(axis=1)
            j, px, py = j[far], px[far], py[far]
        st = np.zeros((len(j), OBSTACLE_FIELDS))
        st[:, OBS_ID], st[:, OBS_KIND] = STATIC_ID_BASE + j, ObstacleKind.CIRCLE
        st[:, OBS_X], st[:, OBS_Y], st[:, OBS_VISIBLE] = px, py, 1.0
        per.append(np.concatenate([np.array(rows).reshape(-1, OBSTACLE_FIELDS), st]))
    m = max((len(p) for p in per), default=0)
    out = np.full((f_n, max(m, 1), OBSTACLE_FIELDS), np.nan)
    for f, p in enumerate(per):
        out[f, : len(p)] = p
    return out, tracks


def hindsight_meta(config):
    """The :class:`~vopdata.records.LabelMeta` of ``config``'s hindsight label set: its id is the
    config's with ``_hindsight`` appended, so it sits beside the exact set of the same config."""
    from dataclasses import replace

    meta = config.to_meta()
    return replace(meta, config_id=meta.config_id + SUFFIX)


def provenance(cfg: HindsightConfig) -> dict:
    """JSON-able record of how a hindsight label set was made (kept in the manifest)."""
    from dataclasses import asdict

    return {"source": "hindsight", "parameters": asdict(cfg)}


def shard_obstacles(arrays, range_max: float, cfg: HindsightConfig | None = None):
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
