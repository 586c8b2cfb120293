"""The model inputs of selected samples: labelled rows as torch tensors, gathered into batches.

:func:`make_train_arrays` keeps the samples of a ``SampleArrays`` labelled in one label set
(:func:`vopdata.io.select.labelled_rows`) and wraps its columns as tensors (the scans without a
copy; the kept samples' histories and labels are copied by the row selection);
:meth:`TrainArrays.gather` builds a batch by fancy indexing (``scans[history[rows]]`` ->
(B, T, N)) with no per-sample Python. The trainer, ``vopdata eval`` and
:func:`vopdata.models.runtime.predict` all read samples this way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from vopdata.errors import DatasetError
from vopdata.io.select import labelled_rows
from vopdata.records import LabelMeta, SampleArrays
from vopdata.schema import ROBOT_X, ROBOT_YAW

__all__ = ["TrainArrays", "make_train_arrays", "odometry"]


def odometry(arr: SampleArrays) -> np.ndarray:
    """(N, 3) world-frame robot pose x, y, yaw per row: what the ego-motion option consumes."""
    return np.ascontiguousarray(arr.robot[:, ROBOT_X : ROBOT_YAW + 1], dtype=np.float32)


@dataclass
class TrainArrays:
    """Tensors of one side of the split, indexed by row; batches are gathered from these.

    Attributes:
        scans: (R, N) float32 ranges of every row (history frames index into it).
        history: (S, T) int64 row indices of each kept (labelled) sample, oldest first.
        labels: (S, d, 2) float32 target of each kept sample.
        odom: (R, 3) float32 world pose per row, or None without the ego-motion option.
        rows: (S,) int64 the kept samples' rows in the source SampleArrays.
        dropped: samples dropped because their label is NaN.
        meta: the label set's :class:`LabelMeta`.
    """

    scans: torch.Tensor
    history: torch.Tensor
    labels: torch.Tensor
    odom: torch.Tensor | None
    rows: torch.Tensor
    dropped: int
    meta: LabelMeta

    def __len__(self) -> int:
        return int(self.history.shape[0])

    def to(self, device: torch.device) -> TrainArrays:
        def mv(t):
            return None if t is None else t.to(device)

        return TrainArrays(
            scans=mv(self.scans),
            history=mv(self.history),
            labels=mv(self.labels),
            odom=mv(self.odom),
            rows=self.rows,
            dropped=self.dropped,
            meta=self.meta,
        )

    def nbytes(self) -> int:
        ts = [self.scans, self.history, self.labels] + (
            [self.odom] if self.odom is not None else []
        )
        return sum(t.element_size() * t.nelement() for t in ts)

    def gather(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Batch of samples ``idx`` (indices into the kept samples).

        Returns:
            scans (b, T, N) float32, target (b, d, 2) float32, odom (b, T, 3) or None.
        """
        b, t = idx.shape[0], self.history.shape[1]
        if self.scans.device.type == "cpu":
            # numpy's take is single-threaded: it runs beside the model's intra-op threads
            # without fighting them for cores (torch's parallel gather stalls under load).
            ix = idx.numpy()
            hist = np.take(self.history.numpy(), ix, axis=0).reshape(-1)  # (b * T,) rows
            scans = torch.from_numpy(np.take(self.scans.numpy(), hist, axis=0).reshape(b, t, -1))
            target = torch.from_numpy(np.take(self.labels.numpy(), ix, axis=0))  # (b, d, 2)
            odom = None
            if self.odom is not None:
                odom = torch.from_numpy(np.take(self.odom.numpy(), hist, axis=0).reshape(b, t, 3))
            return scans, target, odom  # scans (b, T, N)
        flat = self.history.index_select(0, idx).reshape(-1)  # (b * T,) rows
        # The same gather as scans[history[idx]], as index_select on flat row indices.
        scans = self.scans.index_select(0, flat).reshape(b, t, -1)  # (b, T, N)
        target = self.labels.index_select(0, idx)  # (b, d, 2)
        odom = None if self.odom is None else self.odom.index_select(0, flat).reshape(b, t, 3)
        return scans, target, odom


def make_train_arrays(
    arr: SampleArrays,
    label_set: str,
    *,
    ego_motion: bool,
    history: int | None = None,
    what: str = "DATA",
) -> TrainArrays:
    """Keep the samples labelled in ``label_set`` and wrap the columns as tensors.

    ``history`` T' <= T uses the last T' columns of ``arr.history``, which are exactly the
    T'-frame histories (the clamping at episode starts is the same), so one load serves a
    T = 1 model and the 5-frame tracking baseline alike.

    Raises:
        DatasetError: the label set is missing or no sample carries a label.
    """
    if label_set not in arr.labels:
        raise DatasetError(
            f"{what}: has no label set {label_set!r} (present: "
            f"{', '.join(sorted(arr.labels)) or 'none'}); label it with `vopdata label`"
        )
    labels = arr.labels[label_set]  # (N, d, 2)
    rows, dropped = labelled_rows(arr, label_set)
    if rows.size == 0:
        raise DatasetError(f"{what}: no sample carries a label of set {label_set!r}")
    scans = torch.from_numpy(np.ascontiguousarray(arr.scans, dtype=np.float32))  # (R, N)
    t_all = arr.history.shape[1]
    t = t_all if history is None else history
    if not 1 <= t <= t_all:
        raise ValueError(f"history={t}: the samples were loaded with T={t_all}")
    hist = arr.history[rows][:, t_all - t :]  # (S, T') the last T' frames
    hist_t = torch.from_numpy(np.ascontiguousarray(hist, dtype=np.int64))  # (S, T')
    target = torch.from_numpy(np.ascontiguousarray(labels[rows], dtype=np.float32))  # (S, d, 2)
    odom = torch.from_numpy(odometry(arr)) if ego_motion else None
    return TrainArrays(
        scans=scans,
        history=hist_t,
        labels=target,
        odom=odom,
        rows=torch.from_numpy(rows),
        dropped=dropped,
        meta=arr.label_meta[label_set],
    )
