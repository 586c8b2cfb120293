"""The format contract, in one place: what every shard reader and writer agrees on.

* the message types and their ``.msg`` texts (``schema/``, installed as
  ``vopdata.schema_files``), with the ``ros2msg`` schema text and a ``rosbags`` typestore;
* the schema version, its check and the migration registry;
* the topic grammar (``/env_KKKK/KIND``) and the name of the shard's metadata record;
* the column layouts of obstacle and robot rows (``OBS_*``, ``ROBOT_*``) and the obstacle kinds;
* the angle of beam / direction ``j`` of ``n``: ``-pi + j * 2*pi / n``, robot frame.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from vopdata.errors import SchemaVersionError

if TYPE_CHECKING:
    from importlib.resources.abc import Traversable

    from rosbags.typesys.store import Typestore

__all__ = [
    "ANGLE_MIN",
    "COMMAND_MSG_FIELDS",
    "FOOTPRINTS",
    "IMAGE",
    "INFO",
    "LABEL",
    "MESSAGE_TYPES",
    "METADATA_NAME",
    "MIGRATIONS",
    "Migration",
    "OBSTACLES",
    "OBSTACLE_FIELDS",
    "OBSTACLE_MSG_FIELDS",
    "OBS_DYNAMIC",
    "OBS_ID",
    "OBS_KIND",
    "OBS_OBJECT",
    "OBS_SIZE_X",
    "OBS_SIZE_Y",
    "OBS_VISIBLE",
    "OBS_VX",
    "OBS_VY",
    "OBS_X",
    "OBS_Y",
    "OBS_YAW",
    "ObstacleKind",
    "ROBOT",
    "ROBOT_FIELDS",
    "ROBOT_MSG_FIELDS",
    "ROBOT_VX",
    "ROBOT_VY",
    "ROBOT_WZ",
    "ROBOT_X",
    "ROBOT_Y",
    "ROBOT_YAW",
    "SAMPLE_PERIOD_KEY",
    "SCAN",
    "SCAN_FOV_KEY",
    "ESTIMATES_SINCE",
    "SCHEMA_VERSION",
    "TOPIC_RE",
    "Termination",
    "TopicParts",
    "UPGRADES",
    "Version",
    "beam_angles",
    "check_readable",
    "clear_unseen",
    "dependencies",
    "fields",
    "fov_beam_mask",
    "migrate",
    "msg_text",
    "object_rows",
    "parse_scan_fov",
    "parse_topic",
    "register_migration",
    "register_upgrade",
    "ros2msg_schema",
    "topic",
    "typestore",
    "unseen_directions",
]

SCAN = "sensor_msgs/msg/LaserScan"
IMAGE = "sensor_msgs/msg/Image"  # the optional depth images (since 1.1.0)
ROBOT = "vopdata_msgs/msg/RobotState"
OBSTACLES = "vopdata_msgs/msg/ObstacleArray"
INFO = "vopdata_msgs/msg/EpisodeInfo"
LABEL = "vopdata_msgs/msg/SafeVelocityRegion"
FOOTPRINTS = "vopdata_msgs/msg/FootprintArray"  # POLYGON obstacles' vertices (since 1.2.0)
MESSAGE_TYPES = (SCAN, ROBOT, OBSTACLES, INFO, LABEL, IMAGE, FOOTPRINTS)

# -- topics and metadata ---------------------------------------------------------------------

# ``/env_KKKK/KIND``: group 1 the env, group 2 the kind, group 3 a label set's id. An
# ``estimates/ID`` kind (since 1.3.0) holds the obstacle states a label set ID was made from,
# estimated (hindsight tracks), never logged truth.
TOPIC_RE = re.compile(
    r"^/env_(\d+)/(scan|robot|obstacles|info|depth|footprints|label/(.+)|estimates/[^/]+)$"
)
METADATA_NAME = "vopdata"  # the MCAP metadata record holding the version, scenario, geometry


def topic(env: int, kind: str) -> str:
    """The topic of ``kind`` ("scan", "robot", ..., "label/ID") for env ``env``."""
    return f"/env_{env:04d}/{kind}"


class TopicParts(NamedTuple):
    """A parsed vopdata topic: ``topic(env, kind)`` gives it back."""

    env: int
    kind: str  # "scan", "robot", "obstacles", "info", "depth", "footprints", "label/ID" or
    # "estimates/ID"
    label_set: str | None  # the ID of a "label/ID" topic


def parse_topic(topic_name: str) -> TopicParts | None:
    """The parts of a vopdata topic, or None for any other topic."""
    m = TOPIC_RE.match(topic_name)
    return None if m is None else TopicParts(int(m.group(1)), m.group(2), m.group(3))


# -- angles -----------------------------------------------------------------------------------

ANGLE_MIN = float(-np.pi)  # beam 0 and direction 0 point backwards (LaserScan angle_min = -pi)


def beam_angles(n: int) -> np.ndarray:
    """(n,) float64 robot-frame angle (rad, counter-clockwise) of beam or direction ``j``.

    The one layout of scans and labels alike: ``-pi + j * 2*pi / n``.
    """
    return ANGLE_MIN + np.arange(n, dtype=np.float64) * (2.0 * np.pi / n)


# -- field of view and sample period (since 1.2.0) -------------------------------------------

# Metadata keys beside ``geometry`` (ScanGeometry(**json) would reject a new key inside it).
SCAN_FOV_KEY = "scan_fov"  # JSON {"angle_min": rad, "angle_max": rad}: the sector the LiDAR sees
SAMPLE_PERIOD_KEY = "sample_period_ns"  # int ns between consecutive samples of an episode


def fov_beam_mask(angle_min: float, angle_max: float, n: int) -> np.ndarray:
    """(n,) bool: beam/direction ``j`` of ``n`` lies in the sector ``[angle_min, angle_max]``.

    The sector runs counter-clockwise from ``angle_min`` to ``angle_max`` (rad, robot frame; its
    edges, not beam centres). A sector of 2*pi or more covers every beam.
    """
    width = float(angle_max) - float(angle_min)
    if width >= 2.0 * np.pi - 1e-9:
        return np.ones(n, bool)
    rel = np.mod(beam_angles(n) - float(angle_min), 2.0 * np.pi)  # (n,) ccw from the sector start
    inside: np.ndarray = rel <= width + 1e-9
    return inside


def parse_scan_fov(meta: dict[str, Any]) -> tuple[float, float] | None:
    """The ``scan_fov`` sector (angle_min, angle_max) of a shard's metadata, None when absent.

    A shard without the key (every 1.0/1.1 shard, every 360-degree shard) sees every beam.
    """
    text = meta.get(SCAN_FOV_KEY)
    if not text:
        return None
    d = json.loads(text)
    return float(d["angle_min"]), float(d["angle_max"])


def unseen_directions(valid: np.ndarray, directions: int) -> np.ndarray:
    """(..., directions) bool: directions whose nearest beam the LiDAR does not see.

    Args:
        valid: (..., B) per-beam validity (True = inside the field of view).
        directions: d of a label set; direction ``j`` is at ``-pi + j * 2*pi / d`` like beams.
    """
    valid = np.asarray(valid, bool)
    b = valid.shape[-1]
    nearest = np.rint(np.arange(directions) * (b / directions)).astype(np.int64) % b  # (d,)
    return ~valid[..., nearest]


def clear_unseen(regions: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """Regions (n, d, 2) with every unseen direction emptied to (0, 0): unknown is never safe.

    Args:
        regions: (n, d, 2) safe (v_lo, v_hi), m/s, robot frame.
        valid: (n, B) or (B,) per-beam validity of the samples' scans, or None (all seen).

    Returns:
        ``regions`` itself when ``valid`` is None, else a float32 copy.
    """
    if valid is None:
        return regions
    out = np.array(regions, dtype=np.float32)
    unseen = np.broadcast_to(unseen_directions(valid, out.shape[1]), out.shape[:2])  # (n, d)
    out[unseen] = 0.0  # both bounds
    return out


# -- column layouts ---------------------------------------------------------------------------


class ObstacleKind(IntEnum):
    """Shape kind of an obstacle, as stored in ``vopdata_msgs/msg/Obstacle.kind``."""

    CIRCLE = 0  # size_x = size_y = diameter
    BOX = 1  # size_x, size_y = full side lengths along the box's own x/y
    SEGMENT = 2  # a wall of zero thickness: centre, yaw along the wall, size_x = length
    # A convex polygon (since 1.2.0): its vertices on the footprints topic; x, y a point inside,
    # size_x = size_y = the diameter of the circle about (x, y) that holds it.
    POLYGON = 3


class Termination(IntEnum):
    """Why an episode ended, on the last step of the episode (NONE on every other step)."""

    NONE = 0
    GOAL = 1
    COLLISION = 2
    TIMEOUT = 3


# Column layout of an obstacle row, shape (..., M, OBSTACLE_FIELDS); an all-NaN row is absent.
OBS_ID, OBS_KIND, OBS_X, OBS_Y, OBS_YAW, OBS_SIZE_X, OBS_SIZE_Y = range(7)
OBS_VX, OBS_VY, OBS_DYNAMIC, OBS_VISIBLE = range(7, 11)
# The id of the object the row is a part of (since 1.3.0): its object's first row's id, so a
# one-piece obstacle has OBS_OBJECT == OBS_ID and a mesh's POLYGON pieces share one. A producer
# may leave it NaN for "its own object"; the shard writer then stores the row's id.
OBS_OBJECT = 11
OBSTACLE_FIELDS = 12
# Column -> field of ``vopdata_msgs/msg/Obstacle``, for the shard writer and reader alike.
OBSTACLE_MSG_FIELDS = {
    OBS_ID: "id", OBS_KIND: "kind", OBS_X: "x", OBS_Y: "y", OBS_YAW: "yaw",
    OBS_SIZE_X: "size_x", OBS_SIZE_Y: "size_y", OBS_VX: "vx", OBS_VY: "vy",
    OBS_DYNAMIC: "dynamic", OBS_VISIBLE: "visible_fraction", OBS_OBJECT: "object_id",
}  # fmt: skip


def object_rows(obstacles: np.ndarray) -> np.ndarray:
    """(..., M) int64: per row, the index along M of its object's first row (its own index for
    a one-piece obstacle, ``OBS_OBJECT`` equal to ``OBS_ID`` or NaN); -1 for absent rows and
    for rows whose object is not a present row of their message.

    Args:
        obstacles: (..., M, OBSTACLE_FIELDS) rows of one message per leading index.
    """
    ob = np.asarray(obstacles)
    m_rows = ob.shape[-2]
    flat = ob.reshape(int(np.prod(ob.shape[:-2])), m_rows, ob.shape[-1])  # (n, M, F)
    present = ~np.isnan(flat[..., OBS_X])
    ids, objs = flat[..., OBS_ID], flat[..., OBS_OBJECT]
    own = present & ((objs == ids) | np.isnan(objs))
    out = np.where(own, np.arange(m_rows)[None, :], -1).astype(np.int64)  # (n, M)
    todo = present & ~own  # rows naming another row as their object
    if todo.any():
        # One sorted key per present row, (sample << 32) | id, looked up for each object id.
        n_idx = np.broadcast_to(np.arange(flat.shape[0])[:, None], present.shape)
        cand = present & np.isfinite(ids)
        keys = (n_idx[cand].astype(np.int64) << 32) | ids[cand].astype(np.int64)
        rows = np.broadcast_to(np.arange(m_rows)[None, :], present.shape)[cand]
        order = np.lexsort((rows, keys))  # by key, the first row of an id first
        keys, rows = keys[order], rows[order]
        q = (n_idx[todo].astype(np.int64) << 32) | objs[todo].astype(np.int64)
        pos = np.minimum(np.searchsorted(keys, q), max(len(keys) - 1, 0))
        found = (keys[pos] == q) if len(keys) else np.zeros(len(q), bool)
        out[todo] = np.where(found, rows[pos] if len(keys) else -1, -1)
    return out.reshape(ob.shape[:-1])


# Column layout of a robot state row: world-frame pose and world-frame velocity.
ROBOT_X, ROBOT_Y, ROBOT_YAW, ROBOT_VX, ROBOT_VY, ROBOT_WZ = range(6)
ROBOT_FIELDS = 6
# RobotState message fields of the ROBOT_* columns, and of the command's (vx, vy, wz).
ROBOT_MSG_FIELDS = ("x", "y", "yaw", "vx", "vy", "wz")
COMMAND_MSG_FIELDS = ("cmd_vx", "cmd_vy", "cmd_wz")


_SEPARATOR = "=" * 80
_PRIMITIVES = {
    "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32",
    "int64", "uint64", "float32", "float64", "string",
}  # fmt: skip


@dataclass(frozen=True, order=True)
class Version:
    """A semantic version ``major.minor.patch``."""

    major: int
    minor: int
    patch: int

    @classmethod
    def parse(cls, text: str) -> Version:
        m = re.fullmatch(r"(\d+)\.(\d+)\.(\d+)", text.strip())
        if not m:
            raise SchemaVersionError(
                f"schema version {text!r} is not of the form MAJOR.MINOR.PATCH"
            )
        return cls(*(int(g) for g in m.groups()))

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


SCHEMA_VERSION = Version.parse(
    resources.files("vopdata.schema_files").joinpath("VERSION").read_text(encoding="utf-8")
)
ESTIMATES_SINCE = Version(1, 3, 0)  # the first schema with the ``estimates/ID`` topic kind


def _msg_path(msgtype: str) -> Traversable:
    pkg, _, name = msgtype.split("/")
    root = resources.files("vopdata.schema_files")
    if pkg == "vopdata_msgs":
        return root.joinpath(pkg, "msg", f"{name}.msg")
    return root.joinpath("ros2", pkg, "msg", f"{name}.msg")


@functools.cache
def msg_text(msgtype: str) -> str:
    """The ``.msg`` definition text of ``pkg/msg/Name``, as shipped in ``schema/``."""
    text: str = _msg_path(msgtype).read_text(encoding="utf-8")
    return text


def _full_name(pkg: str, typ: str) -> str:
    # Inside a .msg, ``Header`` and ``pkg/Type`` both occur; normalise to ``pkg/msg/Type``.
    if "/" not in typ:
        return f"{pkg}/msg/{typ}" if typ != "Header" else "std_msgs/msg/Header"
    a, b = typ.split("/", 1)
    return typ if b.startswith("msg/") else f"{a}/msg/{b}"


_SINCE = re.compile(r"#\s*since (\d+\.\d+\.\d+)")


def fields(msgtype: str, version: Version | None = None) -> list[tuple[str, str]]:
    """The (type, name) pairs of a message definition, constants and comments dropped.

    Types are normalised: nested types to ``pkg/msg/Type``, arrays keep their ``[]``/``[N]``.

    Args:
        msgtype: ``pkg/msg/Name``.
        version: the definition as written under this schema version: a field whose line ends
            in ``# since X.Y.Z`` with X.Y.Z newer than it is left out (minor versions only
            append fields). None: the current definition.
    """
    pkg = msgtype.split("/")[0]
    out = []
    for raw in msg_text(msgtype).splitlines():
        line, _, comment = raw.partition("#")
        line = line.strip()
        if not line or "=" in line:
            continue
        since = _SINCE.match("#" + comment) if comment else None
        if version is not None and since and Version.parse(since.group(1)) > version:
            continue
        typ, name = line.split()[:2]
        match = re.fullmatch(r"([\w/]+)(\[\d*\])?", typ)
        assert match is not None, f"{msgtype}: unparsable field type {typ!r}"  # shipped .msg files
        base, arr = match.groups()
        if base not in _PRIMITIVES:
            base = _full_name(pkg, base)
        out.append((base + (arr or ""), name))
    return out


def dependencies(msgtype: str) -> list[str]:
    """Every nested message type ``msgtype`` depends on, depth first, without repeats."""
    seen: list[str] = []

    def walk(t: str) -> None:
        for typ, _ in fields(t):
            base = typ.split("[")[0]
            if base not in _PRIMITIVES and base not in seen:
                seen.append(base)
                walk(base)

    walk(msgtype)
    return seen


@functools.cache
def ros2msg_schema(msgtype: str) -> str:
    """The MCAP ``ros2msg`` schema text: the definition, then each dependency after a line of 80 '='."""
    parts = [msg_text(msgtype).rstrip("\n")]
    for dep in dependencies(msgtype):
        pkg, _, name = dep.split("/")
        parts.append(f"{_SEPARATOR}\nMSG: {pkg}/{name}\n{msg_text(dep).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


@functools.cache
def typestore() -> Typestore:
    """A ``rosbags`` typestore (ROS 2 Humble) with the ``vopdata_msgs`` types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for t in MESSAGE_TYPES + tuple(d for m in MESSAGE_TYPES for d in dependencies(m)):
        if t.startswith("vopdata_msgs/"):
            types.update(get_types_from_msg(msg_text(t), t))
    store.register(types)
    return store


# --- versions and migrations -----------------------------------------------------------------

# A migration maps decoded columns written under an older major version to the current layout.
# Keys are the major version it migrates *from*; it returns columns of ``key + 1``.0.0, which
# the upgrades below then bring to the current minor.
Migration = Callable[[dict[str, Any]], dict[str, Any]]
MIGRATIONS: dict[int, Migration] = {}


def register_migration(from_major: int) -> Callable[[Migration], Migration]:
    """Decorator registering a column migration from ``from_major`` to ``from_major + 1``."""

    def deco(fn: Migration) -> Migration:
        MIGRATIONS[from_major] = fn
        return fn

    return deco


def check_readable(version: Version, source: str) -> None:
    """Refuse a shard whose major version is newer than ours, or older without a migration path.

    Raises:
        SchemaVersionError: one line naming both versions and the fix.
    """
    if version.major > SCHEMA_VERSION.major:
        raise SchemaVersionError(
            f"{source}: written with schema {version}, newer than this vopdata's schema "
            f"{SCHEMA_VERSION}; upgrade vopdata to read it"
        )
    missing = [m for m in range(version.major, SCHEMA_VERSION.major) if m not in MIGRATIONS]
    if missing:
        raise SchemaVersionError(
            f"{source}: written with schema {version}, and no migration to schema "
            f"{SCHEMA_VERSION} exists (missing from major {missing[0]}); re-collect the data or "
            "register one with vopdata.schema.register_migration"
        )


# An upgrade fills in, for a shard written before minor version ``since`` of the current major,
# the decoded columns of the fields ``since`` added (its messages decode without them).
UPGRADES: dict[Version, Migration] = {}


def register_upgrade(since: str) -> Callable[[Migration], Migration]:
    """Decorator registering the column upgrade of shards older than version ``since``."""

    def deco(fn: Migration) -> Migration:
        UPGRADES[Version.parse(since)] = fn
        return fn

    return deco


def migrate(columns: dict[str, Any], version: Version) -> dict[str, Any]:
    """Apply the registered migrations from ``version.major`` up to the current major, then
    the upgrades of every minor version newer than ``version``, oldest first."""
    for major in range(version.major, SCHEMA_VERSION.major):
        columns = MIGRATIONS[major](columns)
    for since in sorted(UPGRADES):
        if version < since <= SCHEMA_VERSION:
            columns = UPGRADES[since](columns)
    return columns


@register_upgrade("1.3.0")
def _one_object_per_row(columns: dict[str, Any]) -> dict[str, Any]:
    """Before 1.3.0 no row named its object: each row (a mesh's piece too) is its own."""
    if "obstacles" not in columns:
        return columns
    ob = np.array(columns["obstacles"])  # a copy: cached columns may be read-only
    ob[..., OBS_OBJECT] = ob[..., OBS_ID]  # NaN stays NaN on absent rows
    return dict(columns, obstacles=ob)
