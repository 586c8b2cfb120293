"""Navigation outcomes of logged episodes, and the paper's online window (torch-free).

An **episode** is the samples of one (shard group, env, episode id), in time order; a shard
group is the shards one sim chain wrote (:func:`vopdata.io.select.shard_groups`), so an
episode that runs across shards is one episode. It is **whole** when its first sample has
``step == 0``, its steps run 0, 1, 2, ... without a gap and its last sample carries a
termination code (GOAL, COLLISION or TIMEOUT); otherwise it is **cut** (it started before the
first recorded sample, is still running at the end, or lost samples) and is counted apart,
never in a rate.

Per scenario: ``success``, ``collision`` and ``timeout`` are percentages of the whole
episodes; ``v_mean`` is the mean over successful episodes of each episode's mean speed and
``v_peak`` the mean over them of each one's peak speed (m/s, ``|(vx, vy)|`` of the logged robot
state, world frame).

**Progress** of a state towards its goal is the projection of the robot's displacement since
the episode's first sample onto the start-to-goal vector, as a fraction of it::

    progress = (p - p_0) . (g - p_0) / |g - p_0|^2        # p: robot x, y; g: the goal; world frame

For the shipped arenas (start at -x, goal at +x) this is the progress along x. The **online
window** keeps the states of successful whole episodes whose own progress lies in
[0.05, 0.95] (the paper's 5 % - 95 %).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vopdata.records import SampleArrays
from vopdata.schema import ROBOT_VX, ROBOT_VY, ROBOT_X, ROBOT_Y, Termination

__all__ = [
    "ONLINE_WINDOW",
    "EpisodeTable",
    "episode_table",
    "navigation_outcomes",
    "online_mask",
    "progress",
]

ONLINE_WINDOW = (0.05, 0.95)  # fraction of the start-to-goal progress
_NONE, _GOAL = int(Termination.NONE), int(Termination.GOAL)
_COLLISION, _TIMEOUT = int(Termination.COLLISION), int(Termination.TIMEOUT)


@dataclass(frozen=True)
class EpisodeTable:
    """The episodes of a sample set.

    Attributes:
        of_sample: (N,) int64 episode index of every sample.
        order: (N,) int64 sample rows sorted by (episode, time).
        start: (n + 1,) int64 offsets into ``order``: episode i is
            ``order[start[i]:start[i + 1]]``.
        scenario: (n,) str scenario name of each episode.
        whole: (n,) bool.
        outcome: (n,) int8 termination code of the last sample (NONE for a cut episode).
        mean_speed: (n,) float64 m/s.
        peak_speed: (n,) float64 m/s.
    """

    of_sample: np.ndarray
    order: np.ndarray
    start: np.ndarray
    scenario: np.ndarray
    whole: np.ndarray
    outcome: np.ndarray
    mean_speed: np.ndarray
    peak_speed: np.ndarray

    def __len__(self) -> int:
        return int(self.scenario.shape[0])


def episode_table(arr: SampleArrays, groups: Sequence[str] | None = None) -> EpisodeTable:
    """Split ``arr`` into episodes (see the module docstring).

    Args:
        arr: the samples.
        groups: a key per entry of ``arr.shard_paths``; shards with one key are one rollout
            (default: every shard its own).
    """
    n = len(arr)
    paths = arr.shard_paths or tuple(str(i) for i in range(int(arr.shard.max(initial=-1)) + 1))
    keys = list(groups) if groups is not None else list(paths)
    if len(keys) != len(paths):
        raise ValueError(f"groups has {len(keys)} keys for {len(paths)} shards")
    _, group_of_shard = np.unique(np.asarray(keys, dtype=object).astype(str), return_inverse=True)
    g = group_of_shard.reshape(-1)[arr.shard] if n else np.zeros(0, np.int64)
    key = np.stack([g, arr.env.astype(np.int64), arr.episode.astype(np.int64)], axis=1)  # (N, 3)
    _, ep = np.unique(key, axis=0, return_inverse=True) if n else (None, np.zeros(0, np.int64))
    ep = ep.reshape(-1).astype(np.int64)
    order = np.lexsort((arr.time_ns, ep))  # (N,) by episode, then time
    n_ep = int(ep.max(initial=-1)) + 1
    start = np.searchsorted(ep[order], np.arange(n_ep + 1))
    first, last = order[start[:-1]], order[np.maximum(start[1:] - 1, 0)]
    length = np.diff(start)
    # Steps 0, 1, 2, ... in time order: step[k] - k is 0 throughout a gap-free episode.
    pos = np.arange(n) - np.repeat(start[:-1], length)  # (N,) position within its episode
    gap = np.zeros(n_ep, bool)
    np.logical_or.at(gap, ep[order], arr.step[order].astype(np.int64) != pos)
    code = arr.termination[last].astype(np.int8)
    whole = (arr.step[first] == 0) & (code != _NONE) & ~gap
    speed = np.hypot(arr.robot[order, ROBOT_VX], arr.robot[order, ROBOT_VY]).astype(np.float64)
    mean_speed = np.add.reduceat(speed, start[:-1]) / np.maximum(length, 1) if n_ep else speed[:0]
    peak_speed = np.maximum.reduceat(speed, start[:-1]) if n_ep else speed[:0]
    names = np.asarray(arr.scenario_names or ("unknown",), dtype=object)
    scen = names[np.clip(arr.scenario[first], 0, len(names) - 1)].astype(str)
    return EpisodeTable(
        of_sample=ep,
        order=order,
        start=start,
        scenario=scen,
        whole=whole,
        outcome=np.where(whole, code, _NONE).astype(np.int8),
        mean_speed=mean_speed,
        peak_speed=peak_speed,
    )


def _rates(t: EpisodeTable, m: np.ndarray) -> dict:
    whole = m & t.whole
    n = int(whole.sum())
    ok = whole & (t.outcome == _GOAL)

    def pct(code: int) -> float | None:
        return 100.0 * int((whole & (t.outcome == code)).sum()) / n if n else None

    return {
        "episodes": n,
        "cut": int((m & ~t.whole).sum()),
        "success": pct(_GOAL),
        "collision": pct(_COLLISION),
        "timeout": pct(_TIMEOUT),
        "successful": int(ok.sum()),
        "v_mean": float(t.mean_speed[ok].mean()) if ok.any() else None,
        "v_peak": float(t.peak_speed[ok].mean()) if ok.any() else None,
    }


def navigation_outcomes(t: EpisodeTable) -> dict[str, dict]:
    """Per scenario (sorted) and ``"all"``: episodes, cut, success / collision / timeout (%),
    successful, v_mean and v_peak (m/s; None without a successful episode)."""
    out = {s: _rates(t, t.scenario == s) for s in sorted(set(t.scenario.tolist()))}
    out["all"] = _rates(t, np.ones(len(t), bool))
    return out


def progress(arr: SampleArrays, t: EpisodeTable) -> np.ndarray:
    """(N,) float64 progress of every sample towards its episode's goal (module docstring);
    NaN where the goal sits on the episode's first position."""
    first = t.order[t.start[:-1]]  # (n,) first sample of each episode
    p0 = arr.robot[first][:, [ROBOT_X, ROBOT_Y]].astype(np.float64)[t.of_sample]  # (N, 2)
    g = arr.goal[first].astype(np.float64)[t.of_sample]  # (N, 2) world frame, m
    p = arr.robot[:, [ROBOT_X, ROBOT_Y]].astype(np.float64)
    span = g - p0
    den = np.sum(span * span, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, np.sum((p - p0) * span, axis=1) / den, np.nan)


def online_mask(
    arr: SampleArrays, t: EpisodeTable, window: tuple[float, float] = ONLINE_WINDOW
) -> np.ndarray:
    """(N,) bool: samples of successful whole episodes with progress inside ``window``."""
    lo, hi = window
    pr = progress(arr, t)
    ok_ep = t.whole & (t.outcome == _GOAL)
    with np.errstate(invalid="ignore"):
        return ok_ep[t.of_sample] & (pr >= lo) & (pr <= hi)
