"""Hindsight tracks against annotated positions: a ROS bag built from a sim episode carries the
people's true positions as a PoseArray; it is converted, labelled with ``--hindsight`` from its
scans and odometry alone, and the tracks are measured against the annotations."""

from __future__ import annotations

import numpy as np
from sim_bag import distances_to_annotations, read_annotations, write_episode_bag


def test_hindsight_tracks_lie_on_the_annotated_people(tmp_path, capsys):
    from vopdata.cli import main
    from vopdata.io import load_samples
    from vopdata.io.reader import decode_shard, read_estimates

    sim = tmp_path / "sim"
    assert main(["collect", "sim", "--scenario", "square", "--out", str(sim), "--shards", "1",
                 "--envs", "1", "--steps", "200", "--seed", "11", "--quiet"]) == 0  # fmt: skip
    a = load_samples(sim, history=1, cache=False)
    ep, n = np.unique(a.episode, return_counts=True)
    rows = np.flatnonzero(a.episode == ep[np.argmax(n)])
    rows = rows[np.argsort(a.time_ns[rows])]
    assert len(rows) >= 150
    bag = write_episode_bag(tmp_path / "annotated.bag", a.time_ns[rows], a.scans[rows],
                            a.robot[rows], a.obstacles[rows], a.geometry.range_max)  # fmt: skip
    out = tmp_path / "converted"
    assert main(["collect", "bag", str(bag), "--out", str(out), "--quiet"]) == 0
    assert main(["label", str(out), "--hindsight", "--quiet"]) == 0
    assert main(["validate", str(out)]) == 0
    capsys.readouterr()
    shard = out / "shard-00000.mcap"
    cols, est = decode_shard(shard), read_estimates(shard)
    assert len(cols.arrays["time_ns"]) == len(rows)
    ann = read_annotations(bag, cols.arrays["time_ns"])
    d = distances_to_annotations(est.obstacles, ann, cols.arrays["robot"].astype(np.float64))
    matched = d < 0.3
    print(
        f"{len(d)} annotated within 3 m; matched {matched.mean():.3f}; median "
        f"{np.median(d[matched]):.4f} m, p90 {np.percentile(d[matched], 90):.4f} m"
    )
    assert len(d) > 200
    assert matched.mean() > 0.5
    assert np.median(d[matched]) < 0.03 and np.percentile(d[matched], 90) < 0.1
