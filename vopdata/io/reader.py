"""The fast columnar training path: shards -> :class:`~vopdata.records.SampleArrays`.

A shard's messages are grouped by (schema, payload size); each group decodes as strided columns
of one (n, L) byte array (:mod:`vopdata.io.cdr`). Decoded shards are cached as ``.npy`` files keyed
by the shard's sha256, memory-mapped on the next load; MCAP stays the source of truth.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vopdata import schema
from vopdata.errors import (
    CdrError,
    ConfigError,
    DamagedDataError,
    DamagedShardError,
    DatasetError,
    SchemaVersionError,
    ShardError,
)
from vopdata.io import cdr
from vopdata.io.dataset import MANIFEST, list_shards, read_manifest, sha256_file
from vopdata.io.footprints import align_footprints
from vopdata.io.mcapraw import RawMessages, gather_rows
from vopdata.io.shard import open_raw
from vopdata.records import DepthGeometry, LabelMeta, SampleArrays, ScanGeometry, ShardDamage
from vopdata.schema import (
    COMMAND_MSG_FIELDS,
    METADATA_NAME,
    OBSTACLE_FIELDS,
    OBSTACLE_MSG_FIELDS,
    ROBOT_FIELDS,
    ROBOT_MSG_FIELDS,
    parse_topic,
)

__all__ = [
    "CACHE_VERSION",
    "ShardColumns",
    "ShardEstimates",
    "cache_dir",
    "cache_enabled",
    "cache_entries",
    "damage_message",
    "damage_summary",
    "decode_messages",
    "decode_estimates",
    "decode_shard",
    "history_indices",
    "load_samples",
    "load_shard",
    "read_estimates",
]

# load_samples' paths: one shard or folder, or several.
_Paths = str | os.PathLike[str] | Iterable[str | os.PathLike[str]]

CACHE_VERSION = 4  # 3: scan_fov and sample_period_ns (schema 1.2.0); 4: OBS_OBJECT (1.3.0)


@dataclass(frozen=True)
class ShardColumns:
    """One shard decoded: per-sample columns (sorted by env, time) and label sets."""

    arrays: dict[str, np.ndarray]
    label_meta: dict[str, LabelMeta] = field(default_factory=dict)
    scenario_names: tuple[str, ...] = ()
    geometry: ScanGeometry = ScanGeometry()
    has_obstacles: bool = True
    damage: str | None = None
    schema_version: str = str(schema.SCHEMA_VERSION)  # as written in the shard
    topics: tuple[str, ...] = ()
    depth_geometry: DepthGeometry | None = None  # set when the shard has depth images
    scan_fov: tuple[float, float] | None = None  # the seen sector (1.2.0); None: all beams
    sample_period_ns: int | None = None  # as the metadata records it (1.2.0); None: not recorded


def decode_messages(
    raw: RawMessages, msgtype: str, rows: np.ndarray, version: schema.Version | None = None
) -> dict[str, np.ndarray]:
    """Decode messages ``rows`` (indices into ``raw``) of one type into columns.

    ``version``: the shard's schema version; an older one's messages lack the fields added
    since (``# since`` in the ``.msg``), which are then absent from the columns.

    Rows are grouped by payload size; each group decodes vectorised, and rows whose lengths
    differ from their group's first row are re-grouped under their own layout.

    Returns:
        columns: name -> array with first axis len(rows); sequences of differing lengths across
        rows are NaN/zero padded to the longest.
    """
    out: dict[str, np.ndarray] = {}
    lengths = raw.length[rows]
    results = []  # (positions within rows, columns)
    for size in np.unique(lengths).tolist():
        todo = np.flatnonzero(lengths == size)
        while todo.size:
            try:
                layout = cdr.layout_of_message(msgtype, raw.payload(rows[todo[0]]), version)
            except CdrError as exc:  # its chunk passed its CRC: damage outside chunks
                raise ShardError(f"{raw.path}: a {msgtype} message is malformed ({exc}); the "
                                 "shard is damaged: re-collect it") from None  # fmt: skip
            cols, ok = cdr.decode_rows(layout, raw.buffer, raw.start[rows[todo]], gather_rows)
            if not ok[0]:  # its own layout does not fit it: no progress, and so no end
                raise ShardError(f"{raw.path}: a {msgtype} message is malformed; the shard is "
                                 "damaged: re-collect it")  # fmt: skip
            if ok.all():
                results.append((todo, cols))
                break
            results.append((todo[ok], {k: v[ok] for k, v in cols.items()}))
            todo = todo[~ok]
    n = len(rows)
    if len(results) == 1 and len(results[0][0]) == n:  # one layout: columns are already right
        pos, cols = results[0]
        if np.array_equal(pos, np.arange(n)):
            return cols
    names = {k for _, cols in results for k in cols}
    for name in names:
        parts = [(p, c[name]) for p, c in results if name in c]
        width = max(c.shape[1] if c.ndim > 1 else 0 for _, c in parts)
        dt = parts[0][1].dtype
        fill = np.nan if dt.kind == "f" else 0
        shape = (n,) if width == 0 and parts[0][1].ndim == 1 else (n, width)
        col = np.full(shape, fill, dtype=dt if dt.kind != "S" else object)
        for p, c in parts:
            if c.ndim == 1:
                col[p] = c
            else:
                col[p, : c.shape[1]] = c
        out[name] = col
    return out


def decode_shard(path: str | os.PathLike[str], raw: RawMessages | None = None) -> ShardColumns:
    """Decode a shard into per-sample columns (the slow-to-build half of :func:`load_samples`).

    Args:
        path: the shard.
        raw: the shard already scanned by :func:`~vopdata.io.open_raw`, so callers that need
            both the raw messages and the columns read the file once.
    """
    path = Path(path)
    raw = open_raw(path) if raw is None else raw
    meta = raw.metadata[METADATA_NAME]
    version = schema.Version.parse(meta["schema_version"])
    # An older minor's messages are laid out as its version defined them (``# since``); an
    # older major's layout is its migration's business (MIGRATIONS map decoded columns).
    older_minor = version.major == schema.SCHEMA_VERSION.major and version < schema.SCHEMA_VERSION
    written = version if older_minor else None
    if version > schema.SCHEMA_VERSION:
        _check_newer_minor(path, raw, version)
    geometry = ScanGeometry(**json.loads(meta.get("geometry", "{}") or "{}"))
    try:
        scan_fov = schema.parse_scan_fov(meta)
        period_text = meta.get(schema.SAMPLE_PERIOD_KEY)
        period = int(period_text) if period_text else None
    except (ValueError, KeyError, TypeError) as exc:
        raise ShardError(f"{path}: unreadable scan_fov or sample_period_ns metadata ({exc}); "
                         "re-collect this shard") from None  # fmt: skip
    env_of = np.full(65536, -1, dtype=np.int64)
    kind_of: dict[int, str] = {}
    for cid, ch in raw.channels.items():
        if t := parse_topic(ch.topic):
            env_of[cid] = t.env
            kind_of[cid] = t.kind
    msg_env = env_of[raw.channel]
    by_kind: dict[str, np.ndarray] = {}
    kind_code = np.full(65536, -1, dtype=np.int64)
    kinds = sorted(set(kind_of.values()))
    for i, k in enumerate(kinds):
        for cid, kk in kind_of.items():
            if kk == k:
                kind_code[cid] = i
    msg_kind = kind_code[raw.channel]
    for i, k in enumerate(kinds):
        rows = np.flatnonzero(msg_kind == i)
        by_kind[k] = rows[np.lexsort((raw.log_time_ns[rows], msg_env[rows]))]
    if "scan" not in by_kind or len(by_kind["scan"]) == 0:
        if raw.damage:
            raise DamagedShardError(f"{path}: no complete chunk with scans survives "
                                    f"({raw.damage}); re-collect this shard", raw.damage)  # fmt: skip
        raise ShardError(f"{path}: no /env_*/scan messages; a shard needs LiDAR scans")
    scan_rows = by_kind["scan"]
    damage = raw.damage
    if damage:
        scan_rows, damage = _complete_samples(path, raw, by_kind, msg_env, scan_rows)
    env = msg_env[scan_rows]
    t = raw.log_time_ns[scan_rows]
    n = len(scan_rows)
    sc = decode_messages(raw, schema.SCAN, scan_rows, written)
    arrays: dict[str, np.ndarray] = {
        "time_ns": t.astype(np.int64),
        "env": env.astype(np.int32),
        "scans": sc["ranges"].astype(np.float32),
    }

    def match(kind: str) -> tuple[np.ndarray, np.ndarray]:
        rows = by_kind.get(kind, np.empty(0, np.int64))
        if len(rows) == n and np.array_equal(msg_env[rows], env):
            if np.array_equal(raw.log_time_ns[rows], t):
                return rows, np.arange(n)
        return _join(path, env, t, msg_env[rows], raw.log_time_ns[rows], rows)

    rows, at = match("robot")
    robot = np.full((n, ROBOT_FIELDS), np.nan, np.float32)
    command = np.full((n, 3), np.nan, np.float32)
    if len(rows):
        rc = decode_messages(raw, schema.ROBOT, rows, written)
        robot[at] = np.stack([rc[k] for k in ROBOT_MSG_FIELDS], axis=1)
        command[at] = np.stack([rc[k] for k in COMMAND_MSG_FIELDS], axis=1)
    arrays["robot"], arrays["command"] = robot, command

    rows, at = match("info")
    episode = np.zeros(n, np.int64)
    step = np.full(n, -1, np.int64)
    level = np.zeros(n, np.int8)
    goal = np.full((n, 2), np.nan, np.float32)
    collision = np.zeros(n, bool)
    termination = np.zeros(n, np.int8)
    scen_index = np.zeros(n, np.int16)
    names: tuple[str, ...] = (meta.get("scenario", ""),)
    if len(rows):
        ic = decode_messages(raw, schema.INFO, rows, written)
        episode[at] = ic["episode_id"].astype(np.int64)
        step[at] = ic["step"]
        level[at] = ic["curriculum_level"]
        goal[at] = np.stack([ic["goal_x"], ic["goal_y"]], axis=1)
        collision[at] = ic["collision"].astype(bool)
        termination[at] = ic["termination"]
        uniq, inv = np.unique(ic["scenario"], return_inverse=True)  # decode only distinct names
        names = tuple(_s(u) for u in uniq.tolist())
        scen_index[at] = inv
    missing = step < 0
    if missing.any():  # no episode info: one episode per env, steps counted from its start
        step[missing] = _rank_within(env[missing])
    arrays.update(
        episode=episode, step=step.astype(np.int32), curriculum_level=level, goal=goal,
        collision=collision, termination=termination, scenario=scen_index,
    )  # fmt: skip

    has_obstacles = "obstacles" in by_kind
    if has_obstacles:
        rows, at = match("obstacles")
        oc = decode_messages(raw, schema.OBSTACLES, rows, written)
        m = oc["obstacles.x"].shape[1] if "obstacles.x" in oc else 0
        full = _covers_all(at, n)
        obs = np.empty((n, m, OBSTACLE_FIELDS), np.float32)
        if not (full and m):
            obs.fill(np.nan)
        if m:
            count = oc["obstacles#len"].astype(np.int64)
            valid = np.arange(m)[None, :] < count[:, None]  # (n_msgs, m)
            for col, name in OBSTACLE_MSG_FIELDS.items():
                if f"obstacles.{name}" not in oc:  # a field added since (filled by migrate)
                    obs[:, :, col] = np.nan
                    continue
                v = oc[f"obstacles.{name}"].astype(np.float32)
                obs[at, :, col] = np.where(valid, v, np.nan)
        arrays["obstacles"] = obs
        if "footprints" in by_kind:  # POLYGON rows' vertices (since 1.2.0)
            rows, at = match("footprints")
            fc = decode_messages(raw, schema.FOOTPRINTS, rows, written)
            arrays["footprints"] = align_footprints(path, fc, at, obs)

    depth_geometry = None
    if "depth" in by_kind:
        depth_geometry, arrays["depth"] = _decode_depth(path, raw, meta, match("depth"), n)

    label_meta: dict[str, LabelMeta] = {}
    for kind in kinds:
        if not kind.startswith("label/"):
            continue
        set_id = kind.split("/", 1)[1]
        rows, at = match(kind)
        if len(rows) == 0:  # its messages were all in a lost chunk
            continue
        lc = decode_messages(raw, schema.LABEL, rows, written)
        d = lc["v_lo"].shape[1]
        if _covers_all(at, n):
            lab = np.stack([lc["v_lo"], lc["v_hi"]], axis=-1)  # (n, d, 2)
        else:
            lab = np.full((n, d, 2), np.nan, np.float32)
            lab[at, :, 0] = lc["v_lo"]
            lab[at, :, 1] = lc["v_hi"]
        arrays[f"label/{set_id}"] = lab
        label_meta[set_id] = LabelMeta(
            config_id=set_id,
            directions=int(d),
            v_max=float(lc["v_max"][0]),
            horizon=float(lc["horizon"][0]),
            robot_radius=float(lc["robot_radius"][0]),
            box_model=_s(lc["box_model"][0]),
        )
    if version < schema.SCHEMA_VERSION:
        arrays = schema.migrate(arrays, version)
    topics = tuple(sorted(ch.topic for ch in raw.channels.values()))
    return ShardColumns(arrays, label_meta, names, geometry, has_obstacles, damage,
                        meta["schema_version"], topics, depth_geometry, scan_fov,
                        period)  # fmt: skip


def _check_newer_minor(path: Path, raw: RawMessages, version: schema.Version) -> None:
    """Refuse a newer minor's shard whose vopdata messages differ from the ones we decode.

    A newer minor may add fields; one appended to a nested message (``Obstacle``) moves the
    bytes of every element after the first, so such a shard cannot be read with our layout.
    """
    for sc in raw.schemas.values():
        if sc.name in schema.MESSAGE_TYPES and sc.name.startswith("vopdata_msgs/"):
            if sc.data.decode("utf-8", "replace") != schema.ros2msg_schema(sc.name):
                raise SchemaVersionError(
                    f"{path}: written with schema {version}, whose {sc.name} differs from this "
                    f"vopdata's schema {schema.SCHEMA_VERSION}; upgrade vopdata to read it"
                )


def _complete_samples(
    path: Path,
    raw: RawMessages,
    by_kind: dict[str, np.ndarray],
    msg_env: np.ndarray,
    scan_rows: np.ndarray,
) -> tuple[np.ndarray, str | None]:
    """The scans of a damaged shard whose every per-sample message survived, and the damage.

    A chunk boundary may fall between one instant's scan and its robot, obstacle or episode
    messages; a sample that lost one of them would be filled in with made-up values (episode 0,
    no obstacles), so it is dropped and counted. Labels may be missing: that is "unlabelled".
    Every writer records robot and episode messages with each scan (ShardWriter.write_step), so
    a damaged shard without any has lost them too.
    """
    env, t = msg_env[scan_rows], raw.log_time_ns[scan_rows]
    keep = np.ones(len(scan_rows), bool)
    for kind in ("robot", "info", "obstacles", "depth"):
        if kind in by_kind or kind in ("robot", "info"):
            rows = by_kind.get(kind, np.empty(0, np.int64))
            _, at = _join(path, env, t, msg_env[rows], raw.log_time_ns[rows], rows)
            keep &= np.isin(np.arange(len(scan_rows)), at)
    dropped = int((~keep).sum())
    if dropped == len(scan_rows):
        raise ShardError(f"{path}: no complete sample survives ({raw.damage}); re-collect "
                         "this shard")  # fmt: skip
    if dropped:
        return scan_rows[keep], f"{raw.damage}; {dropped} incomplete samples dropped"
    return scan_rows, raw.damage


def _decode_depth(
    path: Path,
    raw: RawMessages,
    meta: dict[str, str],
    matched: tuple[np.ndarray, np.ndarray],
    n: int,
) -> tuple[DepthGeometry, np.ndarray]:
    """The depth camera and its images (n, rows, cols) float32, NaN for samples without one."""
    if not meta.get("depth_geometry"):
        raise ShardError(f"{path}: depth images without a depth_geometry in the vopdata "
                         "metadata; re-collect this shard")  # fmt: skip
    g = DepthGeometry(**json.loads(meta["depth_geometry"]))
    rows, at = matched
    out = np.full((n, g.rows, g.cols), np.nan, np.float32)
    if len(rows):
        dc = decode_messages(raw, schema.IMAGE, rows)
        shape_ok = (dc["height"] == g.rows) & (dc["width"] == g.cols)
        if not shape_ok.all() or dc["data"].shape[1] != 4 * g.rows * g.cols:
            raise ShardError(f"{path}: a depth image's size differs from its depth_geometry "
                             f"({g.rows} x {g.cols}); re-collect this shard")  # fmt: skip
        if not all(_s(e) == "32FC1" for e in np.unique(dc["encoding"]).tolist()):
            raise ShardError(f"{path}: depth images must be 32FC1; re-collect this shard")
        data = np.ascontiguousarray(dc["data"], np.uint8).view("<f4")  # (m, rows * cols)
        out[at] = data.reshape(-1, g.rows, g.cols)
    return g, out


def _covers_all(at: np.ndarray, n: int) -> bool:
    """Whether matched positions ``at`` are exactly 0..n-1 in order (every sample, aligned)."""
    return len(at) == n and bool((at == np.arange(n)).all())


def _s(v: object) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _rank_within(keys: np.ndarray) -> np.ndarray:
    """0, 1, 2, ... within each run of equal (sorted) keys."""
    n = len(keys)
    if n == 0:
        return np.zeros(0, np.int64)
    starts = np.r_[True, keys[1:] != keys[:-1]]
    first = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
    return np.arange(n) - first


def _join(
    path: Path | None,  # for the message only (RawMessages.path)
    env: np.ndarray,
    t: np.ndarray,
    env_k: np.ndarray,
    t_k: np.ndarray,
    rows_k: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Rows of kind k matching samples (env, t) exactly: (kind rows, sample positions)."""
    if len(rows_k) == 0:
        return rows_k, np.empty(0, np.int64)
    t0 = min(int(t.min()), int(t_k.min()))
    key = (env.astype(np.int64) << 44) | (t - t0)
    key_k = (env_k.astype(np.int64) << 44) | (t_k - t0)
    if max(int(t.max()), int(t_k.max())) - t0 >= 1 << 44:
        # The join packs (env, time) into one int64 key, leaving 44 bits (4.8 hours) for time.
        raise ShardError(
            f"{path}: spans more than 4.8 hours of log time, more than one shard may hold; "
            "write it as several shards (a new shard every few minutes of data)"
        )
    pos = np.searchsorted(key, key_k)
    pos_c = np.minimum(pos, len(key) - 1)
    hit = key[pos_c] == key_k
    return rows_k[hit], pos_c[hit]


# --- cache -------------------------------------------------------------------------------------


def cache_dir(path: Path) -> Path:
    """Where a shard's decoded arrays are cached: ``$VOPDATA_CACHE_DIR``, else
    ``.vopdata-cache/`` beside the shard."""
    root = os.environ.get("VOPDATA_CACHE_DIR")
    return Path(root) if root else Path(path).parent / ".vopdata-cache"


def cache_enabled() -> bool:
    """False when ``VOPDATA_CACHE`` is ``off`` (or 0, no, false): then every read decodes."""
    return os.environ.get("VOPDATA_CACHE", "on").strip().lower() not in {"off", "0", "no", "false"}


def cache_entries(path: str | os.PathLike[str]) -> list[Path]:
    """The cache folders of one shard (every version and sha256 the cache has seen)."""
    path = Path(path)
    root = cache_dir(path)
    return sorted(p for p in root.glob(f"{path.stem}-*") if p.is_dir()) if root.is_dir() else []


def load_shard(
    path: str | os.PathLike[str], *, cache: bool = True, digest: str | None = None
) -> ShardColumns:
    """Decode a shard, through the cache when possible (rebuilt when the shard's sha256 changes).

    A remote URL is first fetched into the capped local cache (:func:`vopdata.io.remote.fetch`).

    Args:
        path: the shard (a path or URL).
        cache: use and fill the decoded-shard cache.
        digest: the shard's sha256 when the caller has already computed it.
    """
    from vopdata.io import remote

    path = remote.fetch(str(path)) if remote.is_remote(path) else Path(remote.localize(path))
    if not cache or not cache_enabled():
        return decode_shard(path)
    digest = digest or sha256_file(path)
    entry = cache_dir(path) / f"{path.stem}-{digest[:20]}-v{CACHE_VERSION}"
    info_file = entry / "info.json"
    if info_file.is_file():
        info = json.loads(info_file.read_text())
        # The cache may have been built by a newer vopdata; refuse exactly as the shard would be.
        schema.check_readable(schema.Version.parse(info["schema_version"]), str(path))
        arrays = {k: np.load(entry / f"{i}.npy", mmap_mode="r") for i, k in enumerate(info["keys"])}
        return ShardColumns(
            arrays,
            {k: LabelMeta(**v) for k, v in info["label_meta"].items()},
            tuple(info["scenario_names"]),
            ScanGeometry(**info["geometry"]),
            info["has_obstacles"],
            info["damage"],
            info["schema_version"],
            tuple(info["topics"]),
            DepthGeometry(**info["depth_geometry"]) if info.get("depth_geometry") else None,
            tuple(info["scan_fov"]) if info.get("scan_fov") else None,
            info.get("sample_period_ns"),
        )
    cols = decode_shard(path)
    if cols.damage is None:
        _write_cache(entry, cols)
    return cols


def _write_cache(entry: Path, cols: ShardColumns) -> None:
    from dataclasses import asdict

    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=entry.name + ".", dir=entry.parent))
    except OSError:
        return  # a read-only dataset is simply not cached
    keys = list(cols.arrays)
    for i, k in enumerate(keys):
        np.save(tmp / f"{i}.npy", np.ascontiguousarray(cols.arrays[k]))
    info = {
        "keys": keys,
        "label_meta": {k: asdict(v) for k, v in cols.label_meta.items()},
        "scenario_names": list(cols.scenario_names),
        "geometry": asdict(cols.geometry),
        "has_obstacles": cols.has_obstacles,
        "damage": cols.damage,
        "schema_version": cols.schema_version,
        "topics": list(cols.topics),
        "depth_geometry": asdict(cols.depth_geometry) if cols.depth_geometry else None,
        "scan_fov": list(cols.scan_fov) if cols.scan_fov else None,
        "sample_period_ns": cols.sample_period_ns,
    }
    (tmp / "info.json").write_text(json.dumps(info))
    try:
        os.replace(tmp, entry)
    except OSError:  # another process won the race
        shutil.rmtree(tmp, ignore_errors=True)


# --- samples -----------------------------------------------------------------------------------


_MANIFEST_ENTRIES: dict[tuple[object, ...], dict[str, dict[str, Any]]] = {}


def _manifest_entries(folder: str | Path) -> dict[str, dict[str, Any]]:
    """Shard name -> manifest entry of a folder, parsed once per manifest version.

    The streaming loader calls :func:`load_samples` once per shard: without this, each call
    would parse a 10,000-shard manifest again and search it linearly.
    """
    from vopdata.io import remote

    if remote.is_remote(folder):
        key: tuple[object, ...] = (str(folder),)  # a remote manifest is read once per process
    else:
        f = Path(folder) / MANIFEST
        st = f.stat() if f.is_file() else None
        key = (str(folder), st.st_mtime_ns, st.st_size) if st else (str(folder), None, None)
    if key not in _MANIFEST_ENTRIES:
        if len(_MANIFEST_ENTRIES) >= 16:
            _MANIFEST_ENTRIES.clear()
        m = read_manifest(folder) or {}
        _MANIFEST_ENTRIES[key] = {s["path"]: s for s in m.get("shards", [])}
    return _MANIFEST_ENTRIES[key]


def _load_checked(
    files: Sequence[Path | str], *, cache: bool, skip_damaged: bool = False
) -> tuple[list[ShardColumns | None], list[ShardDamage]]:
    """Each shard decoded (None where nothing survives), and the damage found on the way.

    A damaged manifest is refused; with ``skip_damaged`` the shards are read without it (their
    own chunk checks still apply, the sha256 comparison does not).
    """
    from vopdata.io import remote

    manifests: dict[str | Path, dict[str, dict[str, Any]]] = {}
    parts: list[ShardColumns | None] = []
    damage: list[ShardDamage] = []
    for given in files:
        src = str(given)  # as given: a path, or a URL whose local copy f becomes
        folder: str | Path
        if remote.is_remote(given):  # compared with its folder's manifest like a local shard
            folder, name, f = remote.url_parent(src), remote.url_name(src), remote.fetch(src)
        else:
            f = Path(remote.localize(given))
            folder, name = f.parent, f.name
        if folder not in manifests:
            try:
                manifests[folder] = _manifest_entries(folder)
            except DatasetError as exc:
                if not skip_damaged:
                    raise DamagedDataError(f"{exc}; or pass --skip-damaged to read the shards "
                                           "without it") from None  # fmt: skip
                manifests[folder] = {}
        entry = manifests[folder].get(name)
        expected = entry.get("samples") if entry else None
        digest = sha256_file(f) if entry or (cache and cache_enabled()) else None
        try:
            cols = load_shard(f, cache=cache, digest=digest)
        except DamagedShardError as exc:
            parts.append(None)
            damage.append(ShardDamage(src, exc.damage, 0, expected))
            continue
        parts.append(cols)
        n = int(cols.arrays["scans"].shape[0])
        if cols.damage:
            damage.append(ShardDamage(src, cols.damage, n, expected))
        elif entry and entry.get("sha256") and digest != entry["sha256"]:
            damage.append(ShardDamage(src, f"sha256 differs from {MANIFEST}", n, expected))
    return parts, damage


def _names(paths: _Paths) -> str:
    """Paths for a message: one path as it is, several joined (never a list repr)."""
    if isinstance(paths, (str, os.PathLike)):
        return str(paths)
    names = [str(p) for p in paths]
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def damage_message(damage: Sequence[ShardDamage]) -> str:
    """One line naming each damaged shard, and what to do."""
    names = "; ".join(f"{Path(d.path).name} ({d.reason})" for d in damage)
    folder = Path(damage[0].path).parent
    return (f"{len(damage)} damaged shard{'s' if len(damage) > 1 else ''}: {names}; run "
            f"`vopdata validate {folder}` and re-collect {'them' if len(damage) > 1 else 'it'}, "
            "or pass --skip-damaged to use only the readable part")  # fmt: skip


def damage_summary(damage: Sequence[ShardDamage]) -> str:
    """What ``skip_damaged`` left out, for the verbs to print."""
    lost = [d.samples_lost for d in damage]
    known = sum(x for x in lost if x is not None)
    unknown = sum(1 for x in lost if x is None)
    what = f"{known} samples" + (f" (and an unknown number in {unknown} shards without a "
                                  "manifest entry)" if unknown else "")  # fmt: skip
    names = ", ".join(Path(d.path).name for d in damage)
    return f"--skip-damaged: skipped {what} of {len(damage)} damaged shards ({names})"


def history_indices(
    env: np.ndarray, episode: np.ndarray, step: np.ndarray, t: int
) -> tuple[np.ndarray, np.ndarray]:
    """History rows for samples sorted by (env, time).

    Returns:
        ``(history, padded)``: (N, T) row indices oldest first, clamped at each episode's first
        row (the first frame repeats), and (N,) True where clamping happened.
    """
    n = len(env)
    idx = np.arange(n)
    new = np.ones(n, bool)
    if n:
        # A step gap (a lost message) starts a new history too, so none bridges missing frames.
        new[1:] = (
            (env[1:] != env[:-1]) | (episode[1:] != episode[:-1]) | (step[1:] != step[:-1] + 1)
        )
    first = np.maximum.accumulate(np.where(new, idx, 0))  # (N,) first row of each episode
    back = np.arange(t - 1, -1, -1)  # (T,) how far back each column looks
    hist = np.maximum(idx[:, None] - back[None, :], first[:, None])  # (N, T)
    padded = (idx - first) < (t - 1)
    return hist.astype(np.int64), padded


def load_samples(
    paths: _Paths,
    *,
    history: int = 5,
    label_set: str | None = None,
    cache: bool = True,
    skip_damaged: bool = False,
) -> SampleArrays:
    """Load shards into one :class:`SampleArrays` (the training path).

    A shard is damaged when a chunk of it is corrupt or missing, or when its sha256 differs from
    its folder's manifest. Damaged shards are refused unless ``skip_damaged``; then their
    complete chunks are used, a shard with none is left out, and ``SampleArrays.damage`` says
    what was lost.

    Args:
        paths: shard files or dataset folders.
        history: T, frames per history (current one included).
        label_set: load only this label-set id (``None``: all present).
        cache: use and fill the decoded-shard cache.
        skip_damaged: use the readable part of damaged shards instead of refusing them.

    Raises:
        ConfigError: ``history`` < 1.
        DamagedDataError: a shard is damaged and ``skip_damaged`` is False.
        DatasetError: no shards, or the shards' scan geometries differ.
    """
    if history < 1:
        raise ConfigError(f"history: must be >= 1, got {history}")
    files = [f for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)
             for f in list_shards(p)]  # fmt: skip
    if not files:
        raise DatasetError(f"{_names(paths)}: no shards found")
    found, damage = _load_checked(files, cache=cache, skip_damaged=skip_damaged)
    if damage and not skip_damaged:
        raise DamagedDataError(damage_message(damage), damage)
    if damage:
        keep = [i for i, p in enumerate(found) if p is not None]  # None: nothing readable
        files = [files[i] for i in keep]
        if not files:
            raise DamagedDataError(f"{damage_message(damage)}: nothing readable is left", damage)
    parts = [p for p in found if p is not None]  # None only in damaged shards, left out above
    beams = {p.arrays["scans"].shape[1] for p in parts}
    if len(beams) > 1:
        raise DatasetError(f"{_names(paths)}: shards have different beam counts "
                           f"({', '.join(map(str, sorted(beams)))})")  # fmt: skip
    names = sorted({s for p in parts for s in p.scenario_names})
    name_idx = {s: i for i, s in enumerate(names)}
    m = max((p.arrays["obstacles"].shape[1] for p in parts if "obstacles" in p.arrays), default=0)
    has_obs = all(p.has_obstacles for p in parts)
    label_ids = sorted({k for p in parts for k in p.label_meta})
    if label_set is not None:
        if label_set not in label_ids:
            raise DatasetError(
                f"{_names(paths)}: no label set {label_set!r} (present: "
                f"{', '.join(label_ids) or 'none'}); "
                "run `vopdata label` with that config"
            )
        label_ids = [label_set]
    meta = {k: next(p.label_meta[k] for p in parts if k in p.label_meta) for k in label_ids}
    cat: dict[str, list[np.ndarray]] = {k: [] for k in ("time_ns", "env", "episode", "step", "scans", "robot",
        "command", "goal", "collision", "termination", "curriculum_level", "scenario", "shard")}  # fmt: skip
    obs_parts: list[np.ndarray] = []
    lab_parts: dict[str, list[np.ndarray]] = {k: [] for k in label_ids}
    # Footprints: only when some shard has them, padded to the widest polygon.
    k_fp = max((p.arrays["footprints"].shape[2] for p in parts if "footprints" in p.arrays),
               default=0)  # fmt: skip
    fp_parts: list[np.ndarray] = []
    for si, p in enumerate(parts):
        a = p.arrays
        n = a["scans"].shape[0]
        for k in cat:
            if k == "shard":
                cat[k].append(np.full(n, si, np.int32))
            elif k == "scenario":
                remap = np.asarray([name_idx[s] for s in p.scenario_names] or [0], np.int16)
                cat[k].append(remap[np.asarray(a[k])])
            else:
                cat[k].append(np.asarray(a[k]))
        if has_obs:
            o = np.full((n, m, OBSTACLE_FIELDS), np.nan, np.float32)
            o[:, : a["obstacles"].shape[1]] = a["obstacles"]
            obs_parts.append(o)
            if k_fp:
                f = np.full((n, m, k_fp, 2), np.nan, np.float32)
                if "footprints" in a:
                    fa = a["footprints"]
                    f[:, : fa.shape[1], : fa.shape[2]] = fa
                fp_parts.append(f)
        for k in label_ids:
            key = f"label/{k}"
            if key in a:
                lab_parts[k].append(np.asarray(a[key]))
            else:
                lab_parts[k].append(np.full((n, meta[k].directions, 2), np.nan, np.float32))
    out = {k: np.concatenate(v) if len(v) > 1 else np.array(v[0]) for k, v in cat.items()}
    depth_geoms = {p.depth_geometry for p in parts}
    has_depth = len(depth_geoms) == 1 and None not in depth_geoms
    # Episodes are unique per shard: a shard change starts a new history too.
    ep_key = out["episode"] + (out["shard"].astype(np.int64) << 40)
    env_key = out["env"].astype(np.int64) + (out["shard"].astype(np.int64) << 32)
    hist, padded = history_indices(env_key, ep_key, out["step"], history)
    scan_valid = None
    if any(p.scan_fov for p in parts):  # (N, B): each shard's field-of-view mask, per sample
        b = next(iter(beams))
        masks = np.stack([schema.fov_beam_mask(*p.scan_fov, b) if p.scan_fov
                          else np.ones(b, bool) for p in parts])  # fmt: skip
        scan_valid = masks[out["shard"]]
    periods = {p.sample_period_ns or _measured_period(p.arrays) for p in parts}
    return SampleArrays(
        time_ns=out["time_ns"], shard=out["shard"], env=out["env"], episode=out["episode"],
        step=out["step"], scans=out["scans"], robot=out["robot"], command=out["command"],
        goal=out["goal"], obstacles=np.concatenate(obs_parts) if has_obs else None,
        collision=out["collision"], termination=out["termination"],
        curriculum_level=out["curriculum_level"], scenario=out["scenario"], history=hist,
        history_padded=padded,
        labels={k: np.concatenate(v) for k, v in lab_parts.items()}, label_meta=meta,
        scenario_names=tuple(names), shard_paths=tuple(str(f) for f in files),
        geometry=parts[0].geometry,
        depth=np.concatenate([p.arrays["depth"] for p in parts]) if has_depth else None,
        depth_geometry=parts[0].depth_geometry if has_depth else None,
        scan_valid=scan_valid,
        sample_period_ns=periods.pop() if len(periods) == 1 else None,
        damage=tuple(damage),
        footprints=np.concatenate(fp_parts) if fp_parts else None,
    )  # fmt: skip


def _measured_period(a: dict[str, np.ndarray]) -> int | None:
    """The median log-time step (ns) between consecutive steps of an episode; None if none."""
    env, ep, step, t = (np.asarray(a[k]) for k in ("env", "episode", "step", "time_ns"))
    same = (env[1:] == env[:-1]) & (ep[1:] == ep[:-1]) & (step[1:] == step[:-1] + 1)
    d = np.diff(t.astype(np.int64))[same]
    return int(np.median(d)) if d.size else None


@dataclass(frozen=True)
class ShardEstimates:
    """A label set's estimated obstacle states (``/env_*/estimates/ID``, since 1.3.0).

    Attributes:
        label_set: the label set they were made for (its labels are ``label/ID``).
        obstacles: (n, M, OBSTACLE_FIELDS) float32 world-frame rows, NaN-padded, in the row
            order of :func:`decode_shard` (sorted by env, time); a sample without a message
            is all NaN.
        provenance: how they were made, as the shard's metadata records it (``source``,
            ``parameters``); empty if it records none.
        unmatched: estimates messages whose (env, time) is no sample's (a fault).
    """

    label_set: str
    obstacles: np.ndarray
    provenance: dict[str, Any] = field(default_factory=dict)
    unmatched: int = 0


def read_estimates(path: str | os.PathLike[str], label_set: str | None = None) -> ShardEstimates:
    """A shard's estimated obstacle states (hindsight tracks), apart from its logged ones.

    Args:
        path: the shard.
        label_set: the label set whose estimates to read; None: the only one the shard holds.

    Raises:
        DatasetError: the shard holds no estimates, or several and none is named.
    """
    path = Path(path)
    raw = open_raw(path)
    kinds = {t.kind for ch in raw.channels.values() if (t := parse_topic(ch.topic))}
    sets = sorted(k.split("/", 1)[1] for k in kinds if k.startswith("estimates/"))
    if label_set is None and len(sets) == 1:
        label_set = sets[0]
    if label_set not in sets:
        raise DatasetError(f"{path}: holds estimates of label sets {sets}, not {label_set!r}; "
                           "name one of them (made by `vopdata label --hindsight`)")  # fmt: skip
    return decode_estimates(raw, decode_shard(path, raw), label_set)


def decode_estimates(raw: RawMessages, cols: ShardColumns, label_set: str) -> ShardEstimates:
    """:func:`read_estimates` of a shard already read (``raw``) and decoded (``cols``); the
    estimates messages matching no sample are counted in ``unmatched``."""
    path = raw.path
    env, t = cols.arrays["env"].astype(np.int64), cols.arrays["time_ns"]
    env_of = np.full(65536, -1, dtype=np.int64)
    for cid, ch in raw.channels.items():
        if (p := parse_topic(ch.topic)) and p.kind == f"estimates/{label_set}":
            env_of[cid] = p.env
    rows = np.flatnonzero(env_of[raw.channel] >= 0)
    rows = rows[np.lexsort((raw.log_time_ns[rows], env_of[raw.channel[rows]]))]
    found = len(rows)
    rows, at = _join(path, env, t, env_of[raw.channel[rows]], raw.log_time_ns[rows], rows)
    oc = decode_messages(raw, schema.OBSTACLES, rows)
    m = oc["obstacles.x"].shape[1] if "obstacles.x" in oc else 0
    obs = np.full((len(t), m, OBSTACLE_FIELDS), np.nan, np.float32)
    if m:
        valid = np.arange(m)[None, :] < oc["obstacles#len"].astype(np.int64)[:, None]
        for col, name in OBSTACLE_MSG_FIELDS.items():
            obs[at, :, col] = np.where(valid, oc[f"obstacles.{name}"].astype(np.float32), np.nan)
    prov = json.loads(raw.metadata[METADATA_NAME].get(f"estimates/{label_set}") or "{}")
    return ShardEstimates(label_set, obs, prov, found - len(rows))
