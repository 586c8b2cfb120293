"""A columnar MCAP record scanner: every message of a file as arrays, no per-message Python.

The ``mcap`` package's readers yield one message at a time, which caps decode speed far below what
training needs. This scanner walks the record stream itself (numba for the inner loop), keeps
the payloads in one decompressed buffer, and salvages every complete chunk before damage: a file
cut short or a chunk with a bad CRC stops the walk there, and ``damage`` says where.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from vopdata.errors import ShardError

__all__ = [
    "Channel",
    "MAGIC",
    "OP_CHANNEL",
    "OP_CHUNK",
    "OP_CHUNK_INDEX",
    "OP_DATA_END",
    "OP_FOOTER",
    "OP_HEADER",
    "OP_MESSAGE",
    "OP_MESSAGE_INDEX",
    "OP_METADATA",
    "OP_METADATA_INDEX",
    "OP_SCHEMA",
    "OP_STATISTICS",
    "OP_SUMMARY_OFFSET",
    "RawMessages",
    "Schema",
    "gather_rows",
    "read_raw",
    "read_summary",
]

# MCAP magic and record opcodes (the writer imports them from here).
MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA = 7, 8, 0x0B, 0x0C
OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0D, 0x0E, 0x0F
_OP_NAMES = {
    OP_HEADER: "header", OP_FOOTER: "footer", OP_SCHEMA: "schema", OP_CHANNEL: "channel",
    OP_MESSAGE: "message", OP_CHUNK: "chunk", OP_MESSAGE_INDEX: "message index",
    OP_CHUNK_INDEX: "chunk index", OP_STATISTICS: "statistics", OP_METADATA: "metadata",
    OP_METADATA_INDEX: "metadata index", OP_SUMMARY_OFFSET: "summary offset",
    OP_DATA_END: "data end", 0x09: "attachment", 0x0A: "attachment index",
}  # fmt: skip


@dataclass(frozen=True)
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass(frozen=True)
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Metadata:
    """A Metadata record: its name and string map."""

    name: str
    values: dict[str, str]


@dataclass(frozen=True)
class _Statistics:
    """The summary's Statistics record, of which only the message count is read."""

    message_count: int


@dataclass
class RawMessages:
    """Every message of one MCAP file, columnar.

    Attributes:
        buffer: (S,) uint8, every decompressed payload lives in it.
        channel: (n,) uint16 channel id per message, in file order.
        log_time_ns: (n,) int64.
        start: (n,) int64 payload offset into ``buffer``.
        length: (n,) int64 payload length.
        schemas, channels: by id.
        metadata: Metadata records by name.
        complete: the file ends with a footer and magic (it was finalised).
        damage: where the walk stopped early, or None.
        path: the file it was read from.
    """

    buffer: np.ndarray
    channel: np.ndarray
    log_time_ns: np.ndarray
    start: np.ndarray
    length: np.ndarray
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False
    damage: str | None = None
    path: Path | None = None  # the file, for messages

    def payload(self, i: int) -> bytes:
        s = int(self.start[i])
        return self.buffer[s : s + int(self.length[i])].tobytes()


@numba.njit(cache=True)
def _walk(
    buf: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:  # pragma: no cover - compiled
    """Record boundaries of a record stream: (opcode, content start, content length), and end."""
    n = buf.shape[0]
    cap = 1024
    ops = np.empty(cap, np.uint8)
    starts = np.empty(cap, np.int64)
    lens = np.empty(cap, np.int64)
    k = 0
    pos = 0
    while pos + 9 <= n:
        ln = 0
        for b in range(8):
            ln |= int(buf[pos + 1 + b]) << (8 * b)  # int64 when compiled
        if ln < 0 or pos + 9 + ln > n:
            break
        if k == cap:
            cap *= 2
            ops2 = np.empty(cap, np.uint8)
            starts2 = np.empty(cap, np.int64)
            lens2 = np.empty(cap, np.int64)
            ops2[:k] = ops[:k]
            starts2[:k] = starts[:k]
            lens2[:k] = lens[:k]
            ops, starts, lens = ops2, starts2, lens2
        ops[k] = buf[pos]
        starts[k] = pos + 9
        lens[k] = ln
        k += 1
        pos += 9 + ln
    return ops[:k], starts[:k], lens[:k], pos


@numba.njit(cache=True)
def gather_rows(
    buf: np.ndarray, starts: np.ndarray, width: int
) -> np.ndarray:  # pragma: no cover - compiled
    """(n, width) uint8 rows ``buf[starts[i] : starts[i] + width]``."""
    n = starts.shape[0]
    out = np.empty((n, width), np.uint8)
    for i in range(n):
        s = starts[i]
        for j in range(width):
            out[i, j] = buf[s + j]
    return out


def _str(b: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", b, pos)
    if pos + 4 + n > len(b):
        raise ValueError(f"a string of {n} bytes runs past the record's end")
    return bytes(b[pos + 4 : pos + 4 + n]).decode("utf-8"), pos + 4 + n


def _map(b: memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", b, pos)
    end, pos, out = pos + 4 + n, pos + 4, {}
    if end > len(b):
        raise ValueError(f"a map of {n} bytes runs past the record's end")
    while pos < end:
        k, pos = _str(b, pos)
        v, pos = _str(b, pos)
        out[k] = v
    return out, end


def _decompress_into(compression: str, src: memoryview, dest: np.ndarray) -> tuple[int, bool]:
    """Decompress a chunk's records into ``dest``.

    Returns:
        ``(bytes written, verified)``: verified is True when the codec itself checked the
        content (a zstd frame with a checksum), so the chunk's CRC need not be recomputed.
    """
    if compression == "zstd":
        import zstandard

        verified = zstandard.get_frame_parameters(src).has_checksum
        reader = zstandard.ZstdDecompressor().stream_reader(src)
        # ndarray.data is the array's memoryview: numpy's stubs give ndarray no __buffer__
        # before Python 3.12, so memoryview(arr) would not type-check.
        view, n = dest.data, 0
        while n < len(view):
            got = reader.readinto(view[n:])
            if got == 0:
                break
            n += got
        if reader.read(1):  # more data than the header announced; also checks the checksum
            return n + 1, verified
        return n, verified
    if compression == "":
        raw = np.frombuffer(src, dtype=np.uint8)
    elif compression == "lz4":
        import lz4.frame

        raw = np.frombuffer(lz4.frame.decompress(src), dtype=np.uint8)
    else:
        raise ShardError(f"unsupported MCAP chunk compression {compression!r}")
    if raw.shape[0] == dest.shape[0]:
        dest[:] = raw
    return raw.shape[0], False


def _chunk_size_problem(compression: str, src: memoryview, usize: int, room: int) -> str | None:
    """Why a chunk header's sizes cannot be right, or None (before any allocation)."""
    if len(src) > room:
        return "compressed size runs past the chunk record"
    if compression == "zstd":
        import zstandard

        try:
            size = zstandard.get_frame_parameters(src).content_size
        except zstandard.ZstdError as exc:
            return f"cannot decompress ({exc})"
        if size != zstandard.CONTENTSIZE_UNKNOWN and size != usize:
            return f"uncompressed size {usize} differs from the zstd frame's {size}"
    elif compression == "" and usize != len(src):
        return f"uncompressed size {usize} differs from the record's {len(src)}"
    if usize > 1 << 32:  # no writer makes 4 GiB chunks; a flipped high byte does
        return f"uncompressed size {usize} is implausible"
    return None


def read_raw(path: Path) -> RawMessages:
    """Scan an MCAP file into :class:`RawMessages`, salvaging complete chunks before damage.

    Raises:
        ShardError: the file is not MCAP at all.
    """
    data = np.fromfile(path, dtype=np.uint8)
    if data[:8].tobytes() != MAGIC:
        raise ShardError(f"{path}: not an MCAP file (bad magic); pass a vopdata shard (.mcap)")
    out = RawMessages(
        buffer=np.empty(0, np.uint8),
        channel=np.empty(0, np.uint16),
        log_time_ns=np.empty(0, np.int64),
        start=np.empty(0, np.int64),
        length=np.empty(0, np.int64),
        path=Path(path),
    )
    msg_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
    stats: list[int] = []  # the summary's message count
    declared: dict[tuple[int, int], int] = {}  # (opcode, id) -> file offset of its first record
    ambiguous: set[tuple[int, int]] = set()  # (opcode, id) declared twice, differently
    conflicts: list[str] = []

    def handle_stream(
        buf: np.ndarray, offset: int, top: bool
    ) -> tuple[int, tuple[bool, list[tuple[int, int]]]]:
        """Walk one record stream (the file, or a chunk's records); returns where the walk
        ended and, for the top level, (footer seen, the chunks' (content start, length))."""
        ops, starts, lens, end = _walk(buf)
        mv = buf.data
        footer = False
        chunks: list[tuple[int, int]] = []
        # Messages are taken as columns below; a message record too short for its header is
        # parsed (and refused) here.
        other = np.flatnonzero((ops != OP_MESSAGE) | (lens < 22))
        for i, op, s, ln in zip(other.tolist(), ops[other].tolist(), starts[other].tolist(),
                                lens[other].tolist(), strict=True):  # fmt: skip
            try:
                rec = _parse_record(op, mv[s : s + ln], top)
            except (struct.error, UnicodeDecodeError, ValueError) as exc:
                rec = f"bad {_OP_NAMES.get(op, 'unknown')} record ({exc})"
            where = f"byte {s - 9 + offset}" if top else f"byte {s - 9} of a chunk"
            if isinstance(rec, (Schema, Channel)):
                # A second record of an id (the summary repeats them) must equal the first:
                # else one of the two is damaged, and neither can be trusted. The messages
                # under that id are dropped; nothing else depends on it.
                table = out.schemas if isinstance(rec, Schema) else out.channels
                key, here = (op, rec.id), s - 9 + offset
                if rec.id in table and table[rec.id] != rec:
                    first = declared.get(key, "?")
                    conflicts.append(f"byte {first}: {_OP_NAMES[op]} id {rec.id} declared "
                                     f"twice, differently (again at {here})")  # fmt: skip
                    was = table[rec.id]  # a Schema when rec is one (same table)
                    if not (isinstance(rec, Schema) and isinstance(was, Schema)
                            and (was.name, was.encoding) == (rec.name, rec.encoding)):  # fmt: skip
                        ambiguous.add(key)  # (a schema's text alone is never read: kept)
                    continue
                if top:
                    declared.setdefault(key, here)
            if isinstance(rec, str):  # top-level records have no CRC: the walk stops here
                out.damage = f"{where}: {rec}"
                end = s - 9
                ops, starts, lens = ops[:i], starts[:i], lens[:i]
                break
            if isinstance(rec, Schema):
                out.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                out.channels[rec.id] = rec
            elif isinstance(rec, _Metadata):
                out.metadata[rec.name] = rec.values
            elif isinstance(rec, _Statistics):
                stats.append(rec.message_count)
            elif op == OP_CHUNK and top:
                chunks.append((s, ln))
            elif op == OP_FOOTER and top:
                footer = True
        sel = (ops == OP_MESSAGE) & (lens >= 22)
        if top and chunks and sel.any():
            # Writers put every message in a chunk or none; a top-level one among chunks is
            # another record damaged into a message (CRC-free): the walk ends before it.
            s = int(starts[np.flatnonzero(sel)[0]])
            out.damage = f"byte {s - 9 + offset}: a message record outside the file's chunks"
            chunks = [c for c in chunks if c[0] < s]
            end, sel = s - 9, np.zeros_like(sel)
        if sel.any():
            st = starts[sel]
            idx_c = st[:, None] + np.arange(2)  # (n, 2)
            idx_t = st[:, None] + 6 + np.arange(8)  # (n, 8)
            msg_parts.append(
                (
                    np.ascontiguousarray(buf[idx_c]).view("<u2")[:, 0],
                    np.ascontiguousarray(buf[idx_t]).view("<i8")[:, 0],
                    st + 22 + offset,
                    lens[sel] - 22,
                )
            )
        return end, (footer, chunks)

    def _parse_record(
        op: int, mv: memoryview, top: bool
    ) -> Schema | Channel | _Metadata | _Statistics | str | None:
        """A Schema, Channel, Metadata or Statistics record; None for a record not needed; a
        string says why the record is damaged."""
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", mv, 0)
            name, p = _str(mv, 2)
            enc, p = _str(mv, p)
            (n,) = struct.unpack_from("<I", mv, p)
            if p + 4 + n > len(mv):
                return "bad schema record (data runs past its end)"
            return Schema(sid, name, enc, bytes(mv[p + 4 : p + 4 + n]))
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", mv, 0)
            topic, p = _str(mv, 4)
            enc, p = _str(mv, p)
            return Channel(cid, sid, topic, enc)
        elif op == OP_METADATA and top:
            name, p = _str(mv, 0)
            return _Metadata(name, _map(mv, p)[0])
        elif op == OP_MESSAGE:
            return "bad message record (shorter than a message header)"
        elif op == OP_STATISTICS and top:
            (count,) = struct.unpack_from("<Q", mv, 0)
            return _Statistics(count)
        elif op in _OP_NAMES:
            return None
        return f"unknown record opcode 0x{op:02x}"

    end, (footer, chunks) = handle_stream(data[8:], 8, top=True)
    mv = data.data
    heads = []
    for s, ln in chunks:
        s += 8  # offsets of the top-level walk are relative to data[8:]
        try:
            _t0, _t1, usize, crc = struct.unpack_from("<QQQI", mv, s)
            comp, p = _str(mv[: s + ln], s + 28)
            (rlen,) = struct.unpack_from("<Q", mv, p)
            bad = _chunk_size_problem(comp, mv[p + 8 : p + 8 + rlen], usize, s + ln - p - 8)
        except (struct.error, UnicodeDecodeError, ValueError) as exc:
            bad = f"bad header ({exc})"
        if bad:  # checked before anything is allocated for it
            out.damage = f"chunk at byte {s - 9}: {bad}"
            break
        heads.append((s, usize, crc, comp, p + 8, rlen))
    # Top-level messages point into the file's own bytes; chunked ones into their chunk.
    base = data.shape[0] if msg_parts else 0
    buffer = np.empty(base + sum(h[1] for h in heads), dtype=np.uint8)
    if base:
        buffer[:base] = data
    for s, usize, crc, comp, p, rlen in heads:
        dest = buffer[base : base + usize]
        try:
            n, verified = _decompress_into(comp, mv[p : p + rlen], dest)
        except Exception as exc:  # zstd/lz4 raise their own types on corrupt input
            out.damage = f"chunk at byte {s - 9}: cannot decompress ({exc})"
            break
        if n != usize or (crc and not verified and zlib.crc32(dest.data) != crc):
            out.damage = f"chunk at byte {s - 9}: CRC or size mismatch"
            break
        parts, before = len(msg_parts), out.damage
        handle_stream(dest, base, top=False)
        if out.damage is not before:  # a bad record inside a chunk: the whole chunk is lost
            del msg_parts[parts:]
            out.damage = f"chunk at byte {s - 9}: {out.damage}"
            break
        base += usize
    tail_ok = data[-8:].tobytes() == MAGIC and footer
    if out.damage is None and end + 8 == data.shape[0] and not tail_ok:  # cut at a record's end
        out.damage = f"truncated at byte {data.shape[0]} (no MCAP footer and closing magic)"
    if out.damage is None and end + 8 < data.shape[0] - (8 if tail_ok else 0):
        if footer:
            out.damage = (f"{data.shape[0] - end - 8} bytes after the MCAP footer, from byte "
                          f"{end + 8} (appended garbage?)")  # fmt: skip
        else:
            out.damage = f"truncated at byte {end + 8} of {data.shape[0]}"
    n_msgs = sum(len(m[0]) for m in msg_parts)
    if out.damage is None and stats and stats[0] != n_msgs:
        # Catches what no CRC covers: a top-level record damaged into another valid one.
        out.damage = f"holds {n_msgs} messages, its summary says {stats[0]}"
    if out.damage is None and msg_parts:
        channels = np.concatenate([m[0] for m in msg_parts])
        orphans = int((~np.isin(channels, list(out.channels))).sum())
        if orphans:
            out.damage = f"{orphans} messages on undeclared channels"
    out.buffer = buffer[:base]
    if msg_parts:
        out.channel, out.log_time_ns, out.start, out.length = (
            np.concatenate([m[i] for m in msg_parts]) for i in range(4)
        )
    if conflicts:
        dropped = {cid for op, cid in ambiguous if op == OP_CHANNEL}
        dropped |= {c.id for c in out.channels.values() if (OP_SCHEMA, c.schema_id) in ambiguous}
        keep = ~np.isin(out.channel, list(dropped))
        out.channel, out.log_time_ns, out.start, out.length = (
            a[keep] for a in (out.channel, out.log_time_ns, out.start, out.length)
        )
        for cid in dropped:
            out.channels.pop(cid, None)
        if dropped:
            conflicts.append(f"{int((~keep).sum())} messages of those ids dropped")
        out.damage = "; ".join(filter(None, [out.damage, *conflicts]))
    out.complete = tail_ok and out.damage is None
    if out.damage is not None and not out.channels:
        raise ShardError(f"{path}: MCAP file damaged before any data ({out.damage})")
    return out


def read_summary(path: Path) -> tuple[dict[int, str], dict[int, int]] | None:
    """Channel topics and per-channel message counts from a finalised file's summary section.

    Reads only the footer and the summary (no chunk is decompressed). Returns None when the file
    has no usable summary (not finalised, or written without statistics).
    """
    try:
        return _read_summary(path)
    except (struct.error, UnicodeDecodeError, ValueError):
        return None  # a damaged summary is no summary; read_raw says what is wrong


def _read_summary(path: Path) -> tuple[dict[int, str], dict[int, int]] | None:
    with open(path, "rb") as f:
        f.seek(0, 2)
        size = f.tell()
        if size < 8 + 9 + 20 + 8:
            return None
        f.seek(size - 8 - 29)
        tail = f.read(29 + 8)
        if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
            return None
        summary_start, summary_offset_start, _crc = struct.unpack_from("<QQI", tail, 9)
        end = summary_offset_start or size - 8 - 29
        if not 8 <= summary_start <= end <= size - 8 - 29:
            return None
        f.seek(summary_start)
        buf = np.frombuffer(f.read(end - summary_start), dtype=np.uint8)
    ops, starts, lens, _ = _walk(buf)
    mv = buf.data
    topics: dict[int, str] = {}
    counts: dict[int, int] | None = None
    for op, s, ln in zip(ops.tolist(), starts.tolist(), lens.tolist(), strict=True):
        rec = mv[s : s + ln]
        if op == OP_CHANNEL:
            (cid,) = struct.unpack_from("<H", rec, 0)
            topics[cid], _ = _str(rec, 4)
        elif op == OP_STATISTICS:
            (n,) = struct.unpack_from("<I", rec, 42)  # after the 42 bytes of fixed fields
            pairs = np.frombuffer(rec[46 : 46 + n], dtype=[("c", "<u2"), ("n", "<u8")])
            counts = dict(zip(pairs["c"].tolist(), pairs["n"].tolist(), strict=True))
    return None if counts is None else (topics, counts)
