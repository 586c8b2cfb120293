"""The stream's shuffle buffer (rows of the shard being read, a store for the ones before) gives
exactly the batches of a buffer that holds every sample gathered, as the stream did before: the
same positions move the same way, so a streamed run's order and weights do not change."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vopdata.models.inputs import TrainArrays
from vopdata.records import LabelMeta
from vopdata.train.stream import _Buffer, gather_samples


def _shard(rng, n: int, ego: bool) -> TrainArrays:
    hist = np.maximum(np.arange(n)[:, None] - np.arange(2, -1, -1)[None, :], 0)  # (n, 3)
    return TrainArrays(
        scans=torch.from_numpy(rng.normal(size=(n, 4)).astype(np.float32)),
        history=torch.from_numpy(hist.astype(np.int64)),
        labels=torch.from_numpy(rng.normal(size=(n, 2, 2)).astype(np.float32)),
        odom=torch.from_numpy(rng.normal(size=(n, 3)).astype(np.float32)) if ego else None,
        rows=torch.arange(n),
        dropped=0,
        meta=LabelMeta("t", 2, 4.5, 1.0, 0.35),
    )


class _Gathered:
    """The reference: every sample's columns held in the buffer (the earlier design)."""

    def __init__(self) -> None:
        self.cols: list[dict[str, np.ndarray]] = []

    def add(self, part: dict[str, np.ndarray]) -> None:
        n = len(next(iter(part.values())))
        self.cols += [{k: v[i] for k, v in part.items()} for i in range(n)]

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        out = {k: np.stack([self.cols[i][k] for i in idx]) for k in self.cols[0]}
        n, keep = len(self.cols), len(self.cols) - len(idx)
        holes = idx[idx < keep]
        tail = np.arange(keep, n)
        movers = tail[~np.isin(tail, idx)]
        for h, m in zip(holes.tolist(), movers.tolist(), strict=True):
            self.cols[h] = self.cols[m]
        del self.cols[keep:]
        return out


@pytest.mark.parametrize("seed", range(6))
def test_buffer_batches_equal_a_buffer_of_gathered_samples(seed):
    rng = np.random.default_rng(seed)
    ego = bool(seed % 2)
    size, b, piece = int(rng.integers(0, 30)), int(rng.integers(1, 9)), int(rng.integers(1, 20))
    buf, ref = _Buffer(size + b + piece), _Gathered()
    draws = np.random.default_rng([seed, 1])
    batches = 0

    def draw(final: bool) -> None:
        nonlocal batches
        while buf.n >= b and (final or buf.n - b >= size):
            assert buf.n == len(ref.cols)
            idx = draws.choice(buf.n, b, replace=False)
            got, want = buf.take(idx), ref.take(idx)
            assert sorted(got) == sorted(want)
            for k in want:
                assert np.array_equal(got[k], want[k]), k
            batches += 1

    for s in range(int(rng.integers(3, 8))):
        data = _shard(rng, int(rng.integers(0, 60)), ego)
        for pos in range(0, len(data), piece):
            draw(final=False)
            rows = np.arange(pos, min(len(data), pos + piece))
            ids = np.stack([np.full(len(rows), s), rows], axis=1)
            buf.add_rows(data, rows, ids)
            ref.add(gather_samples(data, rows))
        buf.release()
        if s == 2:  # a resumed buffer's gathered samples go straight into the store
            extra = _shard(rng, 5, ego)
            part = gather_samples(extra, np.arange(5))
            buf.add(part, np.stack([np.full(5, 99), np.arange(5)], axis=1))
            ref.add(part)
    draw(final=True)
    assert batches > 0 and buf.n == len(ref.cols) < b
