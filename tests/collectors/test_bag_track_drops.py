"""Tracks are never dropped silently: refused, or counted in the conversion line (issue 27, 4).

The real case: a leg tracker's PoseArray whose headers carry stamp 0 while the scans carry real
stamps, converted with ``--assume-static``; built here with rosbags' writers.
"""

from __future__ import annotations

import json

import numpy as np

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.testing import PEOPLE, people_at, write_synth_bag
from vopdata.collectors.bag.tracks import Track, screen_tracks
from vopdata.io import load_samples
from vopdata.schema import OBS_DYNAMIC, OBS_X, OBS_Y

T0 = 1_700_000_000_000_000_000
HALF = 50_000_000  # the collector's velocity half window


def _tracks_info(out):
    man = json.loads((out / "manifest.json").read_text())
    return man["generator"]["config"]["sources"][0]["tracks"]


def test_unset_track_stamps_are_refused_in_one_line(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "legs.bag", seconds=2.0, odom=False, static=True,
                          tracks="pose_array", tracks_stamp_ns=0)  # fmt: skip
    out = tmp_path / "ds"
    args = ["collect", "bag", str(bag.path), "--out", str(out), "--assume-static",
            "--tracks-topic", "/people_poses"]  # fmt: skip
    assert vopdata_main(args) == 2
    captured = capsys.readouterr()
    scans = bag.scan_time_ns
    first = f"{scans[0] // 10**9}.{scans[0] % 10**9 // 10**6:03d}"
    last = f"{scans[-1] // 10**9}.{scans[-1] % 10**9 // 10**6:03d}"
    assert captured.err.strip().splitlines() == [
        f"vopdata collect: error: {bag.path}: tracks topic /people_poses: none of its 21 messages "
        "falls inside the scans' time span (header stamps: tracks 0.000 to 0.000 s, scans "
        f"{first} to {last} s); its header stamps are unset or on another clock: convert with --time record (the "
        "bag's record time), or name the right topic with --tracks-topic"
    ]
    assert not list(out.glob("shard-*"))  # nothing written that looks complete
    # The fix it names works: record time puts the tracks beside the scans, all used.
    assert vopdata_main([*args, "--time", "record"]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert line.endswith("; 2/2 tracks used (none dropped), 42/42 track observations used "
                         "(none dropped)")  # fmt: skip
    a = load_samples(out, cache=False)
    dyn = (a.obstacles[:, :, OBS_DYNAMIC] == 1).sum(axis=1)
    assert (dyn == 2).all()


def test_tracks_found_by_type_are_checked_too(tmp_path, capsys):
    # No --tracks-topic: the PoseArray topic found by type is checked the same way.
    bag = write_synth_bag(tmp_path / "legs.bag", seconds=1.0, tracks="pose_array",
                          tracks_stamp_ns=5 * 10**9)  # fmt: skip
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(tmp_path / "ds")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "tracks topic /people_poses: none of its 11 messages" in err
    assert "tracks 5.000 to 5.000 s" in err and "--time record" in err


def test_implausible_speeds_are_dropped_and_counted(tmp_path, capsys):
    bag = write_synth_bag(tmp_path / "in.bag", seconds=2.0, tracks="pose_array")
    out = tmp_path / "ds"
    speeds = [float(np.hypot(p[2], p[3])) for p in PEOPLE]  # 0.36 and 0.64 m/s
    assert speeds[0] < 0.5 < speeds[1]
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(out),
                         "--max-track-speed", "0.5"]) == 0  # fmt: skip
    line = capsys.readouterr().out.splitlines()[0]
    assert line.endswith("; 1/2 tracks used (1 faster than 0.5 m/s), 21/42 track observations "
                         "used (21 faster than 0.5 m/s)")  # fmt: skip
    info = _tracks_info(out)
    assert info["tracks"] == 1 and info["tracks_found"] == 2 and info["max_speed"] == 0.5
    assert info["observations_dropped"] == {"faster than 0.5 m/s": 21}
    a = load_samples(out, cache=False)
    for i, t in enumerate(a.time_ns):  # the one circle left is the slow person
        ob = a.obstacles[i]
        dyn = ob[ob[:, OBS_DYNAMIC] == 1]
        assert len(dyn) == 1
        want = people_at((t - T0) * 1e-9)[0][:2]
        np.testing.assert_allclose(dyn[0, [OBS_X, OBS_Y]], want, atol=1e-3)
    # The default bound (5 m/s) keeps both.
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(tmp_path / "d5")]) == 0
    assert "2/2 tracks used (none dropped)" in capsys.readouterr().out
    assert vopdata_main(["collect", "bag", str(bag.path), "--out", str(tmp_path / "x"),
                         "--max-track-speed", "0"]) == 2  # fmt: skip
    assert capsys.readouterr().err.strip().endswith("--max-track-speed 0.0: must be above 0 m/s")


def _walk(n, t0_ns, glitch=None):
    t = t0_ns + np.arange(n, dtype=np.int64) * 100_000_000
    xy = np.stack([np.arange(n) * 0.1, np.zeros(n)], axis=1)  # 1 m/s along x
    if glitch is not None:
        xy[glitch, 1] = 3.0  # one detection 3 m off: 30 m/s to each neighbour
    return t, xy


def test_screen_tracks_counts_every_observation():
    samples = T0 + np.arange(20, dtype=np.int64) * 100_000_000
    t, xy = _walk(10, T0, glitch=4)
    glitchy = Track("a", t, xy)
    t2, xy2 = _walk(5, T0 + 10 * 10**9)  # 10 s after the samples: touches none
    late = Track("b", t2, xy2)
    lone = Track("c", np.array([T0 + 50_000_000]), np.zeros((1, 2)))  # between two samples
    t3, xy3 = _walk(6, T0)
    given = Track("d", t3, xy3, v=np.tile([6.0, 0.0], (6, 1)))  # a tracker's own 6 m/s
    kept, info = screen_tracks([glitchy, late, lone, given], samples, 5.0, HALF)
    assert [k.key for k in kept] == ["a"]
    assert len(kept[0].time_ns) == 9 and 4 not in (kept[0].time_ns - T0) // 100_000_000
    assert info["tracks_used"] == 1 and info["observations_used"] == 9
    assert info["tracks_dropped"] == {
        "outside the scans' time span": 1, "present at no sample (one observation, or gaps over "
        "0.5 s)": 1, "faster than 5 m/s": 1,
    }  # fmt: skip
    assert info["observations_dropped"] == {
        "faster than 5 m/s": 1 + 6, "outside the scans' time span": 5,
        "of tracks present at no sample": 1,
    }  # fmt: skip
    total = 10 + 5 + 1 + 6
    assert info["observations_used"] + sum(info["observations_dropped"].values()) == total
