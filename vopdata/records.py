"""Typed records that stages exchange: what a collector writes and what a reader returns.

The column layouts of their arrays (``OBS_*``, ``ROBOT_*``) and the obstacle kinds belong to the
format contract in :mod:`vopdata.schema`.

Frames and units (see ``schema/README.md`` for the message-level contract):

* world frame: fixed, x/y in metres, yaw in radians counter-clockwise;
* robot frame: x forward, y left, yaw counter-clockwise; LiDAR beam ``j`` points at
  ``-pi + j * 2*pi / beams`` (the LaserScan convention ``angle_min = -pi``);
* time: integer nanoseconds (``*_ns``), sim time or bag time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vopdata.schema import ANGLE_MIN

__all__ = ["DepthGeometry", "LabelMeta", "SampleArrays", "ScanGeometry", "ShardDamage", "StepBatch"]


@dataclass(frozen=True)
class ScanGeometry:
    """The angular layout of a 360-degree planar LiDAR scan."""

    beams: int = 360
    range_min: float = 0.05
    range_max: float = 10.0

    @property
    def angle_min(self) -> float:
        return ANGLE_MIN

    @property
    def angle_increment(self) -> float:
        return float(2.0 * np.pi / self.beams)


@dataclass(frozen=True)
class DepthGeometry:
    """A depth camera's pinhole model and mount (the optional ``/env_KKKK/depth`` images).

    Pixel (row v, column u), row 0 at the top, looks along ``((u - cx) / fx, (v - cy) / fy, 1)``
    in the optical frame (x right, y down, z forward). The camera sits at the robot base's x/y,
    ``mount_height`` above the floor, looking along the robot's heading, tilted down by
    ``pitch_deg``. Pixels hold z-depth in metres (distance along the optical axis, REP 118),
    +inf where nothing is within ``range_max``.
    """

    rows: int = 22
    cols: int = 40
    hfov_deg: float = 87.0
    vfov_deg: float = 58.0
    mount_height: float = 0.5
    pitch_deg: float = 0.0
    range_max: float = 10.0

    @property
    def fx(self) -> float:
        return 0.5 * self.cols / math.tan(math.radians(0.5 * self.hfov_deg))

    @property
    def fy(self) -> float:
        return 0.5 * self.rows / math.tan(math.radians(0.5 * self.vfov_deg))

    @property
    def cx(self) -> float:
        return 0.5 * (self.cols - 1)

    @property
    def cy(self) -> float:
        return 0.5 * (self.rows - 1)


@dataclass(frozen=True)
class StepBatch:
    """One instant of ``E`` envs that step in lockstep: what a collector hands the writer.

    Attributes:
        time_ns: log time of this instant (sim time), shared by all envs.
        env_ids: (E,) env index within the shard.
        episode_ids: (E,) episode id, unique within the shard.
        steps: (E,) step within the episode, 0 at the first sample of an episode.
        ranges: (E, N) float32 ranges in metres, robot frame; +inf = no return.
        robot: (E, ROBOT_FIELDS) world-frame x, y, yaw, vx, vy, wz.
        command: (E, 3) commanded vx, vy (robot frame, m/s) and wz (rad/s).
        goal: (E, 2) world-frame goal position.
        obstacles: (E, M, OBSTACLE_FIELDS) world-frame obstacle states at ``time_ns``,
            NaN rows for absent obstacles; ``None`` for data without ground truth.
        collision: (E,) the robot is in contact at this instant.
        termination: (E,) :class:`Termination` code, non-zero on an episode's last sample.
        curriculum_level: (E,) curriculum level 0..9.
        depth: (E, rows, cols) float32 z-depth images (:class:`DepthGeometry`), or None.
        footprints: (E, M, K, 2) world-frame vertices of the POLYGON rows of ``obstacles``
            (counter-clockwise, NaN-padded; all NaN for other rows), or None: no footprints
            topic (scenes without polygons).
    """

    time_ns: int
    env_ids: np.ndarray
    episode_ids: np.ndarray
    steps: np.ndarray
    ranges: np.ndarray
    robot: np.ndarray
    command: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray | None
    collision: np.ndarray
    termination: np.ndarray
    curriculum_level: np.ndarray
    depth: np.ndarray | None = None
    footprints: np.ndarray | None = None


@dataclass(frozen=True)
class LabelMeta:
    """The configuration a safe-velocity label set was computed with."""

    config_id: str
    directions: int
    v_max: float
    horizon: float
    robot_radius: float
    box_model: str = "exact"

    def __post_init__(self) -> None:
        # Shards store these as float32. Keeping the shortest decimal that round-trips float32
        # prints 0.35 as 0.35 (not 0.3499999940395355), and makes a LabelMeta read back from
        # data equal one built from the config or from an older checkpoint's dict.
        for name in ("v_max", "horizon", "robot_radius"):
            object.__setattr__(self, name, float(str(np.float32(getattr(self, name)))))

    @property
    def angle_min(self) -> float:
        return ANGLE_MIN

    @property
    def angle_increment(self) -> float:
        return float(2.0 * np.pi / self.directions)


@dataclass(frozen=True)
class ShardDamage:
    """A shard that failed its checks, and how much of it could still be read.

    Attributes:
        path: the shard.
        reason: what is wrong (a damaged chunk, a truncation, a sha256 that differs from the
            manifest).
        samples_read: samples decoded from its complete chunks.
        samples_expected: samples the manifest lists for it, or None without a manifest entry.
    """

    path: str
    reason: str
    samples_read: int
    samples_expected: int | None = None

    @property
    def samples_lost(self) -> int | None:
        """Samples the manifest promised that could not be read (None when unknown)."""
        if self.samples_expected is None:
            return None
        return max(self.samples_expected - self.samples_read, 0)


@dataclass(frozen=True)
class SampleArrays:
    """Columnar samples of one or more shards, sorted by (shard, env, time).

    Attributes:
        time_ns: (N,) log time of each sample.
        shard: (N,) index into ``shard_paths``.
        env: (N,) env index within its shard.
        episode: (N,) episode id within its shard.
        step: (N,) step within the episode.
        scans: (N, B) float32 ranges, robot frame; +inf = no return.
        robot: (N, ROBOT_FIELDS) world-frame state.
        command: (N, 3) commanded velocity.
        goal: (N, 2) world-frame goal.
        obstacles: (N, M, OBSTACLE_FIELDS) NaN-padded world-frame obstacles, or None when
            the data has no obstacle states (an untracked real bag).
        collision: (N,) bool.
        termination: (N,) int8 :class:`Termination` codes.
        curriculum_level: (N,) int8.
        scenario: (N,) int16 index into ``scenario_names``.
        history: (N, T) int64 row indices of the current frame and the previous T-1, oldest
            first, never crossing an episode start or a step gap (the first frame repeats).
        history_padded: (N,) True where the history repeats the episode's first frame.
        labels: label-set id -> (N, d, 2) float32 (v_lo, v_hi); NaN rows where a sample has
            no label of that set.
        label_meta: label-set id -> its :class:`LabelMeta`.
        scenario_names: names indexed by ``scenario``.
        shard_paths: source shard paths indexed by ``shard``.
        geometry: the scan layout shared by all samples.
        depth: (N, rows, cols) float32 z-depth images (NaN where a sample has none), or None
            unless every shard has images from one camera (``depth_geometry``).
        scan_valid: (N, B) bool, True where beam j of sample i lies inside its LiDAR's field of
            view; None when every beam of every sample is seen (360-degree scans). Unseen beams
            hold NaN in ``scans``: unknown, never free (see ``schema/README.md``, 1.2.0).
        sample_period_ns: the time between consecutive samples of an episode, ns: the shards'
            ``sample_period_ns`` metadata, else the median step of their log times; None when
            the shards disagree or no episode has two samples.
        damage: the damaged shards whose readable part was used (``skip_damaged=True``).
        footprints: (N, M, K, 2) float32 world-frame vertices of the POLYGON rows of
            ``obstacles`` (counter-clockwise, NaN-padded, all NaN for other rows), or None
            when no shard has a footprints topic.
    """

    time_ns: np.ndarray
    shard: np.ndarray
    env: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    scans: np.ndarray
    robot: np.ndarray
    command: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray | None
    collision: np.ndarray
    termination: np.ndarray
    curriculum_level: np.ndarray
    scenario: np.ndarray
    history: np.ndarray
    history_padded: np.ndarray
    labels: dict[str, np.ndarray] = field(default_factory=dict)
    label_meta: dict[str, LabelMeta] = field(default_factory=dict)
    scenario_names: tuple[str, ...] = ()
    shard_paths: tuple[str, ...] = ()
    geometry: ScanGeometry = ScanGeometry()
    depth: np.ndarray | None = None
    depth_geometry: DepthGeometry | None = None
    scan_valid: np.ndarray | None = None
    sample_period_ns: int | None = None
    damage: tuple[ShardDamage, ...] = ()
    footprints: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])
