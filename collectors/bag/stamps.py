"""ROS time stamps as integer nanoseconds (the project's ``*_ns`` time)."""

from __future__ import annotations

__all__ = ["stamp_ns"]


def stamp_ns(stamp) -> int:
    """``builtin_interfaces/Time`` (sec, nanosec) as int ns."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
