"""``bench/study_scenarios.py``'s lever table: a target is met only where IoU is at least the
better baseline's and MSE is below both."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import study_scenarios as ss  # noqa: E402

B2, B3 = "baseline 2: cluster-track-VO", "baseline 3: static world"


def _m(iou: float, mse: float) -> dict:
    return {"iou": iou, "mse": mse}


def test_the_lever_table_marks_only_environments_where_both_targets_hold() -> None:
    rows = [
        ("forest", "a", _m(0.94, 0.08)), ("forest", "b", _m(0.93, 0.07)),
        ("forest", B2, _m(0.87, 0.27)), ("forest", B3, _m(0.936, 0.12)),
        ("square", "a", _m(0.80, 0.30)), ("square", "b", _m(0.81, 0.50)),
        ("square", B2, _m(0.794, 0.45)), ("square", B3, _m(0.64, 0.70)),
    ]  # fmt: skip
    lines = ss._lever_table(rows, ["forest", "square"], ["a", "b"])
    a = next(x for x in lines if x.startswith("| a |"))
    b = next(x for x in lines if x.startswith("| b |"))
    # a: IoU and MSE beat both baselines in both; b: IoU short in forest, MSE not below in square.
    assert a == "| a | **0.940 / 0.080** | **0.800 / 0.300** | 2 of 2 |"
    assert b == "| b | 0.930 / 0.070 | 0.810 / 0.500 | 0 of 2 |"
    assert lines[-1] == "| better baseline (IoU) | 0.936 / 0.120 | 0.794 / 0.450 | |"
