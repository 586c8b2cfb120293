"""A non-editable install ships the namespaced packages, the schema files and the recipes."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_contents(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp_path), str(ROOT)],
        check=True, capture_output=True,
    )  # fmt: skip
    (wheel,) = tmp_path.glob("vopdata-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"vopdata"}, tops  # no top-level models/ or collectors/
    for needed in (
        "vopdata/schema_files/VERSION",
        "vopdata/schema_files/vopdata_msgs/msg/ObstacleArray.msg",
        "vopdata/schema_files/ros2/sensor_msgs/msg/LaserScan.msg",
        "vopdata/models/vopnet.py",
        "vopdata/collectors/sim/env.py",
        "vopdata/py.typed",  # PEP 561 marker: checkers of code that imports vopdata read its types
    ):
        assert needed in names, needed
    # Every recipe ships, so scenario names resolve after a non-editable install too.
    for recipe in (ROOT / "datasets").glob("*.yaml"):
        assert f"vopdata/recipes/{recipe.name}" in names, recipe.name
