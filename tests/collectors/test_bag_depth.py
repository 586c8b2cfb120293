"""Depth images from bags: 16UC1 / 32FC1 decoded, holes inpainted, 22 x 40, the depth topic."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.depth import fill_and_downsample
from vopdata.collectors.bag.testing import DEPTH_F, depth_image, write_synth_bag
from vopdata.io import load_samples
from vopdata.io.validate import validate

TOPIC = "/camera/depth/image_raw"


def _ramp_truth() -> np.ndarray:
    """(40,) the ramp averaged onto 40 columns: 2 m + 2 cm per source column, at each centre."""
    u = (np.arange(40) + 0.5) * 64 / 40 - 0.5
    return 2.0 + 0.02 * u


@pytest.mark.parametrize("fmt, enc", [("ros1", "16UC1"), ("mcap", "32FC1")])
def test_depth_images_filled_and_downsampled(tmp_path, fmt, enc):
    path = tmp_path / ("in.bag" if fmt == "ros1" else "in_mcap")
    bag = write_synth_bag(path, fmt=fmt, seconds=1.0, depth=enc)
    out = tmp_path / "ds"
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(out), "--depth-topic",
                         TOPIC, "--depth-mount-height", "0.4", "--quiet"]) == 0  # fmt: skip
    a = load_samples(out, cache=False)
    g = a.depth_geometry
    assert a.depth.shape == (len(a), 22, 40) and (g.rows, g.cols, g.mount_height) == (22, 40, 0.4)
    assert g.hfov_deg == pytest.approx(np.degrees(2 * np.arctan(32 / DEPTH_F)))  # from K
    err = np.abs(a.depth - _ramp_truth()[None, None, :])
    hole = np.zeros((22, 40), bool)
    hole[8:13, 17:24] = True  # the output pixels the 5 x 6 hole reaches
    assert err[:, ~hole].max() < 0.002 and err[:, hole].max() < 0.02
    assert validate(str(out)) == []
    src = json.loads((out / "manifest.json").read_text())["generator"]["config"]["sources"][0]
    assert src["depth"]["fov"] == "CameraInfo /camera/depth/camera_info"
    assert src["depth"]["max_offset_ns"] <= 34_000_000  # 15 Hz images, nearest to 10 Hz scans


def test_fill_handles_no_valid_pixel_and_range():
    z = np.full((48, 64), np.nan, np.float32)
    assert np.isinf(fill_and_downsample(z, 22, 40, 10.0)).all()
    far = depth_image() + 9.0  # 11 m and beyond: nothing within range_max
    assert np.isinf(fill_and_downsample(far, 22, 40, 10.0)).all()


def test_depth_topic_errors_are_one_line(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=0.5, depth="16UC1")
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(tmp_path / "x"),
                         "--depth-topic", "/scan"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.endswith(
        f"--depth-topic /scan: in {bag.path} it is sensor_msgs/msg/LaserScan; name a "
        "sensor_msgs/msg/Image topic of 16UC1 or 32FC1 depth"
    )
