"""Recorded pedestrian tracks (ETH/UCY layout): parse, interpolate, place in an arena, measure.

Stages, each handing a frozen dataclass to the next:

1. :func:`read_tracks` parses a 4-column text file ``frame ped_id x y`` (x, y in metres in the
   file's fixed WORLD frame) into :class:`Tracks`. Sample times are integer nanoseconds since the
   file's first frame: ``t_ns = (frame - first_frame) / frame_step * step_s * 1e9``.
2. :func:`sample` evaluates every track at any times, vectorised over tracks, with a C1 cubic
   Hermite interpolant (below). Velocities are the interpolant's derivative.
3. :func:`place` cuts a time window of the scene onto a sim grid and maps it into the ARENA
   frame (shift + rotation), optionally keeping only people inside a region: a :class:`Replay`.
4. :func:`crowd_stats` summarises any crowd, real or synthetic: :class:`CrowdStats`.

Decisions:

* **Interpolation.** Piecewise cubic Hermite per track. The tangent at an interior knot is the
  derivative of the parabola through it and its two neighbours (Bessel tangents, second-order
  accurate on non-uniform knots; Catmull-Rom on uniform ones); at a track's ends it is the
  derivative of the parabola through the first (last) three knots, or the secant of a
  two-sample track. The interpolant passes through every sample exactly (the Hermite basis is
  exactly 1/0 there), is C1 at knots, and reproduces straight constant-speed motion exactly.
  No linear solve and no scipy: each piece depends on four samples only, so a noisy sample
  does not ripple along the whole track as it would with a global spline.
* **Gaps.** Up to ``max_gap_steps`` (default 2) missing frames inside a track are bridged by the
  interpolant (knots are non-uniform, nothing is invented at the knots). A longer gap splits the
  track into separate segments: separate tracks with the same ``ped_id`` and increasing
  ``segment``, the person absent in between (we do not guess 1 s or more of human motion).
* **Single-sample tracks** (also segments left by a split) are kept: the person stands still at
  the sample, velocity zero, present for one step, ``[t0, t0 + step]``.
* **Presence.** A track is present on its closed span ``[first sample, last sample]``. Outside
  it ``present`` is False and the person waits at its first (before) or last (after) sample
  with velocity zero: arrays stay finite, so a consumer that forgets the mask sees people
  standing still, never NaN. Use ``present`` to know who is in the scene.
* **Step time.** ``step_s`` is the duration of one usual frame spacing of the file (0.4 s by
  ETH/UCY convention). ``biwi_eth.txt`` was resampled by its redistributors: one step spans
  about 0.667 s of motion; read it with ``step_s=0.667`` or its walking speeds come out ~1.7x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from vopdata.errors import ConfigError, DatasetError

__all__ = [
    "CrowdStats",
    "Replay",
    "Sampled",
    "Tracks",
    "crowd_stats",
    "place",
    "random_window_start",
    "read_tracks",
    "sample",
    "sample_ns",
    "scene_center",
    "time_span",
]

_NS_PER_S = 1_000_000_000
_COLUMNS = ("frame", "ped_id", "x", "y")


def _frozen(a: np.ndarray) -> np.ndarray:
    """Read-only view, so a frozen dataclass is frozen all the way down."""
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _s_to_ns(name: str, value: float) -> int:
    if not math.isfinite(value):
        raise ConfigError(f"{name}={value}: must be a finite number of seconds")
    return int(round(value * _NS_PER_S))


# ----------------------------------------------------------------------------------------------
# Stage 1: parsing


@dataclass(frozen=True, eq=False)
class Tracks:
    """All tracks of one file, in the file's WORLD frame (metres), sorted by start time.

    Samples of all P tracks are concatenated (N samples in all); track ``p`` owns samples
    ``offsets[p]:offsets[p + 1]``, sorted by time.

    Attributes:
        source: The file the tracks came from.
        step_s: Seconds per usual frame spacing (``frame_step`` frame ids).
        step_ns: The same in integer nanoseconds.
        frame_step: Frame ids per step (detected or given).
        first_frame: The file's smallest frame id; time 0.
        ped_id: (P,) int64 pedestrian id from the file; split segments share it.
        segment: (P,) int64 segment index of a pedestrian split at gaps (0 if never split).
        offsets: (P + 1,) int64 CSR offsets into the sample arrays.
        frame: (N,) int64 frame ids.
        t_ns: (N,) int64 sample times, ns since ``first_frame``.
        xy: (N, 2) float64 positions, WORLD frame, metres.
        tangent: (N, 2) float64 interpolant velocity at each sample, WORLD frame, m/s.
        start_ns: (P,) int64 first sample time of each track.
        end_ns: (P,) int64 end of each track's span: its last sample (a single-sample track: its
            sample + one step).
    """

    source: str
    step_s: float
    step_ns: int
    frame_step: int
    first_frame: int
    ped_id: np.ndarray
    segment: np.ndarray
    offsets: np.ndarray
    frame: np.ndarray
    t_ns: np.ndarray
    xy: np.ndarray
    tangent: np.ndarray
    start_ns: np.ndarray
    end_ns: np.ndarray

    @property
    def n_tracks(self) -> int:
        """P, the number of tracks (segments)."""
        return len(self.ped_id)

    @property
    def n_samples(self) -> int:
        """N, the number of samples."""
        return len(self.t_ns)

    @property
    def t_s(self) -> np.ndarray:
        """(N,) float64 sample times in seconds since ``first_frame``."""
        return self.t_ns / _NS_PER_S

    @property
    def span_s(self) -> float:
        """Seconds from time 0 to the end of the last track."""
        return int(self.end_ns.max()) / _NS_PER_S

    def track(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """Samples of track ``p``: times (n,) int64 ns and positions (n, 2) WORLD metres."""
        a, b = self.offsets[p], self.offsets[p + 1]
        return self.t_ns[a:b], self.xy[a:b]


def read_tracks(
    path: str | Path,
    *,
    step_s: float = 0.4,
    frame_step: int | None = None,
    max_gap_steps: int = 2,
) -> Tracks:
    """Read all tracks of one ``frame ped_id x y`` text file.

    Columns are separated by tabs or spaces; blank lines are skipped. Frame and pedestrian ids
    must be integers (``780.0`` is fine). Lines may come in any order.

    Args:
        path: The text file.
        step_s: Seconds per usual frame spacing (0.4 for ETH/UCY; 0.667 for ``biwi_eth.txt``).
        frame_step: Frame ids per step; None detects it as the most common positive frame
            difference between consecutive samples of a pedestrian.
        max_gap_steps: Missing frames a track may skip and stay one track; a longer gap splits
            it into segments.

    Returns:
        The file's :class:`Tracks`.

    Raises:
        DatasetError: A missing, empty or malformed file; one line ``"{path}:{lineno}: ..."``.
        ConfigError: An invalid ``step_s``, ``frame_step`` or ``max_gap_steps``.
    """
    step_ns = _s_to_ns("step_s", step_s)
    if step_ns <= 0:
        raise ConfigError(f"step_s={step_s}: must be > 0 seconds")
    if frame_step is not None and (int(frame_step) != frame_step or frame_step <= 0):
        raise ConfigError(f"frame_step={frame_step}: must be a positive integer or None")
    if int(max_gap_steps) != max_gap_steps or max_gap_steps < 0:
        raise ConfigError(f"max_gap_steps={max_gap_steps}: must be an integer >= 0")
    frames, ids, xy = _parse(Path(path))
    return _build(str(path), frames, ids, xy, step_s, step_ns, frame_step, int(max_gap_steps))


def _parse(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N,) frames, (N,) ids, (N, 2) xy of a file, with line-numbered one-line errors."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file; pass a `frame ped_id x y` text file") from None
    except IsADirectoryError:
        raise DatasetError(f"{path}: is a folder; pass one `frame ped_id x y` file") from None
    except UnicodeDecodeError:
        raise DatasetError(
            f"{path}: not a UTF-8 text file; pass a `frame ped_id x y` text file"
        ) from None
    rows: list[tuple[int, int, float, float]] = []
    seen: dict[tuple[int, int], int] = {}  # (frame, ped_id) -> first line number
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts:
            continue
        where = f"{path}:{lineno}"
        if len(parts) != 4:
            raise DatasetError(
                f"{where}: expected 4 columns (frame ped_id x y), found {len(parts)}; "
                "fix or remove the line"
            )
        vals = []
        for name, tok in zip(_COLUMNS, parts, strict=True):
            try:
                v = float(tok)
            except ValueError:
                raise DatasetError(
                    f"{where}: {name} {tok[:40]!r} is not a number; fix or remove the line"
                ) from None
            if not math.isfinite(v):
                raise DatasetError(
                    f"{where}: {name} is {tok[:40]!r}, not finite; fix or remove the line"
                )
            vals.append(v)
        frame, pid, x, y = vals
        for name, v in (("frame", frame), ("ped_id", pid)):
            if v != round(v) or abs(v) > 2**53:
                raise DatasetError(f"{where}: {name} {v} is not an integer; use integer ids")
        key = (int(frame), int(pid))
        if key in seen:
            raise DatasetError(
                f"{where}: duplicate sample of ped_id {key[1]} at frame {key[0]} (first on line "
                f"{seen[key]}); remove one of the two lines"
            )
        seen[key] = lineno
        rows.append((key[0], key[1], x, y))
    if not rows:
        raise DatasetError(f"{path}: no samples (empty file); pass a `frame ped_id x y` file")
    frames = np.array([r[0] for r in rows], dtype=np.int64)
    ids = np.array([r[1] for r in rows], dtype=np.int64)
    xy = np.array([(r[2], r[3]) for r in rows], dtype=np.float64)
    return frames, ids, xy


def _build(
    source: str,
    frames: np.ndarray,
    ids: np.ndarray,
    xy: np.ndarray,
    step_s: float,
    step_ns: int,
    frame_step: int | None,
    max_gap_steps: int,
) -> Tracks:
    """Group samples into time-sorted tracks, split at long gaps, compute Hermite tangents."""
    order = np.lexsort((frames, ids))  # by pedestrian, then frame
    frames, ids, xy = frames[order], ids[order], xy[order]
    same_ped = ids[1:] == ids[:-1]  # (N-1,) consecutive samples of one pedestrian
    dframe = np.diff(frames)  # (N-1,) > 0 where same_ped (duplicates were rejected)
    if frame_step is None:
        within = dframe[same_ped]
        if within.size == 0:
            raise DatasetError(
                f"{source}: no pedestrian has two samples, so the frame spacing cannot be "
                "detected; pass frame_step="
            )
        vals, counts = np.unique(within, return_counts=True)
        frame_step = int(vals[np.argmax(counts)])  # ties: the smallest spacing
    frame_step = int(frame_step)
    first_frame = int(frames.min())
    # Time: frame ids -> integer ns since first_frame, rounded half up.
    t_ns = ((frames - first_frame) * step_ns * 2 + frame_step) // (2 * frame_step)
    # A track breaks where the pedestrian changes or more than max_gap_steps frames are missing.
    cut = ~same_ped | (dframe > (max_gap_steps + 1) * frame_step)
    starts = np.concatenate(([0], np.nonzero(cut)[0] + 1))  # (P,) first sample of each track
    lengths = np.diff(np.concatenate((starts, [len(frames)])))
    ped = ids[starts]
    seg = np.zeros(len(starts), dtype=np.int64)
    for i in range(1, len(starts)):  # segment index counts splits of one pedestrian
        if ped[i] == ped[i - 1]:
            seg[i] = seg[i - 1] + 1
    start_ns = t_ns[starts]
    # Tracks sorted by start time (then id, segment); samples move with their track.
    torder = np.lexsort((seg, ped, start_ns))
    sample_idx = np.concatenate([np.arange(starts[p], starts[p] + lengths[p]) for p in torder])
    lengths = lengths[torder]
    offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
    frames, t_ns, xy = frames[sample_idx], t_ns[sample_idx], xy[sample_idx]
    last = offsets[1:] - 1
    end_ns = np.where(lengths == 1, t_ns[offsets[:-1]] + step_ns, t_ns[last])
    return Tracks(
        source=source,
        step_s=float(step_s),
        step_ns=int(step_ns),
        frame_step=frame_step,
        first_frame=first_frame,
        ped_id=_frozen(ped[torder]),
        segment=_frozen(seg[torder]),
        offsets=_frozen(offsets),
        frame=_frozen(frames),
        t_ns=_frozen(t_ns),
        xy=_frozen(xy),
        tangent=_frozen(_tangents(t_ns, xy, offsets)),
        start_ns=_frozen(t_ns[offsets[:-1]]),
        end_ns=_frozen(end_ns),
    )


def _tangents(t_ns: np.ndarray, xy: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(N, 2) m/s: parabolic (Bessel) tangents per track; secant for 2 samples, 0 for 1."""
    n = len(t_ns)
    m = np.zeros((n, 2))
    if n < 2:
        return m
    h = np.diff(t_ns) / _NS_PER_S  # (N-1,) s; intervals across track boundaries are masked
    inside = np.ones(n - 1, dtype=bool)
    inside[offsets[1:-1] - 1] = False  # interval from a track's last sample to the next track
    s = np.zeros((n - 1, 2))
    s[inside] = np.diff(xy, axis=0)[inside] / h[inside, None]  # secant slopes, m/s
    first, last = offsets[:-1], offsets[1:] - 1
    length = last - first + 1
    # Interior knots i (both neighbours in the same track): parabola through i-1, i, i+1.
    i = np.arange(1, n - 1)
    ok = inside[i - 1] & inside[i]
    i = i[ok]
    hl, hr = h[i - 1, None], h[i, None]
    m[i] = (hr * s[i - 1] + hl * s[i]) / (hl + hr)
    # Two-sample tracks: the secant at both ends, so the piece is a straight line.
    two = length == 2
    m[first[two]] = s[first[two]]
    m[last[two]] = s[first[two]]
    # Ends of longer tracks: derivative of the parabola through the three end knots.
    big = length >= 3
    f = first[big]
    h0, h1 = h[f, None], h[f + 1, None]
    m[f] = s[f] - (s[f + 1] - s[f]) * h0 / (h0 + h1)
    e = last[big]
    h0, h1 = h[e - 2, None], h[e - 1, None]
    m[e] = s[e - 1] + (s[e - 1] - s[e - 2]) * h1 / (h0 + h1)
    return m


def time_span(tracks: Tracks) -> tuple[float, float]:
    """(start, end) of the scene in seconds since its first frame: (0.0, last track end)."""
    return 0.0, tracks.span_s


def scene_center(tracks: Tracks, how: str = "bbox") -> np.ndarray:
    """(2,) WORLD metres: the centre of all samples' bounding box, or their median ("median").

    The median lies where people walk; the bounding-box centre can fall beside the crowd.
    """
    if how == "bbox":
        return (tracks.xy.min(axis=0) + tracks.xy.max(axis=0)) / 2
    if how == "median":
        return np.median(tracks.xy, axis=0)
    raise ConfigError(f"scene_center how={how!r}: use 'bbox' or 'median'")


def random_window_start(tracks: Tracks, duration_s: float, rng: np.random.Generator) -> float:
    """A window start in seconds, uniform over the starts that keep the window in the scene.

    Deterministic for a Generator state (one ``rng.uniform`` draw), rounded to whole ns.

    Raises:
        ConfigError: ``duration_s`` is not positive or longer than the scene.
    """
    _, end = time_span(tracks)
    if not (math.isfinite(duration_s) and 0 < duration_s <= end):
        raise ConfigError(
            f"duration_s={duration_s}: must be > 0 and at most the scene's {end:.3f} s "
            f"({tracks.source})"
        )
    return round(float(rng.uniform(0.0, end - duration_s)), 9)


# ----------------------------------------------------------------------------------------------
# Stage 2: interpolation


class Sampled(NamedTuple):
    """Tracks evaluated at T times, WORLD frame; finite everywhere (see ``present``)."""

    positions: np.ndarray  # (T, P, 2) m
    velocities: np.ndarray  # (T, P, 2) m/s
    present: np.ndarray  # (T, P) bool


def sample(tracks: Tracks, t_s: np.ndarray) -> Sampled:
    """Evaluate every track at times ``t_s`` (T,) seconds since the scene's first frame.

    Seconds are rounded to whole nanoseconds, then as :func:`sample_ns`.
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.ndim != 1 or not np.all(np.isfinite(t_s)):
        raise ConfigError("sample: t_s must be a 1-D array of finite seconds")
    return sample_ns(tracks, np.round(t_s * _NS_PER_S).astype(np.int64))


def sample_ns(tracks: Tracks, t_ns: np.ndarray) -> Sampled:
    """Evaluate every track at times ``t_ns`` (T,) int64 ns since the scene's first frame.

    Returns:
        positions (T, P, 2) WORLD m and velocities (T, P, 2) m/s of the C1 Hermite interpolant
        (its derivative, not finite differences); present (T, P) bool, True on each track's
        closed span ``[start_ns, end_ns]``. Outside it the person waits at its first or last
        sample, velocity zero.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    T, P = len(t_ns), tracks.n_tracks
    present = (t_ns[:, None] >= tracks.start_ns) & (t_ns[:, None] <= tracks.end_ns)  # (T, P)
    first, last = tracks.offsets[:-1], tracks.offsets[1:] - 1  # (P,) knot index range
    # Outside its span a person waits at its first / last sample: clamp time to the knots.
    t = np.clip(t_ns[:, None], tracks.t_ns[first], tracks.t_ns[last])  # (T, P) ns
    pos = np.broadcast_to(tracks.xy[first], (T, P, 2)).copy()  # single samples stay put
    vel = np.zeros((T, P, 2))
    multi = last > first
    ti, pi = np.nonzero(np.broadcast_to(multi, (T, P)))  # (Q,) pairs of multi-sample tracks
    t = t[ti, pi]
    # Knot at or before t within its own track: one searchsorted over (track, time) keys.
    # A track's times lie in [0, span], so track * (span + 1) + time orders tracks apart.
    big = int(tracks.t_ns.max()) + 1
    track_of_sample = np.repeat(np.arange(P, dtype=np.int64), np.diff(tracks.offsets))
    keys = track_of_sample * big + tracks.t_ns  # (N,) sorted
    j = np.searchsorted(keys, pi * big + t, side="right") - 1
    j = np.clip(j, first[pi], last[pi] - 1)  # the last knot is the end (u = 1) of the last piece
    t0, t1 = tracks.t_ns[j], tracks.t_ns[j + 1]
    h = ((t1 - t0) / _NS_PER_S)[:, None]  # (Q, 1) s
    u = ((t - t0) / (t1 - t0))[:, None]  # (Q, 1) in [0, 1], exactly 0/1 at knots
    p0, p1 = tracks.xy[j], tracks.xy[j + 1]
    m0, m1 = tracks.tangent[j], tracks.tangent[j + 1]
    u2, u3 = u * u, u * u * u
    pos[ti, pi] = (
        (2 * u3 - 3 * u2 + 1) * p0
        + (u3 - 2 * u2 + u) * h * m0
        + (3 * u2 - 2 * u3) * p1
        + (u3 - u2) * h * m1
    )
    vel[ti, pi] = (
        (6 * u2 - 6 * u) * (p0 - p1) / h + (3 * u2 - 4 * u + 1) * m0 + (3 * u2 - 2 * u) * m1
    )
    vel[~present] = 0.0  # waiting outside the span
    return Sampled(pos, vel, present)


# ----------------------------------------------------------------------------------------------
# Stage 3: a window of the scene in the arena


@dataclass(frozen=True, eq=False)
class Replay:
    """A window of a recorded scene on the sim's time grid, in the ARENA frame.

    ``arena = R(rotation_rad) @ (world - center) + offset``; velocities rotate by R.

    Attributes:
        source: The tracks' file.
        start_ns: Scene time of step 0, ns since the file's first frame.
        dt_ns: Sim step, ns.
        t_ns: (T,) int64 sim time of each step since the window start, ns.
        positions: (T, P, 2) float64 ARENA metres, finite: outside its track's span a person
            waits at its first / last sample; outside the region it keeps its real position.
        velocities: (T, P, 2) float64 ARENA m/s, finite: zero outside the track's span.
        present: (T, P) bool: inside its track's span and (if given) the region. Only
            present people are in the arena.
        radius: (P,) float64 disk radius of each pedestrian, m.
        ped_id: (P,) int64 file pedestrian id.
        track_index: (P,) int64 index into the source :class:`Tracks`.
        center: (2,) WORLD metres mapped to ``offset``.
        offset: (2,) ARENA metres.
        rotation_rad: WORLD -> ARENA rotation, counter-clockwise, rad.
        region: ``(x0, x1, y0, y1)`` ARENA metres, or None.

    Only the P tracks present at least once in the window are kept.
    """

    source: str
    start_ns: int
    dt_ns: int
    t_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    present: np.ndarray
    radius: np.ndarray
    ped_id: np.ndarray
    track_index: np.ndarray
    center: np.ndarray
    offset: np.ndarray
    rotation_rad: float
    region: tuple[float, float, float, float] | None

    @property
    def n_steps(self) -> int:
        """T."""
        return len(self.t_ns)

    @property
    def n_peds(self) -> int:
        """P."""
        return len(self.ped_id)

    @property
    def t_s(self) -> np.ndarray:
        """(T,) float64 seconds since the window start."""
        return self.t_ns / _NS_PER_S

    @property
    def dt_s(self) -> float:
        """Sim step, s."""
        return self.dt_ns / _NS_PER_S


def place(
    tracks: Tracks,
    *,
    start_s: float,
    duration_s: float,
    dt_s: float,
    offset: tuple[float, float] | np.ndarray = (0.0, 0.0),
    rotation_rad: float = 0.0,
    center: tuple[float, float] | np.ndarray | None = None,
    region: tuple[float, float, float, float] | None = None,
    radius: float | np.ndarray = 0.3,
) -> Replay:
    """Replay a window of the scene on a sim grid in the ARENA frame.

    Steps are at ``start_s + k * dt_s`` scene seconds, ``k = 0 .. floor(duration_s / dt_s) - 1``.
    A window may run past the scene's span: nobody is present there.

    Args:
        tracks: The scene.
        start_s: Window start, seconds since the scene's first frame (see :func:`time_span`,
            :func:`random_window_start`).
        duration_s: Window length, s.
        dt_s: Sim step, s.
        offset: (2,) ARENA metres where ``center`` lands.
        rotation_rad: Counter-clockwise WORLD -> ARENA rotation about ``center``, rad.
        center: (2,) WORLD metres; None: the scene's bounding-box centre.
        region: ``(x0, x1, y0, y1)`` ARENA metres; people outside count as not present.
        radius: Disk radius, m: one value, or (n_tracks,) per track of ``tracks``.

    Returns:
        The :class:`Replay`, holding the tracks present at least once.

    Raises:
        ConfigError: An invalid argument; the message names it.
    """
    start_ns = _s_to_ns("start_s", start_s)
    dt_ns = _s_to_ns("dt_s", dt_s)
    if dt_ns <= 0:
        raise ConfigError(f"dt_s={dt_s}: must be > 0 seconds")
    if not (math.isfinite(duration_s) and duration_s >= dt_s):
        raise ConfigError(f"duration_s={duration_s}: must be at least dt_s={dt_s}")
    n_steps = int(math.floor(duration_s / dt_s + 1e-9))  # tolerate 0.3 / 0.1 = 2.999...
    if not math.isfinite(rotation_rad):
        raise ConfigError(f"rotation_rad={rotation_rad}: must be finite")
    offset = np.asarray(offset, dtype=np.float64)
    if offset.shape != (2,) or not np.all(np.isfinite(offset)):
        raise ConfigError(f"offset={offset.tolist()}: must be 2 finite metres (x, y)")
    center = scene_center(tracks) if center is None else np.asarray(center, dtype=np.float64)
    if center.shape != (2,) or not np.all(np.isfinite(center)):
        raise ConfigError(f"center={center.tolist()}: must be 2 finite metres (x, y) or None")
    try:
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (tracks.n_tracks,))
    except ValueError:
        radius = np.empty(0)  # wrong length: reported just below
    if radius.shape != (tracks.n_tracks,) or not np.all(np.isfinite(radius) & (radius > 0)):
        raise ConfigError(
            f"radius: must be > 0 m, one value or one per track ({tracks.n_tracks} tracks)"
        )
    if region is not None:
        r = tuple(float(v) for v in region)
        if len(r) != 4 or not (r[0] < r[1] and r[2] < r[3]):
            raise ConfigError(f"region={r}: must be (x0, x1, y0, y1) with x0 < x1, y0 < y1")
        region = (r[0], r[1], r[2], r[3])

    t_ns = np.arange(n_steps, dtype=np.int64) * dt_ns  # (T,) since window start
    world = sample_ns(tracks, start_ns + t_ns)
    c, s = math.cos(rotation_rad), math.sin(rotation_rad)
    rot = np.array([[c, -s], [s, c]])  # WORLD -> ARENA, column vectors
    pos = (world.positions - center) @ rot.T + offset  # (T, P, 2) ARENA m
    vel = world.velocities @ rot.T  # (T, P, 2) ARENA m/s
    present = world.present
    if region is not None:
        x0, x1, y0, y1 = region
        x, y = pos[..., 0], pos[..., 1]
        present = present & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    keep = np.nonzero(present.any(axis=0))[0]  # (P',) tracks seen in the window
    return Replay(
        source=tracks.source,
        start_ns=start_ns,
        dt_ns=dt_ns,
        t_ns=_frozen(t_ns),
        positions=_frozen(pos[:, keep]),
        velocities=_frozen(vel[:, keep]),
        present=_frozen(present[:, keep]),
        radius=_frozen(radius[keep].copy()),
        ped_id=_frozen(tracks.ped_id[keep]),
        track_index=_frozen(keep.astype(np.int64)),
        center=_frozen(center.copy()),
        offset=_frozen(offset.copy()),
        rotation_rad=float(rotation_rad),
        region=region,
    )


# ----------------------------------------------------------------------------------------------
# Stage 4: crowd statistics


@dataclass(frozen=True)
class CrowdStats:
    """Summary of a crowd over time. NaN where there is nothing to measure.

    Attributes:
        n_steps: T, time steps.
        n_people: People present at least once.
        n_samples: Present (step, person) pairs.
        area_m2: Area the density refers to, m².
        speed_median_m_s: Median speed over all present samples, m/s.
        speed_p10_m_s: 10th percentile speed, m/s.
        speed_p90_m_s: 90th percentile speed, m/s.
        density_median_per_m2: Median over steps (empty steps included) of people / area.
        density_max_per_m2: Max over steps of people / area.
        nn_median_m: Median over present samples with company of the centre distance to the
            nearest other present person, m.
        nn_p10_m: 10th percentile of the same, m.
    """

    n_steps: int
    n_people: int
    n_samples: int
    area_m2: float
    speed_median_m_s: float
    speed_p10_m_s: float
    speed_p90_m_s: float
    density_median_per_m2: float
    density_max_per_m2: float
    nn_median_m: float
    nn_p10_m: float


def crowd_stats(
    positions: np.ndarray, velocities: np.ndarray, present: np.ndarray, area_m2: float
) -> CrowdStats:
    """Speed, density and nearest-neighbour statistics of any crowd.

    Args:
        positions: (T, P, 2) metres, any frame; ignored where not present (may be NaN).
        velocities: (T, P, 2) m/s; ignored where not present.
        present: (T, P) bool.
        area_m2: The area people are counted in, m² (e.g. the replay region's).

    Returns:
        The :class:`CrowdStats`. Percentiles are numpy's linear ones.

    Raises:
        ConfigError: Shapes disagree, area is not positive, or a present sample is not finite.
    """
    positions = np.asarray(positions, dtype=np.float64)
    velocities = np.asarray(velocities, dtype=np.float64)
    present = np.asarray(present, dtype=bool)
    if present.ndim != 2 or positions.shape != (*present.shape, 2):
        raise ConfigError(
            f"crowd_stats: positions {positions.shape} must be (T, P, 2) for present "
            f"{present.shape} (T, P)"
        )
    if velocities.shape != positions.shape:
        raise ConfigError(
            f"crowd_stats: velocities {velocities.shape} must match positions {positions.shape}"
        )
    if not (math.isfinite(area_m2) and area_m2 > 0):
        raise ConfigError(f"crowd_stats: area_m2={area_m2} must be > 0")
    if not (np.all(np.isfinite(positions[present])) and np.all(np.isfinite(velocities[present]))):
        raise ConfigError("crowd_stats: a present sample has a non-finite position or velocity")
    T, P = present.shape
    nan = float("nan")

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else nan

    speed = np.linalg.norm(velocities[present], axis=-1)  # (n_samples,) m/s
    density = present.sum(axis=1) / area_m2  # (T,) people / m²
    # Nearest neighbour: pack each step's present people to the front, K = most at once, so
    # the pairwise block is (T, K, K) rather than (T, P, P).
    k = int(present.sum(axis=1).max()) if T else 0
    nn_parts = []
    if k >= 2:
        order = np.argsort(~present, axis=1, kind="stable")[:, :k]  # (T, K) present first
        packed = np.take_along_axis(positions, order[..., None], axis=1)  # (T, K, 2)
        valid = np.take_along_axis(present, order, axis=1)  # (T, K)
        chunk = max(1, 1_000_000 // (k * k))  # steps per block, bounds memory
        for a in range(0, T, chunk):
            q, v = packed[a : a + chunk], valid[a : a + chunk]
            d = np.linalg.norm(q[:, :, None] - q[:, None], axis=-1)  # (t, K, K) m
            pair = v[:, :, None] & v[:, None] & ~np.eye(k, dtype=bool)
            nearest = np.where(pair, d, np.inf).min(axis=2)  # (t, K); inf: absent or alone
            nn_parts.append(nearest[np.isfinite(nearest)])
    nn = np.concatenate(nn_parts) if nn_parts else np.empty(0)
    return CrowdStats(
        n_steps=T,
        n_people=int(present.any(axis=0).sum()),
        n_samples=int(present.sum()),
        area_m2=float(area_m2),
        speed_median_m_s=pct(speed, 50),
        speed_p10_m_s=pct(speed, 10),
        speed_p90_m_s=pct(speed, 90),
        density_median_per_m2=float(np.median(density)) if T else nan,
        density_max_per_m2=float(density.max()) if T else nan,
        nn_median_m=pct(nn, 50),
        nn_p10_m=pct(nn, 10),
    )
