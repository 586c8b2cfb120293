"""The one place that reads rerun recordings back (rerun-sdk 0.41: ``rerun.chunk.RrdReader``).

rerun's read-back API changes between minor versions (0.2x had ``rerun.dataframe``, 0.41 has
chunk readers), so everything that reads an ``.rrd`` goes through :func:`read_recording`, which
returns plain numpy/python data. Porting to another rerun version means changing this file only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vopdata.errors import VopdataError

__all__ = ["EntityData", "RecordingData", "SUPPORTED", "read_recording"]

SUPPORTED = ">=0.41,<0.42"


@dataclass
class EntityData:
    """One entity's rows, merged over its chunks and sorted by the ``sort_by`` timeline.

    Attributes:
        times: timeline -> (rows,) int64 (ns for time-like timelines, the value for sequences).
        components: component id (``"Points2D:positions"``) -> one entry per row: a numpy array
            for numeric data, a python list for anything else, None where the row lacks it.
    """

    path: str
    times: dict[str, np.ndarray] = field(default_factory=dict)
    components: dict[str, list] = field(default_factory=dict)

    @property
    def rows(self) -> int:
        return len(next(iter(self.components.values()), []))


@dataclass
class RecordingData:
    """What an ``.rrd`` holds, as plain data.

    Attributes:
        application_id, recording_id: of the (first) recording store.
        temporal: entity path -> its temporal rows.
        static: entity path -> component id -> value (numpy array or python list).
        views: the default blueprint's views, each ``{"name", "class", "origin", "contents"}``.
    """

    application_id: str
    recording_id: str
    temporal: dict[str, EntityData]
    static: dict[str, dict[str, Any]]
    views: list[dict[str, Any]]

    @property
    def entity_paths(self) -> set[str]:
        return set(self.temporal) | set(self.static)

    def timelines(self) -> set[str]:
        return {t for e in self.temporal.values() for t in e.times}


def _version_ok() -> None:
    import rerun

    major, minor = (int(x) for x in rerun.__version__.split(".")[:2])
    if (major, minor) != (0, 41):
        raise VopdataError(
            f"rerun-sdk {rerun.__version__} installed; vopdata.viz reads recordings with "
            f"rerun-sdk{SUPPORTED} (pip install 'rerun-sdk{SUPPORTED}')"
        )


def _to_rows(col) -> list:
    """A chunk's list-typed component column -> one value per row."""
    out: list[np.ndarray | None] = []
    for row in col.to_pylist():
        if row is None:
            out.append(None)
            continue
        try:
            out.append(np.asarray(row, dtype=np.float64))
        except (TypeError, ValueError):
            out.append(row)
    return out


def _times(col) -> np.ndarray:
    import pyarrow as pa

    if pa.types.is_timestamp(col.type) or pa.types.is_duration(col.type):
        col = col.cast(pa.int64())
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.int64)


def _chunk_columns(chunk):
    """(timeline columns, data columns) of one chunk as name -> arrow array."""
    rb = chunk.to_record_batch()
    times, data = {}, {}
    for i, f in enumerate(rb.schema):
        kind = (f.metadata or {}).get(b"rerun:kind", b"").decode()
        if kind == "index":
            times[f.name] = rb.column(i)
        elif kind == "data":
            data[f.name] = rb.column(i)
    return times, data


def read_recording(path: str | os.PathLike, *, sort_by: str = "step") -> RecordingData:
    """Read an ``.rrd`` with rerun's own reader.

    Args:
        path: the recording file.
        sort_by: timeline that orders each entity's rows (rows without it keep file order).

    Raises:
        VopdataError: wrong rerun version, or the file is not a recording.
    """
    _version_ok()
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise VopdataError(f"{path}: no such recording")
    try:
        reader = RrdReader(path)
        stores = reader.recordings()
    except Exception as exc:  # rerun raises its own error types; keep the message to one line
        raise VopdataError(f"{path}: not a readable rerun recording ({exc})") from exc
    if not stores:
        raise VopdataError(f"{path}: holds no recording store")
    store = stores[0]
    parts: dict[str, list[tuple[dict, dict]]] = {}
    static: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=store):
        ent = chunk.entity_path
        if ent.startswith("/__"):  # recording properties
            continue
        times, data = _chunk_columns(chunk)
        key = ent.lstrip("/")
        if chunk.is_static:
            for name, col in data.items():
                rows = _to_rows(col)
                static.setdefault(key, {})[name] = rows[-1]  # the last static write wins
            continue
        parts.setdefault(key, []).append(
            ({t: _times(c) for t, c in times.items()}, {n: _to_rows(c) for n, c in data.items()})
        )
    temporal = {k: _merge(k, v, sort_by) for k, v in parts.items()}
    views = _read_views(reader)
    return RecordingData(store.application_id, store.recording_id, temporal, static, views)


def _merge(path: str, parts: list[tuple[dict, dict]], sort_by: str) -> EntityData:
    """Concatenate an entity's chunks (which may hold different component subsets)."""
    sizes = [len(next(iter(t.values()))) if t else 0 for t, _ in parts]
    total = sum(sizes)
    timelines = sorted({k for t, _ in parts for k in t})
    comps = sorted({k for _, c in parts for k in c})
    ent = EntityData(path)
    for tl in timelines:
        ent.times[tl] = np.concatenate(
            [
                t.get(tl, np.full(s, np.iinfo(np.int64).min))
                for (t, _), s in zip(parts, sizes, strict=True)
            ]
        )
    for name in comps:
        vals: list = []
        for (_, c), s in zip(parts, sizes, strict=True):
            vals.extend(c.get(name, [None] * s))
        ent.components[name] = vals
    if sort_by in ent.times and total:
        order = np.argsort(ent.times[sort_by], kind="stable")
        ent.times = {k: v[order] for k, v in ent.times.items()}
        ent.components = {k: [v[i] for i in order] for k, v in ent.components.items()}
    # Rows of one instant split over chunks by component: merge rows with equal times.
    if sort_by in ent.times and total:
        t = ent.times[sort_by]
        first = np.r_[True, t[1:] != t[:-1]]
        if not first.all():
            group = np.cumsum(first) - 1
            merged = {k: [None] * int(group[-1] + 1) for k in ent.components}
            for k, v in ent.components.items():
                for g, val in zip(group, v, strict=True):
                    if val is not None:
                        merged[k][g] = val
            ent.components = merged
            ent.times = {k: v[first] for k, v in ent.times.items()}
    return ent


def _read_views(reader) -> list[dict[str, Any]]:
    """The views of the file's blueprint (name, view class, space origin, contents query)."""
    views: dict[str, dict[str, Any]] = {}
    for bp in reader.blueprints():
        for chunk in reader.stream(store=bp):
            ent = chunk.entity_path
            if not ent.startswith("/view/"):
                continue
            _, data = _chunk_columns(chunk)
            vid = ent.split("/")[2]
            v = views.setdefault(vid, {"name": None, "class": None, "origin": None, "contents": []})
            for name, col in data.items():
                val = col.to_pylist()[-1]
                val = val[0] if isinstance(val, list) and len(val) == 1 else val
                if name == "ViewBlueprint:display_name":
                    v["name"] = val
                elif name == "ViewBlueprint:class_identifier":
                    v["class"] = val
                elif name == "ViewBlueprint:space_origin":
                    v["origin"] = val
                elif name == "ViewContents:query":
                    v["contents"] = val if isinstance(val, list) else [val]
    return list(views.values())
