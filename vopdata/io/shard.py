"""Shards: MCAP files (profile ros2, cdr) holding many envs x episodes x steps.

Topics, one set per env ``k`` (``KKKK`` zero-padded to 4 digits):

* ``/env_KKKK/scan``       ``sensor_msgs/msg/LaserScan``, robot frame ``base_link``;
* ``/env_KKKK/robot``      ``vopdata_msgs/msg/RobotState``;
* ``/env_KKKK/obstacles``  ``vopdata_msgs/msg/ObstacleArray`` (absent for untracked data);
* ``/env_KKKK/info``       ``vopdata_msgs/msg/EpisodeInfo``;
* ``/env_KKKK/depth``      ``sensor_msgs/msg/Image`` (32FC1 z-depth; optional, since 1.1.0);
* ``/env_KKKK/footprints`` ``vopdata_msgs/msg/FootprintArray`` (the POLYGON obstacles'
  vertices; only in shards whose steps carry footprints, since 1.2.0);
* ``/env_KKKK/label/ID``   ``vopdata_msgs/msg/SafeVelocityRegion``, one topic per label set.

All messages of one sample share ``log_time`` (sim or bag time, int ns) and ``header.stamp``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numba
import numpy as np
import numpy.typing as npt

from vopdata import __version__, schema
from vopdata.errors import OutputError, SchemaVersionError, ShardError
from vopdata.io import cdr
from vopdata.io.mcapraw import RawMessages, read_raw
from vopdata.io.mcapwrite import BatchMcapWriter
from vopdata.records import DepthGeometry, LabelMeta, ScanGeometry, StepBatch
from vopdata.schema import (
    COMMAND_MSG_FIELDS,
    OBS_ID,
    OBS_KIND,
    OBS_OBJECT,
    OBS_X,
    OBSTACLE_MSG_FIELDS,
    ROBOT_MSG_FIELDS,
    ObstacleKind,
)

__all__ = ["CHUNK_SIZE", "GeneratorInfo", "ShardWriter", "open_raw", "shard_name"]

CHUNK_SIZE = 4 * 1024 * 1024


@dataclass(frozen=True)
class GeneratorInfo:
    """What produced a dataset: recorded in every shard and in the manifest."""

    collector: str
    config: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    vopdata_version: str = __version__


def shard_name(index: int) -> str:
    """The file name of shard ``index`` in a dataset folder."""
    return f"shard-{index:05d}.mcap"


def _stamp(time_ns: npt.ArrayLike) -> dict[str, np.ndarray]:
    t = np.asarray(time_ns, dtype=np.int64)
    return {"header.stamp.sec": t // 1_000_000_000, "header.stamp.nanosec": t % 1_000_000_000}


class ShardWriter:
    """Writes one shard atomically: a temp file, renamed into place on a clean exit.

    Use as a context manager; an exception inside the block deletes the temp file, so a killed
    or failed writer never leaves a file under the final name.

    Args:
        path: final path of the shard (``.mcap``).
        scenario: scenario name recorded in every EpisodeInfo.
        geometry: the scan layout.
        generator: what produced the data (recorded in the shard's metadata).
        robot_radius: robot disk radius in metres, recorded in RobotState.
        extra_metadata: further string metadata for the ``vopdata`` record.
        depth_geometry: the depth camera, when steps carry depth images (recorded in the
            metadata; every :meth:`write_step` then needs ``batch.depth``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        scenario: str,
        geometry: ScanGeometry,
        generator: GeneratorInfo | None = None,
        robot_radius: float = 0.35,
        extra_metadata: dict[str, str] | None = None,
        depth_geometry: DepthGeometry | None = None,
    ) -> None:
        self.path = Path(path)
        self.depth_geometry = depth_geometry
        self.scenario = scenario
        self.geometry = geometry
        self.generator = generator
        self.robot_radius = float(robot_radius)
        self.extra_metadata = dict(extra_metadata or {})
        self.tmp_path = self.path.with_name(f"{self.path.name}.tmp{os.getpid()}")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._by_kind: dict[str, np.ndarray] = {}  # kind -> channel id per env (-1: none yet)
        self._templates: dict[tuple[Any, ...], np.ndarray] = {}
        self._file: BinaryIO | None = None  # both open between __enter__ and __exit__
        self._writer: BatchMcapWriter | None = None
        self.messages = 0

    # -- context manager ------------------------------------------------------------------
    def __enter__(self) -> ShardWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = f = open(self.tmp_path, "wb")  # noqa: SIM115 - closed in __exit__
        self._writer = w = BatchMcapWriter(f, chunk_size=CHUNK_SIZE)
        w.start(profile="ros2", library=f"vopdata {__version__}")
        meta = {
            "schema_version": str(schema.SCHEMA_VERSION),
            "scenario": self.scenario,
            "geometry": json.dumps(asdict(self.geometry)),
            "generator": json.dumps(asdict(self.generator) if self.generator else None),
        }
        if self.depth_geometry is not None:
            meta["depth_geometry"] = json.dumps(asdict(self.depth_geometry))
        meta.update(self.extra_metadata)
        # Written first, so that a salvaged prefix of a damaged file still carries its version.
        w.add_metadata(schema.METADATA_NAME, meta)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        f, w = self._file, self._writer
        assert f is not None and w is not None  # set by __enter__
        finished = False
        try:
            if exc_type is None:
                w.finish()
                f.flush()
                os.fsync(f.fileno())
                finished = True
        except OSError as err:
            exc = err
        finally:
            f.close()
            # Renamed only once complete: an error or Ctrl-C inside finish() itself must not
            # put a file without its footer in place of the shard.
            if finished:
                os.replace(self.tmp_path, self.path)
            else:
                self.tmp_path.unlink(missing_ok=True)
        if isinstance(exc, OSError):  # a failed write (a full disk): name the shard
            from vopdata.io.outputs import explain_os_error

            raise OutputError(
                explain_os_error(OSError(exc.errno, exc.strerror), self.path)
            ) from None

    # -- channels -------------------------------------------------------------------------
    @property
    def _mcap(self) -> BatchMcapWriter:
        """The open MCAP writer; only inside the ``with`` block."""
        assert self._writer is not None, "ShardWriter writes inside its `with` block only"
        return self._writer

    def _channel(self, env: int, kind: str, msgtype: str, text: bytes | None = None) -> int:
        """The channel of a topic; ``text``: its schema's text (a copied shard's own, whose
        messages may be of an older version), else the current one."""
        topic = schema.topic(env, kind)
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._schemas.get(msgtype)
            if sid is None:
                data = text if text is not None else schema.ros2msg_schema(msgtype).encode()
                sid = self._mcap.register_schema(name=msgtype, encoding="ros2msg", data=data)
                self._schemas[msgtype] = sid
            cid = self._mcap.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def _encode(
        self, layout: cdr.Layout, n: int, constant: dict[str, object], varying: dict[str, object]
    ) -> np.ndarray:
        """Encode n messages; ``constant`` fields come from a cached template row."""
        key = (
            layout.msgtype,
            layout.lengths,
            tuple(sorted((k, repr(v)) for k, v in constant.items())),
        )
        template = self._templates.get(key)
        if template is None:
            template = self._templates[key] = cdr.encode_template(layout, constant)
        return cdr.encode_batch(layout, n, varying, template=template)

    def _channel_ids(self, envs: npt.ArrayLike, kind: str, msgtype: str) -> np.ndarray:
        table = self._by_kind.setdefault(kind, np.full(0, -1, np.int64))
        envs = np.asarray(envs, dtype=np.int64)
        top = int(envs.max()) + 1 if len(envs) else 0
        if top > len(table):
            table = np.concatenate([table, np.full(top - len(table), -1, np.int64)])
            self._by_kind[kind] = table
        new = table[envs] < 0
        if new.any():
            for env in np.unique(envs[new]).tolist():
                table[env] = self._channel(env, kind, msgtype)
        return table[envs]

    def _emit(
        self, envs: np.ndarray, kind: str, msgtype: str, times: npt.ArrayLike, blobs: np.ndarray
    ) -> None:
        times = np.broadcast_to(np.asarray(times, dtype=np.int64), (len(envs),))
        self._mcap.add_messages(self._channel_ids(envs, kind, msgtype), times, blobs)
        self.messages += len(envs)

    # -- writing --------------------------------------------------------------------------
    def write_step(self, batch: StepBatch) -> None:
        """Write one instant of E envs: scan, robot state, obstacles (if any) and episode info."""
        e = len(batch.env_ids)
        g = self.geometry
        ranges = np.asarray(batch.ranges, dtype=np.float32)
        if ranges.shape != (e, g.beams):
            raise ValueError(f"batch.ranges: expected shape {(e, g.beams)}, got {ranges.shape}")
        stamp = _stamp(np.int64(batch.time_ns))  # one instant: scalars broadcast to all envs
        scan = self._encode(
            cdr.layout_for_lengths(
                schema.SCAN, (("header.frame_id", 10), ("ranges", g.beams), ("intensities", 0))
            ),
            e,
            {
                "header.frame_id": b"base_link",
                "angle_min": g.angle_min,
                "angle_max": g.angle_min + (g.beams - 1) * g.angle_increment,
                "angle_increment": g.angle_increment,
                "range_min": g.range_min,
                "range_max": g.range_max,
            },
            {**stamp, "ranges": ranges},
        )
        self._emit(batch.env_ids, "scan", schema.SCAN, batch.time_ns, scan)
        robot = np.asarray(batch.robot, dtype=np.float32)
        cmd = np.asarray(batch.command, dtype=np.float32)
        r = self._encode(
            cdr.layout_for_lengths(schema.ROBOT, (("header.frame_id", 6),)),
            e,
            {"header.frame_id": b"world", "radius": self.robot_radius},
            {
                **stamp,
                **{k: robot[:, i] for i, k in enumerate(ROBOT_MSG_FIELDS)},
                **{k: cmd[:, i] for i, k in enumerate(COMMAND_MSG_FIELDS)},
            },
        )
        self._emit(batch.env_ids, "robot", schema.ROBOT, batch.time_ns, r)
        if batch.obstacles is not None:
            self._write_obstacles(batch.env_ids, stamp, batch.time_ns, batch.obstacles)
        if batch.footprints is not None:
            if batch.obstacles is None:
                raise ValueError("batch.footprints: footprints need batch.obstacles")
            self._write_footprints(batch.env_ids, batch.time_ns, batch.obstacles, batch.footprints)
        if (batch.depth is None) != (self.depth_geometry is None):
            raise ValueError(
                "batch.depth: give depth images exactly when the writer has a depth_geometry"
            )
        if batch.depth is not None:
            self._write_depth(batch.env_ids, stamp, batch.time_ns, batch.depth)
        scen = self.scenario.encode()
        goal = np.asarray(batch.goal, dtype=np.float32)
        info = self._encode(
            cdr.layout_for_lengths(
                schema.INFO, (("header.frame_id", 6), ("scenario", len(scen) + 1))
            ),
            e,
            {"header.frame_id": b"world", "scenario": scen},
            {
                **stamp,
                "env_id": batch.env_ids,
                "episode_id": batch.episode_ids,
                "step": batch.steps,
                "curriculum_level": batch.curriculum_level,
                "goal_x": goal[:, 0],
                "goal_y": goal[:, 1],
                "collision": batch.collision,
                "termination": batch.termination,
            },
        )
        self._emit(batch.env_ids, "info", schema.INFO, batch.time_ns, info)

    def _write_depth(
        self, env_ids: np.ndarray, stamp: dict[str, np.ndarray], time_ns: int, depth: np.ndarray
    ) -> None:
        g = self.depth_geometry
        assert g is not None  # write_step calls this only for a writer with a depth_geometry
        e = len(env_ids)
        img = np.ascontiguousarray(depth, dtype="<f4")
        if img.shape != (e, g.rows, g.cols):
            raise ValueError(f"batch.depth: expected shape {(e, g.rows, g.cols)}, got {img.shape}")
        n = 4 * g.rows * g.cols
        lay = cdr.layout_for_lengths(
            schema.IMAGE, (("header.frame_id", 13), ("encoding", 6), ("data", n))
        )
        constant = {
            "header.frame_id": b"depth_camera", "height": g.rows, "width": g.cols,
            "encoding": b"32FC1", "is_bigendian": 0, "step": 4 * g.cols,
        }  # fmt: skip
        data = img.reshape(e, -1).view(np.uint8)  # (E, 4 * rows * cols) row-major, little-endian
        blobs = self._encode(lay, e, constant, {**stamp, "data": data})
        self._emit(env_ids, "depth", schema.IMAGE, time_ns, blobs)

    def _write_obstacles(
        self,
        env_ids: np.ndarray,
        stamp: dict[str, np.ndarray],
        time_ns: int,
        obstacles: np.ndarray,
        kind: str = "obstacles",
    ) -> None:
        obs = np.ascontiguousarray(obstacles, dtype=np.float32)  # (E, M, F)
        e, m_max = obs.shape[:2]
        # Present obstacles first, in their order; absent slots (NaN x) become zeros, which
        # integer fields can hold, and are cut off below.
        counts = np.empty(e, np.int64)
        obs = _compact_present(obs, OBS_X, counts)  # (E, M, F), a new array
        # A row without an object (NaN, e.g. from a producer before 1.3.0) is its own object.
        own = np.isnan(obs[..., OBS_OBJECT])
        obs[..., OBS_OBJECT][own] = obs[..., OBS_ID][own]
        cols = (
            {f"obstacles.{name}": obs[..., col] for col, name in OBSTACLE_MSG_FIELDS.items()}
            if m_max
            else {}
        )
        # A message with m obstacles is a prefix of the one with M: encode every env once at
        # M, then cut each count group to its size and patch its count.
        lay = cdr.layout_for_lengths(
            schema.OBSTACLES, (("header.frame_id", 6), ("obstacles", m_max))
        )
        full = self._encode(lay, e, {"header.frame_id": b"world"}, {**stamp, **cols})
        count_at = lay.leaves["obstacles#len"].offsets[0]
        env_ids = np.asarray(env_ids)
        for m in np.unique(counts).tolist():
            rows = np.flatnonzero(counts == m)
            size = cdr.layout_for_lengths(
                schema.OBSTACLES, (("header.frame_id", 6), ("obstacles", m))
            ).size
            blobs = full[rows, :size]  # (e, size)
            blobs[:, count_at : count_at + 4] = np.frombuffer(np.uint32(m).tobytes(), np.uint8)
            self._emit(env_ids[rows], kind, schema.OBSTACLES, time_ns, blobs)

    def _write_footprints(
        self, env_ids: np.ndarray, time_ns: int, obstacles: np.ndarray, footprints: np.ndarray
    ) -> None:
        """One FootprintArray per env: its present POLYGON rows' ids and vertices, row order."""
        obs = np.asarray(obstacles)
        fp = np.asarray(footprints, dtype=np.float32)  # (E, M, K, 2)
        if fp.shape[:2] != obs.shape[:2] or fp.ndim != 4 or fp.shape[3] != 2:
            raise ValueError(
                f"batch.footprints: expected shape {obs.shape[:2] + ('K', 2)}, got {fp.shape}"
            )
        poly = ~np.isnan(obs[..., OBS_X]) & (obs[..., OBS_KIND] == ObstacleKind.POLYGON)
        count = (~np.isnan(fp[..., 0])).sum(-1) * poly  # (E, M) vertices written per row
        if (poly & (count < 3)).any():
            raise ValueError("batch.footprints: a POLYGON row has fewer than 3 vertices")
        env_ids = np.asarray(env_ids)
        per_env = []
        for e in range(len(env_ids)):
            rows = np.flatnonzero(poly[e])
            v = fp[e, rows][~np.isnan(fp[e, rows, :, 0])]  # (n, 2) the vertices, polygon order
            ids = obs[e, rows, OBS_ID].astype(np.uint32)
            per_env.append((ids, count[e, rows].astype(np.uint32), v))
        sizes = [(len(i), len(v)) for i, _, v in per_env]
        for p, n in sorted(set(sizes)):
            idx = [e for e, sz in enumerate(sizes) if sz == (p, n)]
            lay = cdr.layout_for_lengths(
                schema.FOOTPRINTS,
                (("header.frame_id", 6), ("obstacle_id", p), ("vertex_count", p), ("x", n),
                 ("y", n)),
            )  # fmt: skip
            blobs = self._encode(
                lay,
                len(idx),
                {"header.frame_id": b"world"},
                {
                    **_stamp(np.full(len(idx), time_ns, np.int64)),
                    "obstacle_id": np.stack([per_env[e][0] for e in idx]),
                    "vertex_count": np.stack([per_env[e][1] for e in idx]),
                    "x": np.stack([per_env[e][2][:, 0] for e in idx]),
                    "y": np.stack([per_env[e][2][:, 1] for e in idx]),
                },
            )
            self._emit(env_ids[idx], "footprints", schema.FOOTPRINTS, time_ns, blobs)

    def write_labels(
        self, env_ids: np.ndarray, time_ns: np.ndarray, meta: LabelMeta, labels: np.ndarray
    ) -> None:
        """Write safe-velocity labels (n, d, 2) for samples (env_ids[i], time_ns[i])."""
        labels = np.asarray(labels, dtype=np.float32)
        n, d = labels.shape[:2]
        cid = meta.config_id.encode()
        bm = meta.box_model.encode()
        lay = cdr.layout_for_lengths(
            schema.LABEL,
            (
                ("header.frame_id", 10),
                ("config_id", len(cid) + 1),
                ("box_model", len(bm) + 1),
                ("v_lo", d),
                ("v_hi", d),
            ),
        )
        blobs = cdr.encode_batch(
            lay,
            n,
            {
                **_stamp(time_ns),
                "header.frame_id": b"base_link",
                "config_id": cid,
                "box_model": bm,
                "angle_min": meta.angle_min,
                "angle_increment": meta.angle_increment,
                "v_max": meta.v_max,
                "horizon": meta.horizon,
                "robot_radius": meta.robot_radius,
                "v_lo": labels[:, :, 0],
                "v_hi": labels[:, :, 1],
            },
        )
        order = np.lexsort((np.asarray(env_ids), np.asarray(time_ns)))  # time order, like scans
        env_ids = np.asarray(env_ids)[order]
        self._emit(env_ids, f"label/{meta.config_id}", schema.LABEL,
                   np.asarray(time_ns)[order], blobs[order])  # fmt: skip

    def write_estimates(
        self, env_ids: np.ndarray, time_ns: np.ndarray, label_set: str, obstacles: np.ndarray
    ) -> None:
        """Write estimated obstacle states (n, M, OBSTACLE_FIELDS), NaN-padded, of samples
        (env_ids[i], time_ns[i]) on ``/env_KKKK/estimates/<label_set>`` (since 1.3.0), apart
        from any logged ``obstacles`` topic."""
        env_ids, time_ns = np.asarray(env_ids), np.asarray(time_ns, np.int64)
        order = np.lexsort((env_ids, time_ns))  # time order, like scans
        t = time_ns[order]
        cuts = np.flatnonzero(np.diff(t)) + 1
        for part in np.split(order, cuts):  # one instant at a time, as write_step does
            if len(part):
                tp = time_ns[part[0]]
                self._write_obstacles(env_ids[part], _stamp(tp), tp, obstacles[part],
                                      kind=f"estimates/{label_set}")  # fmt: skip

    def copy_raw(self, raw: RawMessages, keep: Callable[[str], bool]) -> int:
        """Copy messages of another shard whose topic passes ``keep(topic)``; returns the count."""
        from vopdata.io.mcapraw import gather_rows

        new_id = np.full(65536, -1, np.int64)
        for cid, ch in raw.channels.items():
            t = schema.parse_topic(ch.topic)
            if t is not None and keep(ch.topic):
                sc = raw.schemas[ch.schema_id]  # its text kept: the bytes are of its version
                new_id[cid] = self._channel(t.env, t.kind, sc.name, sc.data)
        target = new_id[raw.channel]
        sel = np.flatnonzero(target >= 0)
        sel = sel[np.argsort(raw.log_time_ns[sel], kind="stable")]  # keep time order
        lengths = raw.length[sel]
        # Equal-size runs in time order become one batch each.
        cuts = np.flatnonzero(np.diff(lengths)) + 1
        for part in np.split(sel, cuts):
            if len(part):
                rows = gather_rows(raw.buffer, raw.start[part], int(raw.length[part[0]]))
                self._mcap.add_messages(target[part], raw.log_time_ns[part], rows)
        self.messages += len(sel)
        return len(sel)


def open_raw(path: str | os.PathLike[str]) -> RawMessages:
    """Scan a shard, refusing files that are not vopdata shards or have an unreadable version.

    Raises:
        ShardError: not MCAP, or an MCAP without vopdata metadata.
        SchemaVersionError: a newer major version, or an older one without a migration.
    """
    path = Path(path)
    if not path.is_file():
        raise ShardError(f"{path}: no such shard file; pass a .mcap shard or a dataset folder")
    raw = read_raw(path)
    meta = raw.metadata.get(schema.METADATA_NAME)
    if meta is None or "schema_version" not in meta:
        if raw.damage and not raw.metadata:
            raise ShardError(f"{path}: damaged before its vopdata metadata ({raw.damage})")
        raise ShardError(
            f"{path}: an MCAP file without vopdata metadata; convert it first "
            "(e.g. `vopdata collect` for sim data)"
        )
    try:
        version = schema.Version.parse(meta["schema_version"])
    except SchemaVersionError as exc:  # it names no file; this one is damaged or foreign
        raise ShardError(f"{path}: {exc}; the shard is damaged: re-collect it") from None
    schema.check_readable(version, str(path))
    _check_metadata(path, meta)
    return raw


def _check_metadata(path: Path, meta: dict[str, str]) -> None:
    """Refuse vopdata metadata whose JSON fields cannot be read (it has no CRC of its own)."""
    key = "generator"
    try:
        json.loads(meta.get(key) or "null")
        for key, cls in (("geometry", ScanGeometry), ("depth_geometry", DepthGeometry)):
            if meta.get(key):
                value = cls(**json.loads(meta[key]))
                if isinstance(value, ScanGeometry) and not (  # key "geometry"
                    isinstance(value.beams, int) and value.beams >= 1
                ):
                    raise ValueError(f"beams {value.beams!r}")
    except (ValueError, TypeError) as exc:  # JSONDecodeError is a ValueError
        raise ShardError(f"{path}: its vopdata metadata is damaged ({key}: {exc}); "
                         "re-collect this shard") from None  # fmt: skip


@numba.njit(cache=True)
def _compact_present(obs: np.ndarray, x_col: int, counts: np.ndarray) -> np.ndarray:
    """(E, M, F) rows whose ``x_col`` is not NaN moved to the front in order, zeros after them.

    Writes each env's number of present rows into ``counts`` (E,).
    """
    E, M, F = obs.shape
    out = np.zeros_like(obs)
    for e in range(E):
        k = 0
        for m in range(M):
            if obs[e, m, x_col] == obs[e, m, x_col]:
                out[e, k, :] = obs[e, m, :]
                k += 1
        counts[e] = k
    return out
