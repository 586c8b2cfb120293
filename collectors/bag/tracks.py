"""Obstacle tracks from bags, and the obstacles of a real sample's label.

Sources (``--tracks-topic``, repeatable; by type when none is given):

* ``geometry_msgs/msg/PoseArray``: each message's poses are the people seen then, without
  identities; they are chained into tracks by greedy nearest-neighbour association between
  consecutive messages (gate ``ASSOCIATION_GATE_M``);
* ``geometry_msgs/msg/PoseStamped``: one topic per person (only by flag, since a PoseStamped
  topic may be the robot's own pose);
* ``people_msgs/msg/People`` (registered from :data:`PEOPLE_MSGS` text, as a tracker in the
  style of ROS's ``people`` stack publishes it): identities by ``name``, velocities as given.

Frames: a track message in the scan's frame (the robot frame) is moved into the world frame with
the robot's pose at its stamp; any other frame is taken as the world (odometry) frame, which
the manifest records. At a sample's stamp a track is present when it has observations on both
sides within ``MAX_TRACK_GAP_NS``; its position is interpolated linearly and its velocity is
the message's (People) or the central difference over +-``VELOCITY_HALF_WINDOW_NS``.

Screening (:func:`screen_tracks`; nothing is dropped without being counted): a topic none of
whose messages falls inside the samples' time span is refused by the caller (unset header stamps,
another clock). Then, per track, observations are dropped, counted by reason: a repeated stamp
(the first kept), farther than ``MAX_TRACK_GAP_NS`` outside the samples' span (they can touch no
sample), or an implausible speed: above ``max_speed`` (default :data:`MAX_TRACK_SPEED`, 5 m/s,
faster than people run in a crowd; ``--max-track-speed``) on every segment to its neighbouring
observations, or in its given velocity. A single jump (a detection glitch) so loses one
observation, a track recorded too fast (a re-recorded bag) all of them. A track with nothing
left, or present at no sample, is dropped and counted.

Each present track is a dynamic CIRCLE of diameter ``2 * track_radius``. The static structure
the scan shows enters the label as **static points**: every return (a finite range, seen beam)
farther than ``track_radius + STATIC_MARGIN_M`` from every present track becomes a CIRCLE of
diameter 0 at the return's world position. What this misses: structure the scan does not see
(occluded behind people or other structure, outside the field of view, above or below the scan
plane, beyond range_max), and a person without a track, whose returns become static points (so
the label ignores their motion).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from vopdata.errors import DatasetError

__all__ = [
    "MAX_TRACK_SPEED", "PEOPLE_MSGS", "Track", "TrackTopic", "bag_typestore", "read_tracks",
    "sample_obstacles", "screen_tracks", "to_world",
]  # fmt: skip

POSE_ARRAY_TYPE = "geometry_msgs/msg/PoseArray"
PEOPLE_TYPE = "people_msgs/msg/People"
TRACK_TYPES = (POSE_ARRAY_TYPE, PEOPLE_TYPE)  # found by type; PoseStamped only by flag
ASSOCIATION_GATE_M = 1.0  # a PoseArray detection farther than this from every track starts one
MAX_TRACK_GAP_NS = 500_000_000  # a track is absent where its observations are farther apart
STATIC_MARGIN_M = 0.1  # returns this close to a track's circle are the person, not structure
STATIC_ID_BASE = 100_000  # static point ids: base + beam index (stable only within a sample)
MAX_TRACK_SPEED = 5.0  # m/s: default bound of a plausible track (people in crowds walk 1-2 m/s)

# people_msgs (ROS 1 ``people`` stack), as text: a tracker message registered from its definition.
PEOPLE_MSGS = {
    "people_msgs/msg/Person": (
        "string name\ngeometry_msgs/Point position\ngeometry_msgs/Point velocity\n"
        "float64 reliability\nstring[] tagnames\nstring[] tags\n"
    ),
    "people_msgs/msg/People": "std_msgs/Header header\npeople_msgs/Person[] people\n",
}


@functools.cache
def bag_typestore():
    """The typestore for bags: :func:`vopdata.schema.typestore` types, ``people_msgs`` and the
    Livox drivers' ``CustomMsg``, the last two registered from their message text."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from vopdata import schema

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(dict(schema.typestore().fielddefs))
    from vopdata.collectors.bag.cloud import LIVOX_MSGS

    for name, text in {**PEOPLE_MSGS, **LIVOX_MSGS}.items():
        store.register(get_types_from_msg(text, name))
    return store


@dataclass
class Track:
    """One tracked obstacle: observations in time order (int ns; m, world or robot frame)."""

    key: str
    time_ns: np.ndarray
    xy: np.ndarray  # (K, 2)
    v: np.ndarray | None = None  # (K, 2) given velocities, m/s, same frame; None: differentiate
    robot_frame: bool = False  # the observations are in the robot frame (moved by the caller)


@dataclass
class TrackTopic:
    """What one tracks topic holds: its tracks and the counts :func:`screen_tracks` reports."""

    topic: str
    stamps_ns: np.ndarray  # (M,) int64 every message's stamp (header or record time)
    observations: int  # positions in all its messages
    repeated: int  # of them dropped: a track's repeated stamp (the first observation kept)
    tracks: list[Track]


def read_tracks(reader, conns, msgtype: str, scan_frame: str, use_header: bool) -> TrackTopic:
    """The tracks of one topic (its connections ``conns`` of type ``msgtype``)."""
    from vopdata.collectors.bag.stamps import stamp_ns

    frames: set[str] = set()
    dets: list[tuple[int, np.ndarray, np.ndarray | None, list[str] | None]] = []
    for conn, t_rec, data in reader.messages(connections=conns):
        m = reader.deserialize(data, conn.msgtype)
        t = stamp_ns(m.header.stamp) if use_header else int(t_rec)
        frames.add(m.header.frame_id)
        if msgtype == PEOPLE_TYPE:
            xy = np.array([(p.position.x, p.position.y) for p in m.people]).reshape(-1, 2)
            v = np.array([(p.velocity.x, p.velocity.y) for p in m.people]).reshape(-1, 2)
            dets.append((t, xy, v, [p.name for p in m.people]))
        elif msgtype == POSE_ARRAY_TYPE:
            xy = np.array([(p.position.x, p.position.y) for p in m.poses]).reshape(-1, 2)
            dets.append((t, xy, None, None))
        else:  # PoseStamped: one person
            dets.append((t, np.array([[m.pose.position.x, m.pose.position.y]]), None, ["0"]))
    robot_frame = bool(frames) and frames <= {scan_frame}
    if len(frames) > 1:
        raise DatasetError(f"topic {conns[0].topic}: tracks in several frames {sorted(frames)}; "
                           "give one topic per frame")  # fmt: skip
    dets.sort(key=lambda d: d[0])
    tracks: dict[str, list] = {}
    if msgtype == POSE_ARRAY_TYPE:
        for t, xy, _, names in _associate(dets):
            for k, name in enumerate(names):
                tracks.setdefault(name, []).append((t, xy[k], None))
    else:
        for t, pos, vel, named in dets:
            assert named is not None  # People and PoseStamped detections name their tracks
            for k, name in enumerate(named):
                tracks.setdefault(name, []).append((t, pos[k], None if vel is None else vel[k]))
    out, repeated = [], 0
    for name, obs in tracks.items():
        times = np.array([o[0] for o in obs], np.int64)
        keep = np.r_[True, np.diff(times) > 0]  # a repeated stamp keeps its first observation
        repeated += int(np.count_nonzero(~keep))
        given = None if obs[0][2] is None else np.array([o[2] for o in obs])[keep]
        out.append(Track(f"{conns[0].topic}:{name}", times[keep],
                         np.array([o[1] for o in obs])[keep], given, robot_frame))  # fmt: skip
    stamps = np.array([d[0] for d in dets], np.int64)
    observations = int(sum(len(d[1]) for d in dets))
    return TrackTopic(conns[0].topic, stamps, observations, repeated, out)


def _subset(track: Track, keep: np.ndarray) -> Track:
    v = None if track.v is None else track.v[keep]
    return Track(track.key, track.time_ns[keep], track.xy[keep], v, track.robot_frame)


def _too_fast(track: Track, max_speed: float) -> np.ndarray:
    """(K,) bool: observations faster than ``max_speed`` (m/s) on every segment to their
    neighbours, or in their given velocity."""
    n = len(track.time_ns)
    fast = np.zeros(n, bool)
    if n >= 2:
        dt = np.diff(track.time_ns).astype(np.float64) * 1e-9  # s, > 0 (repeats removed)
        over = np.hypot(*np.diff(track.xy, axis=0).T) / dt > max_speed  # (K-1,) segments
        fast = np.r_[True, over] & np.r_[over, True]  # an end has one segment only
    if track.v is not None:
        fast |= np.hypot(track.v[:, 0], track.v[:, 1]) > max_speed
    return fast


def screen_tracks(tracks: list[Track], time_ns: np.ndarray, max_speed: float,
                  half_window_ns: int) -> tuple[list[Track], dict]:  # fmt: skip
    """The tracks a label can use, and the counts of what was dropped and why.

    Args:
        tracks: world-frame :class:`Track` list (:func:`to_world`).
        time_ns: (S,) increasing sample stamps.
        max_speed: m/s, the plausible bound (see the module docstring).
        half_window_ns: the velocity half window of :func:`sample_obstacles`.

    Returns:
        ``(kept, info)``: the tracks present at some sample, and JSON-able counts:
        ``tracks_used``, ``tracks_dropped`` and ``observations_used``, ``observations_dropped``
        (reason -> count; repeated stamps are counted by :func:`read_tracks`).
    """
    lo = int(time_ns[0]) - MAX_TRACK_GAP_NS
    hi = int(time_ns[-1]) + MAX_TRACK_GAP_NS
    outside, fast_why = "outside the scans' time span", f"faster than {max_speed:g} m/s"
    absent = "of tracks present at no sample"
    kept: list[Track] = []
    t_drop: dict[str, int] = {}
    o_drop: dict[str, int] = {}

    def drop(counts, why, n):
        if n:
            counts[why] = counts.get(why, 0) + int(n)

    for tr in tracks:
        inside = (tr.time_ns >= lo) & (tr.time_ns <= hi)
        drop(o_drop, outside, np.count_nonzero(~inside))
        tr = _subset(tr, inside)
        if not len(tr.time_ns):
            drop(t_drop, outside, 1)
            continue
        fast = _too_fast(tr, max_speed)
        drop(o_drop, fast_why, np.count_nonzero(fast))
        tr = _subset(tr, ~fast)
        if not len(tr.time_ns):
            drop(t_drop, fast_why, 1)
            continue
        if not _track_at(tr, time_ns, half_window_ns)[0].any():
            drop(t_drop, "present at no sample (one observation, or gaps over "
                 f"{MAX_TRACK_GAP_NS * 1e-9:g} s)", 1)  # fmt: skip
            drop(o_drop, absent, len(tr.time_ns))
            continue
        kept.append(tr)
    info = {
        "tracks_used": len(kept), "tracks_dropped": t_drop,
        "observations_used": int(sum(len(t.time_ns) for t in kept)),
        "observations_dropped": o_drop,
    }  # fmt: skip
    return kept, info


def _associate(dets):
    """PoseArray detections chained into named tracks: greedy nearest neighbours per message."""
    last: dict[str, np.ndarray] = {}
    next_id = 0
    for t, xy, v, _ in dets:
        names: list[str | None] = [None] * len(xy)
        if last and len(xy):
            keys = list(last)
            prev = np.stack([last[k] for k in keys])  # (T, 2)
            d = np.hypot(*(xy[:, None, :] - prev[None, :, :]).transpose(2, 0, 1))  # (D, T)
            for flat in np.argsort(d, axis=None).tolist():
                i, j = divmod(flat, len(keys))
                if d[i, j] > ASSOCIATION_GATE_M:
                    break
                if names[i] is None and keys[j] is not None:
                    names[i], keys[j] = keys[j], None
        cur = {}
        for i in range(len(xy)):
            if names[i] is None:
                names[i] = str(next_id)
                next_id += 1
            cur[names[i]] = xy[i]
        last = cur
        yield t, xy, v, names


def to_world(track: Track, pose: np.ndarray) -> Track:
    """A robot-frame track in the world frame, by the robot's pose at each observation.

    Args:
        track: observations in the robot frame.
        pose: (K, 3) world-frame robot x, y (m) and yaw (rad) at the observations' stamps.

    Given velocities are taken as world velocities in robot axes (rotated, not shifted by the
    robot's own motion); without them the world positions are differentiated later.
    """
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    x, y = track.xy[:, 0], track.xy[:, 1]
    xy = np.stack([pose[:, 0] + c * x - s * y, pose[:, 1] + s * x + c * y], axis=1)
    v = None
    if track.v is not None:
        vx, vy = track.v[:, 0], track.v[:, 1]
        v = np.stack([c * vx - s * vy, s * vx + c * vy], axis=1)
    return Track(track.key, track.time_ns, xy, v, robot_frame=False)


def _track_at(track: Track, time_ns: np.ndarray, half_window_ns: int):
    """(S,) present, (S, 2) positions and (S, 2) velocities of a track at ``time_ns``."""
    t0 = int(track.time_ns[0])
    ts = (track.time_ns - t0).astype(np.float64)
    t = (np.asarray(time_ns, np.int64) - t0).astype(np.float64)
    i = np.searchsorted(ts, t)
    left = ts[np.clip(i - 1, 0, len(ts) - 1)]
    right = ts[np.clip(i, 0, len(ts) - 1)]
    exact = ts[np.clip(i, 0, len(ts) - 1)] == t
    present = exact | ((i > 0) & (i < len(ts)) & (right - left <= MAX_TRACK_GAP_NS))

    def pos(tt):
        return np.stack([np.interp(tt, ts, track.xy[:, k]) for k in range(2)], axis=1)

    xy = pos(t)
    if track.v is not None:
        v = np.stack([np.interp(t, ts, track.v[:, k]) for k in range(2)], axis=1)
    else:
        lo = np.clip(t - half_window_ns, ts[0], ts[-1])
        hi = np.clip(t + half_window_ns, ts[0], ts[-1])
        dt = np.maximum(hi - lo, 1.0)[:, None] * 1e-9
        v = (pos(hi) - pos(lo)) / dt
    return present, xy, v


def sample_obstacles(tracks, time_ns, robot, scans, scan_valid, track_radius, static_points,
                     half_window_ns) -> list[np.ndarray]:  # fmt: skip
    """Per sample (M_i, OBSTACLE_FIELDS) world-frame obstacle rows: tracks, then static points.

    Args:
        tracks: :class:`Track` list, world frame (:func:`to_world`).
        time_ns: (S,) sample stamps.
        robot: (S, ROBOT_FIELDS) world-frame robot rows at the stamps.
        scans: (S, B) ranges, m, robot frame (+inf no return, NaN unseen).
        scan_valid: (B,) bool or None (all seen).
        track_radius: m, the circle radius of each track.
        static_points: add the unexplained returns as static points.
        half_window_ns: central-difference half window for track velocities.
    """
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
        OBS_YAW,
        OBSTACLE_FIELDS,
        ROBOT_X,
        ROBOT_Y,
        ROBOT_YAW,
        ObstacleKind,
        beam_angles,
    )  # fmt: skip

    s = len(time_ns)
    yaw = robot[:, ROBOT_YAW]
    if any(tr.robot_frame for tr in tracks):
        raise ValueError("tracks: move robot-frame tracks into the world frame first (to_world)")
    per = [_track_at(tr, time_ns, half_window_ns) for tr in tracks]  # world frame
    ang = beam_angles(scans.shape[1])
    out = []
    for i in range(s):
        rows = []
        for k, (present, xy, v) in enumerate(per):
            if present[i]:
                row = np.zeros(OBSTACLE_FIELDS)
                row[[OBS_ID, OBS_KIND, OBS_X, OBS_Y, OBS_YAW]] = (k, ObstacleKind.CIRCLE,
                                                                  xy[i, 0], xy[i, 1], 0.0)  # fmt: skip
                row[[OBS_SIZE_X, OBS_SIZE_Y]] = 2.0 * track_radius
                row[[OBS_VX, OBS_VY, OBS_DYNAMIC, OBS_VISIBLE]] = (v[i, 0], v[i, 1], 1, np.nan)
                rows.append(row)
        tracks_xy = np.array([r[[OBS_X, OBS_Y]] for r in rows]).reshape(-1, 2)
        if static_points:
            r = scans[i]
            hit = np.isfinite(r) & (True if scan_valid is None else scan_valid)
            j = np.flatnonzero(hit)
            a = yaw[i] + ang[j]  # world-frame beam directions
            px = robot[i, ROBOT_X] + r[j] * np.cos(a)
            py = robot[i, ROBOT_Y] + r[j] * np.sin(a)
            if len(tracks_xy):
                d = np.hypot(
                    px[:, None] - tracks_xy[None, :, 0], py[:, None] - tracks_xy[None, :, 1]
                )
                far = (d > track_radius + STATIC_MARGIN_M).all(axis=1)
                j, px, py = j[far], px[far], py[far]
            st = np.zeros((len(j), OBSTACLE_FIELDS))
            st[:, OBS_ID], st[:, OBS_KIND] = STATIC_ID_BASE + j, ObstacleKind.CIRCLE
            st[:, OBS_X], st[:, OBS_Y], st[:, OBS_VISIBLE] = px, py, 1.0
            rows.extend(st)
        rows_i = np.array(rows, np.float64).reshape(-1, OBSTACLE_FIELDS)
        rows_i[:, OBS_OBJECT] = rows_i[:, OBS_ID]  # every track and point is its own object
        out.append(rows_i)
    return out
