"""A vectorised codec for CDR messages whose layout is fixed within a batch.

Messages of one channel usually share one layout: the same string and sequence lengths, hence the
same byte offset for every field. Such a batch is a (N, L) uint8 array, and every field is a
strided column of it, so encoding and decoding need no per-message Python. Rows whose lengths
differ from the batch's layout are reported back, for a per-message decoder to handle.

Offsets follow XCDR1 little-endian (what ROS 2 writes): a 4-byte encapsulation header, then each
primitive aligned to its own size relative to the end of that header.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vopdata import schema
from vopdata.errors import CdrError  # raised here; a ShardError of the one hierarchy

__all__ = [
    "CDR_LE_HEADER",
    "Leaf",
    "Layout",
    "layout_of_message",
    "layout_for_lengths",
    "decode_rows",
    "encode_batch",
    "encode_template",
]

CDR_LE_HEADER = b"\x00\x01\x00\x00"


_DTYPES = {
    "bool": "u1", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1",
    "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4",
    "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}  # fmt: skip


@dataclass(frozen=True)
class Leaf:
    """One primitive field of a flattened layout.

    ``offsets`` holds one byte offset per element of a sequence of nested messages (K of them),
    or a single offset; ``count`` values of ``dtype`` start at each offset. A length prefix of a
    string or sequence is a leaf named ``path#len``; a string's bytes are ``dtype='S'`` leaves.
    """

    name: str
    dtype: str
    offsets: tuple[int, ...]
    count: int
    is_array: bool = False
    per_element: bool = False  # a field of a sequence of nested messages: columns are (N, K)


@dataclass(frozen=True)
class Layout:
    """The byte layout of a message type for given string and sequence lengths."""

    msgtype: str
    size: int
    leaves: dict[str, Leaf]
    lengths: tuple[tuple[str, int], ...]  # (path, length) of every string and sequence


def _align(pos: int, n: int) -> int:
    return pos + (-pos % n)


class _Walker:
    """Walks a message definition, laying out fields; lengths come from ``length(path, pos)``."""

    def __init__(
        self, length: Callable[[str, int], int], version: schema.Version | None = None
    ) -> None:
        self.length = length
        self.version = version  # lay out the definitions as written under this schema version
        self.leaves: dict[str, list[Any]] = {}
        self.lengths: list[tuple[str, int]] = []
        self.element_prefixes: set[str] = set()

    def add(self, name: str, dtype: str, pos: int, count: int, is_array: bool = False) -> None:
        entry = self.leaves.setdefault(name, [dtype, [], count, is_array])
        entry[1].append(pos)

    def walk(self, msgtype: str, pos: int, prefix: str, generic: str) -> int:
        for typ, fname in schema.fields(msgtype, self.version):
            path, gpath = f"{prefix}{fname}", f"{generic}{fname}"
            base, arr = (typ.split("[", 1) + [""])[:2]
            if not arr:
                pos = self.scalar(base, pos, path, gpath)
                continue
            if arr == "]":  # unbounded sequence: uint32 count, then elements
                pos = _align(pos, 4)
                n = self.length(path, pos)
                self.lengths.append((path, n))
                self.add(gpath + "#len", "<u4", pos, 1)
                pos += 4
            else:
                n = int(arr[:-1])
            if base in _DTYPES:
                size = np.dtype(_DTYPES[base]).itemsize
                pos = _align(pos, size) if n else pos
                self.add(gpath, _DTYPES[base], pos, n, is_array=True)
                pos += size * n
            else:
                self.element_prefixes.add(gpath + ".")
                for k in range(n):
                    pos = self.scalar(base, pos, f"{path}[{k}]", gpath)
        return pos

    def scalar(self, base: str, pos: int, path: str, gpath: str) -> int:
        if base == "string":
            pos = _align(pos, 4)
            n = self.length(path, pos)  # includes the terminating NUL
            self.lengths.append((path, n))
            self.add(gpath + "#len", "<u4", pos, 1)
            self.add(gpath, f"S{max(n - 1, 1)}", pos + 4, 1)
            return pos + 4 + n
        if base in _DTYPES:
            size = np.dtype(_DTYPES[base]).itemsize
            pos = _align(pos, size)
            self.add(gpath, _DTYPES[base], pos, 1)
            return pos + size
        return self.walk(base, pos, path + ".", gpath + ".")


def _finish(msgtype: str, walker: _Walker, end: int) -> Layout:
    leaves = {
        name: Leaf(
            name,
            dtype,
            tuple(4 + p for p in offsets),
            count,
            is_array,
            any(name.startswith(p) for p in walker.element_prefixes),
        )
        for name, (dtype, offsets, count, is_array) in walker.leaves.items()
    }
    return Layout(msgtype, 4 + end, leaves, tuple(walker.lengths))


def layout_of_message(msgtype: str, data: bytes, version: schema.Version | None = None) -> Layout:
    """The layout of one serialised message, reading its lengths from the bytes.

    ``version``: the schema version the message was written under (None: the current one);
    fields added after it (``# since`` in the ``.msg``) are not in its bytes.
    """
    if data[:4] != CDR_LE_HEADER:
        raise CdrError(f"data: not little-endian CDR (header {data[:4].hex()})")
    body = memoryview(data)[4:]

    def length(path: str, pos: int) -> int:
        n = int.from_bytes(body[pos : pos + 4], "little")
        # Every element takes at least a byte: a longer count is damage, and would walk for ever.
        if pos + 4 + n > len(body):
            raise CdrError(f"{path}: length {n} at byte {pos + 4} runs past the "
                           f"{len(data)}-byte message")  # fmt: skip
        return n

    w = _Walker(length, version)
    layout = _finish(msgtype, w, w.walk(msgtype, 0, "", ""))
    if layout.size > len(data):  # decoding would read past the message
        raise CdrError(f"a {layout.size}-byte layout in a {len(data)}-byte message")
    return layout


@functools.cache
def layout_for_lengths(msgtype: str, lengths: tuple[tuple[str, int], ...]) -> Layout:
    """The layout for given lengths, e.g. ``(("ranges", 360), ("header.frame_id", 9))``.

    Lengths not named default to 0 (an empty string has length 1 for its NUL).
    """
    table = dict(lengths)

    def length(path: str, _pos: int) -> int:
        return table.get(path, 0)

    w = _Walker(length)
    return _finish(msgtype, w, w.walk(msgtype, 0, "", ""))


def _take(buf: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    idx = starts[:, None] + np.arange(width)  # (N, width)
    return buf[idx]


def decode_rows(
    layout: Layout,
    buf: np.ndarray,
    starts: np.ndarray,
    take: Callable[[np.ndarray, np.ndarray, int], np.ndarray] = _take,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Decode same-layout messages at ``buf[starts[i]:]`` of a flat uint8 buffer into columns.

    ``take(buf, starts, width) -> (N, width) uint8`` gathers bytes; pass a compiled one for speed.
    Only each field's own bytes are copied, once.

    Returns:
        ``(columns, ok)``: ``columns[name]`` is (N,) for scalars, (N, count) for primitive
        sequences and (N, K) for fields of a sequence of K nested messages; ``ok`` (N,) is False
        for rows whose lengths differ from the layout (their columns are garbage).
    """
    out: dict[str, np.ndarray] = {}
    elements = [leaf for leaf in layout.leaves.values() if leaf.per_element]
    if elements:
        # Every field of a sequence of nested messages: one gather of the whole span.
        lo = min(leaf.offsets[0] for leaf in elements)
        hi = max(leaf.offsets[-1] + np.dtype(leaf.dtype).itemsize for leaf in elements)
        block = take(buf, starts + lo, hi - lo)  # (N, span)
    for leaf in layout.leaves.values():
        dt = np.dtype(leaf.dtype)
        if not leaf.per_element:
            raw = take(buf, starts + leaf.offsets[0], dt.itemsize * leaf.count)
            col = raw.view(dt)  # (N, count)
            out[leaf.name] = col if leaf.is_array else col[:, 0]
        else:
            idx = np.asarray(leaf.offsets)[:, None] - lo + np.arange(dt.itemsize)  # (K, size)
            out[leaf.name] = np.ascontiguousarray(block[:, idx]).view(dt)[..., 0]  # (N, K)
    ok = np.ones(starts.shape[0], dtype=bool)
    counts: dict[str, int] = {}
    for path, n in layout.lengths:
        gpath = _generic(path)
        counts[gpath] = counts.get(gpath, 0) + 1
        col = out[gpath + "#len"]
        col = col if col.ndim == 1 else col[:, counts[gpath] - 1]
        ok &= col == n
    return out, ok


def _generic(path: str) -> str:
    # "obstacles[3].x" -> "obstacles.x"
    parts = [p.split("[")[0] for p in path.split(".")]
    return ".".join(parts)


def encode_batch(
    layout: Layout, n: int, columns: dict[str, object], template: np.ndarray | None = None
) -> np.ndarray:
    """Serialise ``n`` messages of one layout from columns.

    Args:
        layout: from :func:`layout_for_lengths`.
        n: number of messages.
        columns: leaf name -> value broadcastable to (n,), (n, count) or (n, K); strings as
            bytes. Leaves not given are zero. Length prefixes are filled from the layout.
        template: (layout.size,) a message of this layout whose bytes every row starts from,
            so fields that never change need not be written per batch (see
            :func:`encode_template`).

    Returns:
        (n, layout.size) uint8, one message per row.
    """
    if template is not None:
        blobs = np.repeat(template.reshape(1, layout.size), n, axis=0)
    else:
        blobs = np.zeros((n, layout.size), dtype=np.uint8)
        blobs[:, :4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
        by_generic: dict[str, list[int]] = {}
        for path, length in layout.lengths:
            by_generic.setdefault(_generic(path), []).append(length)
        for name, lens in by_generic.items():
            _put(blobs, layout.leaves[name + "#len"], np.asarray(lens, dtype="<u4"))
    for name, value in columns.items():
        leaf = layout.leaves.get(name)
        if leaf is None:
            raise KeyError(f"columns: {layout.msgtype} has no field {name!r}")
        _put(blobs, leaf, value)
    return blobs


def encode_template(layout: Layout, constant: dict[str, object]) -> np.ndarray:
    """(layout.size,) one message holding ``constant`` fields (and zeros elsewhere)."""
    return encode_batch(layout, 1, constant)[0]


def _put(blobs: np.ndarray, leaf: Leaf, value: Any) -> None:
    n = blobs.shape[0]
    dt = np.dtype(leaf.dtype)
    if dt.kind == "S":
        raw = np.asarray(value, dtype=dt).reshape(-1).view(np.uint8).reshape(-1, dt.itemsize)
        off = leaf.offsets[0]
        blobs[:, off : off + dt.itemsize] = raw  # broadcasts one string to every row
        return
    k = len(leaf.offsets)
    width = k if leaf.per_element else leaf.count
    wide = leaf.per_element or leaf.is_array
    shape = (n, width) if wide else (n,)
    arr = np.asarray(value, dtype=dt)
    if arr.shape != shape:
        arr = np.broadcast_to(arr, shape)
    raw = np.ascontiguousarray(arr).reshape(n, -1).view(np.uint8)  # (n, width * size)
    if not leaf.per_element:
        off = leaf.offsets[0]
        blobs[:, off : off + dt.itemsize * leaf.count] = raw
        return
    offs = np.asarray(leaf.offsets)
    stride = int(offs[1] - offs[0]) if k > 1 else dt.itemsize
    if k == 1 or (np.diff(offs) == stride).all():  # evenly spaced elements: a strided view
        view: np.ndarray | None
        view = blobs[:, offs[0] : offs[0] + k * stride]
        view = view.reshape(n, k, stride) if stride * k == view.shape[1] else None
        if view is not None:
            view[:, :, : dt.itemsize] = raw.reshape(n, k, dt.itemsize)
            return
    idx = offs[:, None] + np.arange(dt.itemsize)  # (K, size)
    blobs[:, idx.ravel()] = raw
