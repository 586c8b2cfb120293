"""A batch MCAP writer: whole arrays of messages become records with numpy, not one call each.

The ``mcap`` package's writer costs a few microseconds of Python per message, which dominated
the sim collector's end-to-end time. This writer lays out Message records for a (n, L) batch of
payloads in one go and builds chunks, message indexes, chunk indexes, statistics and the summary
exactly as the MCAP spec describes, so every MCAP reader (``mcap``, ``rosbags``, Foxglove) opens
the result. It writes little-endian, zstd-compressed chunks.
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

import numba
import numpy as np

from vopdata.io.mcapraw import (
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
)

__all__ = ["BatchMcapWriter"]

_MSG_HEAD = 9 + 22  # opcode + length, then channel, sequence, log and publish time


def _s(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def _map(d: dict[str, str]) -> bytes:
    body = b"".join(_s(k) + _s(v) for k, v in sorted(d.items()))
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _put_u64(buf: np.ndarray, pos: np.ndarray, values: np.ndarray) -> None:
    """Write little-endian u64 ``values`` at byte positions ``pos`` of a flat uint8 buffer."""
    raw = np.ascontiguousarray(values, dtype="<u8").view(np.uint8).reshape(-1, 8)
    buf[pos[:, None] + np.arange(8)] = raw


@numba.njit(cache=True)
def _assemble(
    buf: np.ndarray, start: int, ch: np.ndarray, t: np.ndarray, blobs: np.ndarray
) -> None:
    """Lay out Message records for ``blobs`` (n, L) at ``buf[start:]``, one after another.

    Each record: opcode, u64 length, u16 channel, u32 sequence 0, u64 log and publish time
    (little-endian), then the payload.
    """
    n, width = blobs.shape
    size = _MSG_HEAD + width
    body = size - 9  # the record's length field counts what follows opcode and length
    for i in range(n):
        p = start + i * size
        buf[p] = OP_MESSAGE
        for k in range(8):
            buf[p + 1 + k] = (body >> (8 * k)) & 0xFF
        c = ch[i]
        buf[p + 9] = c & 0xFF
        buf[p + 10] = (c >> 8) & 0xFF
        for k in range(4):
            buf[p + 11 + k] = 0
        ti = t[i]
        for k in range(8):
            v = (ti >> np.uint64(8 * k)) & np.uint64(0xFF)
            buf[p + 15 + k] = v
            buf[p + 23 + k] = v
        buf[p + _MSG_HEAD : p + size] = blobs[i]


class BatchMcapWriter:
    """Writes an MCAP file; ``add_messages`` takes a whole batch of equal-size payloads.

    Args:
        f: a binary file opened for writing.
        chunk_size: uncompressed bytes per chunk before it is flushed.
        level: zstd level; 1 compresses sim data as well as 3 here, at twice the speed.
    """

    def __init__(self, f: BinaryIO, *, chunk_size: int = 4 << 20, level: int = 1) -> None:
        import zstandard

        self.f = f
        self.chunk_size = chunk_size
        # The frame checksum lets readers verify a chunk while decompressing it.
        self._zstd = zstandard.ZstdCompressor(level=level, write_checksum=True)
        self._pos = 0
        self._schemas: list[bytes] = []  # record bytes, for the summary
        self._channels: list[bytes] = []
        self._buf = np.empty(chunk_size + (1 << 20), np.uint8)  # the open chunk's records
        self._chunk_len = 0
        self._idx: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # channel, time, offset
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts = np.zeros(65536, np.int64)
        self._t0: int | None = None
        self._t1: int | None = None
        self._n_meta = 0

    def _write(self, data: bytes) -> None:
        self.f.write(data)
        self._pos += len(data)

    def start(self, profile: str, library: str) -> None:
        self._write(MAGIC)
        self._write(_record(OP_HEADER, _s(profile) + _s(library)))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        start = self._pos
        rec = _record(OP_METADATA, _s(name) + _map(data))
        self._write(rec)
        self._metadata_indexes.append(
            _record(OP_METADATA_INDEX, struct.pack("<QQ", start, len(rec)) + _s(name))
        )
        self._n_meta += 1

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        rec = _record(OP_SCHEMA, struct.pack("<H", sid) + _s(name) + _s(encoding)
                      + struct.pack("<I", len(data)) + data)  # fmt: skip
        self._schemas.append(rec)
        self._write(rec)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels)
        if cid > 0xFFFF:
            raise ValueError("topic: an MCAP file holds at most 65536 channels")
        rec = _record(OP_CHANNEL, struct.pack("<HH", cid, schema_id) + _s(topic)
                      + _s(message_encoding) + _map({}))  # fmt: skip
        self._channels.append(rec)
        self._write(rec)
        return cid

    def add_messages(
        self, channels: np.ndarray, log_time_ns: np.ndarray, blobs: np.ndarray
    ) -> None:
        """Append n messages: channel ids (n,), log times (n,) and payloads (n, L) uint8.

        Publish time is set to log time; sequence numbers are 0.
        """
        n, width = blobs.shape
        if n == 0:
            return
        ch = np.asarray(channels, dtype="<u2").reshape(n)
        t = np.asarray(log_time_ns, dtype="<u8").reshape(n)
        size = _MSG_HEAD + width  # bytes per Message record
        need = self._chunk_len + n * size
        if need > self._buf.shape[0]:
            grown = np.empty(max(need, 2 * self._buf.shape[0]), np.uint8)
            grown[: self._chunk_len] = self._buf[: self._chunk_len]
            self._buf = grown
        offsets = self._chunk_len + np.arange(n, dtype=np.int64) * size
        _assemble(self._buf, self._chunk_len, ch, t, np.ascontiguousarray(blobs, np.uint8))
        self._chunk_len = need
        self._idx.append((ch, t, offsets))
        tmin, tmax = int(t.min()), int(t.max())
        self._t0 = tmin if self._t0 is None else min(self._t0, tmin)
        self._t1 = tmax if self._t1 is None else max(self._t1, tmax)
        if self._chunk_len >= self.chunk_size:
            self._flush_chunk()

    def _flush_chunk(self) -> None:
        if not self._idx:
            return
        data = self._buf[: self._chunk_len]  # (chunk bytes,) uint8; compressed without a copy
        ch = np.concatenate([i[0] for i in self._idx]).astype(np.int64)
        t = np.concatenate([i[1] for i in self._idx])
        off = np.concatenate([i[2] for i in self._idx])
        self._counts += np.bincount(ch, minlength=self._counts.shape[0])
        # ndarray.data is the array's memoryview: numpy's stubs give ndarray no __buffer__
        # before Python 3.12, so memoryview(data) / crc32(data) would not type-check.
        comp = self._zstd.compress(data.data)
        chunk_start = self._pos
        tmin, tmax = int(t.min()), int(t.max())
        body = (struct.pack("<QQQI", tmin, tmax, len(data), zlib.crc32(data.data)) + _s("zstd")
                + struct.pack("<Q", len(comp)))  # fmt: skip
        self._write(struct.pack("<BQ", OP_CHUNK, len(body) + len(comp)) + body)
        self._write(comp)
        chunk_len = self._pos - chunk_start
        # Message indexes: one record per channel, entries in (time, offset) order.
        order = np.lexsort((off, t, ch))
        ch, t, off = ch[order], t[order], off[order]
        uniq, first, counts = np.unique(ch, return_index=True, return_counts=True)
        rec_len = 15 + 16 * counts  # (C,) bytes per MessageIndex record
        rec_start = np.r_[0, np.cumsum(rec_len)[:-1]]
        idx_buf = np.zeros(int(rec_len.sum()), np.uint8)
        idx_buf[rec_start] = OP_MESSAGE_INDEX
        _put_u64(idx_buf, rec_start + 1, rec_len - 9)
        cb = uniq.astype("<u2").view(np.uint8).reshape(-1, 2)
        idx_buf[(rec_start + 9)[:, None] + np.arange(2)] = cb
        lb = (16 * counts).astype("<u4").view(np.uint8).reshape(-1, 4)
        idx_buf[(rec_start + 11)[:, None] + np.arange(4)] = lb
        rank = np.arange(len(ch)) - np.repeat(first, counts)
        entry = np.repeat(rec_start + 15, counts) + 16 * rank
        _put_u64(idx_buf, entry, t)
        _put_u64(idx_buf, entry + 8, off)
        index_start = self._pos
        self._write(idx_buf.tobytes())
        # Chunk index: where each channel's MessageIndex record sits in the file.
        entries = np.empty(len(uniq), dtype=[("c", "<u2"), ("o", "<u8")])
        entries["c"] = uniq
        entries["o"] = index_start + rec_start
        emap = entries.tobytes()
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQ", tmin, tmax, chunk_start, chunk_len) + struct.pack("<I", len(emap)) + emap
            + struct.pack("<Q", self._pos - index_start) + _s("zstd")
            + struct.pack("<QQ", len(comp), len(data))))  # fmt: skip
        self._chunk_len, self._idx = 0, []

    def finish(self) -> None:
        """Flush the last chunk and write the summary, footer and closing magic."""
        self._flush_chunk()
        self._write(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = self._pos
        groups: list[tuple[int, list[bytes]]] = []
        used = np.flatnonzero(self._counts)
        counts = np.empty(len(used), dtype=[("c", "<u2"), ("n", "<u8")])
        counts["c"], counts["n"] = used, self._counts[used]
        cmap = counts.tobytes()
        stats = _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQ", int(self._counts.sum()), len(self._schemas), len(self._channels), 0,
            self._n_meta, len(self._chunk_indexes), self._t0 or 0, self._t1 or 0)
            + struct.pack("<I", len(cmap)) + cmap)  # fmt: skip
        for op, recs in ((OP_SCHEMA, self._schemas), (OP_CHANNEL, self._channels),
                         (OP_STATISTICS, [stats]), (OP_CHUNK_INDEX, self._chunk_indexes),
                         (OP_METADATA_INDEX, self._metadata_indexes)):  # fmt: skip
            if recs:
                groups.append((op, recs))
        offsets = []
        for op, recs in groups:
            start = self._pos
            self._write(b"".join(recs))
            offsets.append(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, start,
                                                                  self._pos - start)))  # fmt: skip
        summary_offset_start = self._pos
        self._write(b"".join(offsets))
        # Footer CRC 0: "not computed", which the spec allows.
        self._write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, summary_offset_start, 0)))
        self._write(MAGIC)
