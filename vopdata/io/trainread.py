"""The training-only decode: one shard's scans, poses, episode steps and one label set.

:func:`vopdata.io.load_samples` decodes every message of a shard into one buffer (obstacles,
footprints, depth and every label set included), which costs time and about 0.8 GB at the
paper's shard size (1,024 envs x 48 steps). Training reads less: the scans, the robot's world
pose (for ego-motion), the episode and step of each sample (for histories) and one label set.
This reader memory-maps the file, checks its records as :func:`~vopdata.io.mcapraw.read_raw`
does, decompresses each chunk in windows of :data:`WINDOW` bytes and copies only those fields
straight into their final rows (compiled loops); obstacle, footprint, depth and other label-set
messages are routed past without being parsed. A worker so holds the needed columns, one window
and, at most, the page cache's share of the mapping it is reading.

The result equals :func:`~vopdata.io.load_samples` of the same shard, field by field
(``tests/io/test_trainread.py``). Anything this path does not take as it is (a damaged or
truncated file, a sha256 that differs from the manifest, messages missing for some samples,
an old major schema, a label set that is not there) raises :class:`FullDecodeNeeded`, and the
caller (:func:`vopdata.train.stream.read_shard`) reads it with ``load_samples``, so damage is
refused, skipped and counted exactly as there.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from vopdata import schema
from vopdata.errors import VopdataError
from vopdata.io import cdr
from vopdata.io.mcapraw import (
    _OP_NAMES,
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_FOOTER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
    RawMessages,
    _chunk_size_problem,
    _map,
    _str,
    _walk,
)
from vopdata.records import LabelMeta

__all__ = ["WINDOW", "FullDecodeNeeded", "TrainColumns", "labelled", "train_columns"]

WINDOW = 1 << 20  # decompressed bytes per step: small enough to stay in the CPU's cache
_KINDS = ("scan", "robot", "info", "label")  # kind codes 0..3; -1: routed past, -2: undeclared
_OUTS = 5  # the byte views written: scans, pose, episode, step, labels


class FullDecodeNeeded(Exception):
    """This shard is not read here: read it with :func:`~vopdata.io.load_samples`, which
    decodes every message, salvages damage and names it."""


@dataclass(frozen=True)
class TrainColumns:
    """What training reads of one shard, rows sorted by (env, time) as in ``load_samples``.

    Attributes:
        time_ns: (n,) int64 log time.
        env: (n,) int32.
        episode: (n,) int64 episode id.
        step: (n,) int32 step within the episode.
        scans: (n, N) float32 ranges.
        robot: (n, 3) float32 world pose x, y, yaw (``SampleArrays.robot[:, :3]``).
        labels: {label set: (n, d, 2) float32}, the one set read.
        label_meta: {label set: its :class:`LabelMeta`}.
        history: (n, T) int64 history rows (:func:`~vopdata.io.reader.history_indices`).
        history_padded: (n,) bool.
    """

    time_ns: np.ndarray
    env: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    scans: np.ndarray
    robot: np.ndarray
    labels: dict[str, np.ndarray]
    label_meta: dict[str, LabelMeta]
    history: np.ndarray
    history_padded: np.ndarray


def train_columns(path: str | os.PathLike[str], *, label_set: str, history: int) -> TrainColumns:
    """The training columns of one shard (see :class:`TrainColumns`).

    Raises:
        FullDecodeNeeded: the shard is not read here (it goes through ``load_samples``).
    """
    from vopdata.io import remote
    from vopdata.io.reader import _manifest_entries, history_indices

    if history < 1:
        raise FullDecodeNeeded
    local: Path
    folder: str | Path
    if remote.is_remote(path):
        url = str(path)
        folder, name, local = remote.url_parent(url), remote.url_name(url), remote.fetch(url)
    else:
        local = Path(remote.localize(path))
        folder, name = local.parent, local.name
    if not local.is_file():
        raise FullDecodeNeeded
    try:
        entry = _manifest_entries(folder).get(name)
    except VopdataError:
        raise FullDecodeNeeded from None
    digest = entry.get("sha256") if entry else None
    cols = _decode(Path(local), label_set, digest)
    hist, padded = history_indices(cols["env"], cols["episode"], cols["step"], history)
    return TrainColumns(history=hist, history_padded=padded, **cols)


# --- the file ----------------------------------------------------------------------------------


def _decode(path: Path, label_set: str, digest: str | None) -> dict[str, Any]:
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size < 8 + 9 + 8:
            raise FullDecodeNeeded
        mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    shard = _Shard(path, mm, label_set)
    try:
        return shard.read(digest)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError, KeyError, VopdataError):
        raise FullDecodeNeeded from None  # load_samples names what is wrong
    finally:
        del shard
        try:
            mm.close()
        except BufferError:  # a view still refers to it: closed when that goes
            pass


_ARENA: dict[str, np.ndarray] = {}
_LAYOUTS: dict[tuple[int, int], cdr.Layout] = {}  # (kind, payload size) -> the last one seen


def _prefixes(lay: cdr.Layout) -> list[tuple[int, int]]:
    """(payload offset, value) of every string and sequence length prefix of a layout."""
    out: list[tuple[int, int]] = []
    counts: dict[str, int] = {}
    for path, length in lay.lengths:
        g = cdr._generic(path)
        counts[g] = counts.get(g, 0) + 1
        out.append((lay.leaves[g + "#len"].offsets[counts[g] - 1], length))
    return out


def _u32(buf: np.ndarray, at: int) -> int:
    return int.from_bytes(buf[at : at + 4].tobytes(), "little")


def _columns(name: str, shape: tuple[int, ...], dtype: type[np.generic]) -> np.ndarray:
    """An uninitialised array for column ``name``, in the memory of the last shard's when
    nothing refers to that any more (a streaming worker reads one shard after another).

    The first write to a fresh page costs a page fault: for the ~200 MB of a paper-size shard's
    columns that took longer than copying them in (measured in bench/bench_stream.py).
    """
    import sys

    size = int(np.prod(shape)) * np.dtype(dtype).itemsize
    base = _ARENA.get(name)
    # References: the arena's, ``base`` and getrefcount's argument; any other is a user's.
    if base is None or base.nbytes < size or sys.getrefcount(base) > 3:
        base = _ARENA[name] = np.empty(max(size, 1), np.uint8)
    return base[:size].view(dtype).reshape(shape)


def _drop(mm: mmap.mmap, start: int, stop: int) -> None:
    """Give the mapping's pages in [start, stop) back (the page cache keeps them)."""
    page = mmap.PAGESIZE
    a, b = -(-start // page) * page, stop // page * page
    if b > a and hasattr(mm, "madvise"):
        mm.madvise(mmap.MADV_DONTNEED, a, b - a)


class _Shard:
    def __init__(self, path: Path, mm: mmap.mmap, label_set: str) -> None:
        self.path, self.mm, self.label_set = path, mm, label_set
        self.data = np.frombuffer(mm, np.uint8)
        self.layouts: list[tuple[int, cdr.Layout] | None] = [None] * 4  # kind -> (size, layout)
        self.outs: list[np.ndarray] = [np.zeros((0, 1), np.uint8)] * _OUTS
        self.label_meta: LabelMeta | None = None
        self.meta_row = np.iinfo(np.int64).max
        self._buf = np.empty(2 * WINDOW, np.uint8)  # decompressed records, a window at a time

    def read(self, digest: str | None) -> dict[str, Any]:
        mm, data = self.mm, self.data
        if digest is not None:
            import hashlib

            h = hashlib.sha256()
            step = 8 << 20
            for a in range(0, len(data), step):
                h.update(memoryview(mm)[a : a + step])
                _drop(mm, a, a + step)
            if h.hexdigest() != digest:
                raise FullDecodeNeeded  # damaged: load_samples counts it
        if data[:8].tobytes() != MAGIC or data[-8:].tobytes() != MAGIC:
            raise FullDecodeNeeded
        ops, starts, lens, end = _walk(data[8:])
        starts = starts + 8
        if end + 8 != len(data) - 8:  # truncated, or bytes after the footer
            raise FullDecodeNeeded
        channels, meta, stats = self._top_level(ops, starts, lens)
        self._plan(channels, meta, stats)
        for s, ln in zip(starts[ops == OP_CHUNK].tolist(), lens[ops == OP_CHUNK].tolist(),
                         strict=True):  # fmt: skip
            self._chunk(s, ln)
            _drop(mm, s, s + ln)
        return self._finish(stats)

    def _top_level(
        self, ops: np.ndarray, starts: np.ndarray, lens: np.ndarray
    ) -> tuple[dict[int, str], dict[str, str], tuple[int, np.ndarray, np.ndarray]]:
        """Channels, the vopdata metadata and the statistics; any record read_raw would call
        damaged (or that this reader does not expect) is a fallback."""
        mv = memoryview(self.mm)
        if (ops == OP_MESSAGE).any():
            raise FullDecodeNeeded  # messages outside chunks
        seen: dict[tuple[int, int], bytes] = {}
        channels: dict[int, str] = {}
        meta: dict[str, str] | None = None
        stats = None
        footer = False
        other = np.flatnonzero((ops != OP_MESSAGE_INDEX) & (ops != OP_CHUNK))
        for op, s, ln in zip(ops[other].tolist(), starts[other].tolist(), lens[other].tolist(),
                             strict=True):  # fmt: skip
            rec = mv[s : s + ln]
            if op in (OP_SCHEMA, OP_CHANNEL):
                key = (op, rec[0] | rec[1] << 8)
                raw = bytes(rec)
                if key in seen:
                    if seen[key] != raw:
                        raise FullDecodeNeeded  # declared twice, differently
                    continue
                seen[key] = raw
                if op == OP_CHANNEL:
                    topic, p = _str(rec, 4)
                    _str(rec, p)
                    channels[key[1]] = topic
                else:
                    name, p = _str(rec, 2)
                    enc, p = _str(rec, p)
                    (n,) = struct.unpack_from("<I", rec, p)
                    if p + 4 + n > len(rec):
                        raise FullDecodeNeeded
            elif op == OP_METADATA:
                name, p = _str(rec, 0)
                m = _map(rec, p)[0]
                if name == schema.METADATA_NAME:
                    meta = m
            elif op == OP_STATISTICS:
                (total,) = struct.unpack_from("<Q", rec, 0)
                (n,) = struct.unpack_from("<I", rec, 42)
                pairs = np.frombuffer(rec[46 : 46 + n], dtype=[("c", "<u2"), ("n", "<u8")])
                stats = (total, pairs["c"].astype(np.int64), pairs["n"].astype(np.int64))
            elif op == OP_FOOTER:
                footer = True
            elif op not in _OP_NAMES:
                raise FullDecodeNeeded  # an unknown opcode
        if not footer or stats is None or meta is None or "schema_version" not in meta:
            raise FullDecodeNeeded
        return channels, meta, stats

    def _plan(
        self,
        channels: dict[int, str],
        meta: dict[str, str],
        stats: tuple[int, np.ndarray, np.ndarray],
    ) -> None:
        """Each channel's kind and env, and each env's first row, from the summary's counts."""
        from vopdata.io.shard import _check_metadata

        version = schema.Version.parse(meta["schema_version"])
        schema.check_readable(version, str(self.path))
        if version.major < schema.SCHEMA_VERSION.major:
            raise FullDecodeNeeded  # migrated on the full path
        _check_metadata(self.path, meta)
        schema.parse_scan_fov(meta)
        int(meta.get(schema.SAMPLE_PERIOD_KEY) or 0)
        kind = np.full(65536, -2, np.int64)
        env = np.zeros(65536, np.int64)
        for cid, topic in channels.items():
            t = schema.parse_topic(topic)
            k = -1 if t is None else {"scan": 0, "robot": 1, "info": 2}.get(t.kind, -1)
            if t is not None and t.label_set == self.label_set:
                k = 3
            kind[cid], env[cid] = k, (t.env if t is not None and k >= 0 else 0)
        counts = np.zeros(65536, np.int64)
        counts[stats[1]] = stats[2]
        used = np.flatnonzero(kind >= 0)
        envs = np.unique(env[used])
        self.env_ids = envs
        env_index = np.zeros(65536, np.int64)
        env_index[used] = np.searchsorted(envs, env[used])
        per = np.zeros((4, max(len(envs), 1)), np.int64)  # messages per (kind, env)
        np.add.at(per, (kind[used], env_index[used]), counts[used])
        # Every sample's robot and info messages must be there (else: the full join); labels
        # may be missing for some (those samples are unlabelled).
        if not len(envs) or per[0].min() == 0 or not (per[1:3] == per[0]).all():
            raise FullDecodeNeeded
        if not (per[3] <= per[0]).all() or per[3].sum() == 0:
            raise FullDecodeNeeded
        self.kind, self.env_index, self.per = kind, env_index, per
        self.base = np.r_[0, np.cumsum(per[0])[:-1]]  # (E,) first row of each env
        self.n = int(per[0].sum())
        self.counters = np.zeros_like(per)
        self.times = np.full((4, self.n), np.iinfo(np.int64).min, np.int64)
        self.total = np.zeros(1, np.int64)
        self.label_at = np.zeros(len(envs), np.int64)  # per env: the next scan a label may join

    def _chunk(self, s: int, ln: int) -> None:
        mv = memoryview(self.mm)
        _t0, _t1, usize, crc = struct.unpack_from("<QQQI", mv, s)
        comp, p = _str(mv[: s + ln], s + 28)
        (rlen,) = struct.unpack_from("<Q", mv, p)
        src = mv[p + 8 : p + 8 + rlen]
        if _chunk_size_problem(comp, src, usize, s + ln - p - 8) or comp not in ("zstd", ""):
            raise FullDecodeNeeded
        if comp == "":
            buf = np.frombuffer(src, np.uint8)
            if crc and zlib.crc32(buf.data) != crc:
                raise FullDecodeNeeded
            if self._window(buf) != len(buf):
                raise FullDecodeNeeded
            return
        import zstandard

        verified = zstandard.get_frame_parameters(src).has_checksum
        reader = zstandard.ZstdDecompressor().stream_reader(src)
        buf = self._buf
        fill, got_total, running = 0, 0, 0
        while True:
            if len(buf) - fill < WINDOW:  # a record longer than the window: room for it
                grown = np.empty(2 * len(buf), np.uint8)
                grown[:fill] = buf[:fill]
                buf = self._buf = grown
            got = reader.readinto(buf[fill : fill + WINDOW].data)
            if got == 0:
                break
            if crc and not verified:
                running = zlib.crc32(buf[fill : fill + got].data, running)
            fill += got
            got_total += got
            end = self._window(buf[:fill])
            rest = fill - end
            if rest:
                buf[:rest] = buf[end:fill].copy()
            fill = rest
        if (
            fill
            or got_total != usize
            or reader.read(1)
            or (crc and not verified and running != crc)
        ):
            raise FullDecodeNeeded

    def _window(self, buf: np.ndarray) -> int:
        """Route and copy the complete message records of ``buf``; returns where they end."""
        ops, st, ln, end = _walk(buf)
        if not len(ops):
            return end
        if (ops != OP_MESSAGE).any() or (ln < 22).any():
            raise FullDecodeNeeded  # schemas or channels inside a chunk, or a short record
        ch = buf[st].astype(np.int64) | (buf[st + 1].astype(np.int64) << 8)
        kinds = self.kind[ch]
        for k in range(4):
            if self.layouts[k] is None and (kinds == k).any():
                self._layout(k, buf, st, ln, int(np.flatnonzero(kinds == k)[0]))
        sizes = np.asarray([lay[0] if lay else -1 for lay in self.layouts], np.int64)
        odd = np.zeros(len(st), np.int64)
        rows = np.zeros(len(st), np.int64)
        status = _scatter(buf, st, ln, ch, self.kind, self.env_index, self.base, self.per,
                          self.counters, sizes, self.specs, self.checks, tuple(self.outs),
                          self._lab32(), self.times, rows, odd, self.total, self.label_at)  # fmt: skip
        if status:
            raise FullDecodeNeeded  # undeclared channel, too many messages, or time going back
        if odd.any():
            self._odd(buf, st, ln, kinds, rows, odd.astype(bool))
        lab = np.flatnonzero(kinds == 3)
        if len(lab):  # the label set's metadata: from its first message in (env, time) order
            i = int(lab[np.argmin(rows[lab])])
            if rows[i] < self.meta_row:
                self.meta_row, self.label_meta = int(rows[i]), self._meta(buf, st, ln, i)
        return end

    def _lab32(self) -> np.ndarray:
        """The label columns as 4-byte words (n, 2d), where the compiled loop writes them."""
        if self.layouts[3] is None:
            return np.zeros((0, 1), np.uint32)
        return self.outs[4].view(np.uint32)

    def _raw(self, buf: np.ndarray, st: np.ndarray, ln: np.ndarray) -> RawMessages:
        return RawMessages(buffer=buf, channel=np.zeros(len(st), np.uint16),
                           log_time_ns=np.zeros(len(st), np.int64), start=st + 22,
                           length=ln - 22, path=self.path)  # fmt: skip

    def _layout(self, k: int, buf: np.ndarray, st: np.ndarray, ln: np.ndarray, i: int) -> None:
        """Kind ``k``'s layout from its first message, and the byte copies it takes."""
        msgtype = (schema.SCAN, schema.ROBOT, schema.INFO, schema.LABEL)[k]
        size = int(ln[i]) - 22
        lay = _LAYOUTS.get((k, size))
        p = int(st[i]) + 22
        if (
            lay is None
            or not all(_u32(buf, p + o) == n for o, n in _prefixes(lay))
            or (buf[p : p + 4].tobytes() != cdr.CDR_LE_HEADER)
        ):  # the last shard's layout does not fit this one
            lay = _LAYOUTS[(k, size)] = cdr.layout_of_message(msgtype, buf[p : p + size].tobytes())
        self.layouts[k] = (size, lay)
        leaves, n = lay.leaves, self.n
        specs: list[tuple[int, ...]] = []  # kind, src offset, bytes, out, dst offset, stride, elem
        if k == 0:
            b = leaves["ranges"].count
            self.outs[0] = _columns("scans", (n, b), np.float32).view(np.uint8)
            specs.append((0, 22 + leaves["ranges"].offsets[0], 4 * b, 0, 0, 0, 4 * b))
        elif k == 1:
            self.outs[1] = np.empty((n, 3), np.float32).view(np.uint8)
            for j, f in enumerate(("x", "y", "yaw")):
                specs.append((1, 22 + leaves[f].offsets[0], 4, 1, 4 * j, 0, 4))
        elif k == 2:
            self.outs[2] = np.empty((n, 1), np.int64).view(np.uint8)
            self.outs[3] = np.empty((n, 1), np.int32).view(np.uint8)
            specs.append((2, 22 + leaves["episode_id"].offsets[0], 8, 2, 0, 0, 8))
            specs.append((2, 22 + leaves["step"].offsets[0], 4, 3, 0, 0, 4))
        else:
            d = leaves["v_lo"].count
            if leaves["v_hi"].count != d:
                raise FullDecodeNeeded
            lab = _columns("labels", (n, d, 2), np.float32)
            if (self.per[3] != self.per[0]).any():
                lab.fill(np.nan)  # samples without a label message: unlabelled, as on the full path
            self.outs[4] = lab.view(np.uint8).reshape(n, 8 * d)
            specs.append((3, 22 + leaves["v_lo"].offsets[0], 4 * d, 4, 0, 8, 4))
            specs.append((3, 22 + leaves["v_hi"].offsets[0], 4 * d, 4, 4, 8, 4))
        # kind, offset of a length prefix, the length it must hold
        checks = [(k, 22 + o, length) for o, length in _prefixes(lay)]
        old_s = getattr(self, "specs", np.zeros((0, 7), np.int64))
        old_c = getattr(self, "checks", np.zeros((0, 3), np.int64))
        self.specs = np.concatenate([old_s, np.asarray(specs, np.int64).reshape(-1, 7)])
        self.checks = np.concatenate([old_c, np.asarray(checks, np.int64).reshape(-1, 3)])

    def _odd(
        self,
        buf: np.ndarray,
        st: np.ndarray,
        ln: np.ndarray,
        kinds: np.ndarray,
        rows: np.ndarray,
        odd: np.ndarray,
    ) -> None:
        """Messages whose size or lengths differ from their kind's first: decoded one layout
        at a time by :func:`~vopdata.io.reader.decode_messages`, written to their rows."""
        from vopdata.io.reader import decode_messages

        raw = self._raw(buf, st, ln)
        for k in np.unique(kinds[odd]).tolist():
            at = np.flatnonzero(odd & (kinds == k))
            r = rows[at]
            msgtype = (schema.SCAN, schema.ROBOT, schema.INFO, schema.LABEL)[k]
            c = decode_messages(raw, msgtype, at)
            if k == 0:
                out = self.outs[0].view(np.float32)
                if c["ranges"].shape[1] != out.shape[1]:
                    raise FullDecodeNeeded  # padded to the widest on the full path
                out[r] = c["ranges"]
            elif k == 1:
                self.outs[1].view(np.float32)[r] = np.stack([c["x"], c["y"], c["yaw"]], axis=1)
            elif k == 2:
                self.outs[2].view(np.int64)[r, 0] = c["episode_id"].astype(np.int64)
                self.outs[3].view(np.int32)[r, 0] = c["step"].astype(np.int32)
            else:
                out = self.outs[4].view(np.float32).reshape(self.n, -1, 2)
                if c["v_lo"].shape[1] != out.shape[1] or c["v_hi"].shape[1] != out.shape[1]:
                    raise FullDecodeNeeded
                out[r, :, 0], out[r, :, 1] = c["v_lo"], c["v_hi"]

    def _meta(self, buf: np.ndarray, st: np.ndarray, ln: np.ndarray, i: int) -> LabelMeta:
        from vopdata.io.mcapraw import gather_rows
        from vopdata.io.reader import _s, decode_messages

        size, lay = self.layouts[3] or (-1, None)
        c: dict[str, np.ndarray] = {}
        ok = np.zeros(1, bool)
        if lay is not None and int(ln[i]) - 22 == size:  # its kind's layout: no new walk
            c, ok = cdr.decode_rows(lay, buf, st[i : i + 1] + 22, gather_rows)
        if not ok[0]:
            c = decode_messages(self._raw(buf, st, ln), schema.LABEL, np.asarray([i]))
        return LabelMeta(config_id=self.label_set, directions=int(c["v_lo"].shape[1]),
                         v_max=float(c["v_max"][0]), horizon=float(c["horizon"][0]),
                         robot_radius=float(c["robot_radius"][0]),
                         box_model=_s(c["box_model"][0]))  # fmt: skip

    def _finish(self, stats: tuple[int, np.ndarray, np.ndarray]) -> dict[str, Any]:
        if int(self.total[0]) != stats[0] or not (self.counters == self.per).all():
            raise FullDecodeNeeded  # the summary's counts are not the file's
        if self.label_meta is None or any(lay is None for lay in self.layouts):
            raise FullDecodeNeeded
        if not (self.times[1:3] == self.times[0]).all():
            raise FullDecodeNeeded  # some sample's messages do not share its time: the full join
        n = self.n
        env = np.repeat(self.env_ids, self.per[0]).astype(np.int32)
        labels = self.outs[4].view(np.float32).reshape(n, -1, 2)
        return {
            "time_ns": self.times[0],
            "env": env,
            "episode": self.outs[2].view(np.int64).reshape(n),
            "step": self.outs[3].view(np.int32).reshape(n),
            "scans": self.outs[0].view(np.float32),
            "robot": self.outs[1].view(np.float32),
            "labels": {self.label_set: labels},
            "label_meta": {self.label_set: self.label_meta},
        }


def labelled(labels: np.ndarray) -> np.ndarray:
    """(n,) True where sample ``i`` of (n, d, 2) labels has no NaN (``labelled_rows``' test)."""
    return _labelled(labels.reshape(len(labels), -1))


@numba.njit(cache=True)
def _labelled(labels: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(n,) True where row ``i`` of (n, k) holds no NaN (numpy's isnan(...).any() in one pass)."""
    out = np.ones(labels.shape[0], np.bool_)
    for i in range(labels.shape[0]):
        for j in range(labels.shape[1]):
            if np.isnan(labels[i, j]):
                out[i] = False
                break
    return out


@numba.njit(cache=True)
def _scatter(  # type: ignore[no-untyped-def]  # numba types it at compile time
    buf,
    st,
    ln,
    ch,
    kind_of,
    env_of,
    base,
    per,
    counters,
    sizes,
    specs,
    checks,
    outs,
    lab32,
    times,
    rows,
    odd,
    total,
    label_at,
):  # pragma: no cover - compiled
    """Route each message record to its row; copy the needed fields of those of the expected
    size and lengths (``odd`` marks the others). Returns 0, or 1 for an undeclared channel, 2
    for more messages of an env than the summary counts, 3 for a time going back, 4 for a
    label without a scan read at its env and time."""
    total[0] += st.shape[0]
    for i in range(st.shape[0]):
        c = ch[i]
        k = kind_of[c]
        if k == -2:
            return 1
        if k < 0:
            continue
        s = st[i]
        t = np.int64(0)
        for b in range(8):
            t |= np.int64(buf[s + 6 + b]) << (8 * b)
        e = env_of[c]
        j = counters[k, e]
        if j >= per[k, e]:
            return 2
        counters[k, e] = j + 1
        if k == 3:  # a label joins the scan of its env and time (some may have none)
            p = label_at[e]
            while p < counters[0, e] and times[0, base[e] + p] < t:
                p += 1
            if p >= counters[0, e] or times[0, base[e] + p] != t:
                return 4  # no scan read yet at its time: the full path joins it
            label_at[e] = p + 1
            r = base[e] + p
        else:
            r = base[e] + j
            if j > 0 and times[k, r - 1] > t:
                return 3
        times[k, r] = t
        rows[i] = r
        fits = ln[i] - 22 == sizes[k]
        if fits:
            for q in range(checks.shape[0]):
                if checks[q, 0] == k:
                    o = s + checks[q, 1]
                    v = np.int64(buf[o]) | np.int64(buf[o + 1]) << 8
                    v |= np.int64(buf[o + 2]) << 16 | np.int64(buf[o + 3]) << 24
                    if v != checks[q, 2]:
                        fits = False
        if not fits:
            odd[i] = 1
            continue
        for q in range(specs.shape[0]):
            if specs[q, 0] != k:
                continue
            src, nb, dst, stride, elem = (
                s + specs[q, 1],
                specs[q, 2],
                specs[q, 4],
                specs[q, 5],
                specs[q, 6],
            )
            out = outs[specs[q, 3]]
            if elem == nb:
                out[r, dst : dst + nb] = buf[src : src + nb]
            else:  # 4-byte values to every ``stride``-th byte (v_lo, v_hi -> (d, 2))
                w = dst // 4
                for m in range(nb // 4):
                    o = src + 4 * m
                    u = np.uint32(buf[o]) | np.uint32(buf[o + 1]) << np.uint32(8)
                    u |= np.uint32(buf[o + 2]) << np.uint32(16)
                    u |= np.uint32(buf[o + 3]) << np.uint32(24)
                    lab32[r, w + m * (stride // 4)] = u
    return 0
