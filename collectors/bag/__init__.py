"""The bag collector: ``vopdata collect bag``, recorded ROS bags converted into shards.

It reads ROS 1 ``.bag`` files, ROS 2 bag folders (sqlite3 or mcap storage) and bare ``.mcap``
files through ``rosbags.highlevel.AnyReader``, resamples each
``sensor_msgs/msg/LaserScan`` (any field of view) onto the dataset's beam layout, interpolates the robot state
(``nav_msgs/msg/Odometry`` or ``geometry_msgs/msg/PoseStamped``) to the scan stamps, and writes
one shard per bag with :class:`vopdata.io.ShardWriter` (obstacles only where the bag has
people tracks, see :mod:`vopdata.collectors.bag.tracks`). See
:mod:`vopdata.collectors.bag.convert` for the conversion rules.
"""

from __future__ import annotations

__all__ = ["BagConfig", "ConvertResult", "convert_bags"]


def __getattr__(name: str):
    # Lazy, so that ``vopdata --help`` does not import rosbags.
    if name in __all__:
        import importlib

        return getattr(importlib.import_module("vopdata.collectors.bag.convert"), name)
    raise AttributeError(name)
