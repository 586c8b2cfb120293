"""The run log: one JSON object per line in ``RUN/log.jsonl``, optionally mirrored to rerun.

Every record has ``event`` ("start", "resume", "train", "val", "end") and ``time_ns`` (wall
clock). "train" records carry ``step``, ``epoch``, ``samples_seen``, ``loss``, ``iou``,
``mse``, ``lr``, ``grad_norm`` and ``samples_per_s``; "val" records carry ``step``,
``samples_seen`` and the metrics ``iou``, ``mse``, ``fs``, ``fu``, ``loss``. Plotting IoU
against ``samples_seen`` gives the learning curve.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, TextIO

__all__ = ["RunLog", "read_log"]


def _clean(v: Any) -> Any:
    # JSON has no NaN/inf; write them as null rather than emitting invalid JSON.
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return v


class RunLog:
    """Appends JSONL records; a no-op on DDP ranks other than 0.

    Args:
        path: the ``log.jsonl`` file (appended to, so a resumed run continues it).
        enabled: False on non-zero ranks.
        rerun_path: when given, numeric fields of "train"/"val" records are also logged as
            rerun scalars ``train/<key>`` / ``val/<key>`` on a ``step`` timeline into this file.
    """

    def __init__(
        self, path: str | Path, enabled: bool = True, rerun_path: str | Path | None = None
    ):
        self.path = Path(path)
        self.enabled = enabled
        self._fh: TextIO | None = None
        self._rr = None
        if enabled:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
            if rerun_path is not None:
                import rerun as rr

                self._rr = rr.RecordingStream("vopdata_train")
                self._rr.save(str(rerun_path))

    def write(self, event: str, **fields: Any) -> None:
        if not self.enabled:
            return
        rec = {"event": event, "time_ns": time.time_ns(), **fields}
        assert self._fh is not None  # opened in __init__ when enabled
        self._fh.write(json.dumps(_clean(rec), sort_keys=False) + "\n")
        self._fh.flush()
        if self._rr is not None and event in ("train", "val") and "step" in fields:
            import rerun as rr

            self._rr.set_time("step", sequence=int(fields["step"]))
            for k, v in fields.items():
                if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool):
                    self._rr.log(f"{event}/{k}", rr.Scalars(float(v)))

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        if self._rr is not None:
            self._rr.flush()
            self._rr = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: str | Path) -> list[dict[str, Any]]:
    """All records of a ``log.jsonl``; a torn last line (killed mid-write) is skipped."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
