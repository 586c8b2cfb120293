"""Ctrl-C during ``vopdata label`` leaves a consistent dataset: every shard relabelled before the
interrupt is in the manifest with its new sha256, ``validate`` finds nothing wrong, ``info``
shows the partial coverage, and the rerun finishes the rest.

The labelling runs in a real process that receives a real SIGINT. To make the moment of the
interrupt land between shards, the child wraps ``label_shard`` with a wait before its third shard
(from the test's own launcher script, not from the package).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

from train.vopsynth import write_dataset

from vopdata.io import read_manifest
from vopdata.io.validate import validate

# Before its third shard (the first two are in the manifest by then) the child waits, up to a
# minute, for the interrupt, so the signal lands between shards however busy the machine is. It
# restores Python's SIGINT handler first: a test run started in the background by a
# non-interactive shell passes SIGINT on as ignored, and the child then labelled all six shards.
LAUNCHER = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
import vopdata.labels.dataset as d
real = d.label_shard
calls = [0]
def slow(*a, **k):
    calls[0] += 1
    if calls[0] == 3:
        time.sleep(60)
    return real(*a, **k)
d.label_shard = slow
from vopdata.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _labelled(ds, label_set: str) -> int:
    m = read_manifest(ds) or {}
    return sum(label_set in s["label_sets"] for s in m.get("shards", []))


def test_interrupted_labelling_keeps_manifest_and_shards_consistent(tmp_path, capsys):
    from vopdata.cli import main

    ds = write_dataset(tmp_path / "ds", shards=6)
    launcher = tmp_path / "slow_label.py"
    launcher.write_text(LAUNCHER)
    label_set = "d12_v4.5_h1.0_r0.35_exact"
    cmd = [sys.executable, str(launcher), "label", str(ds), "--directions", "12", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 120
    while _labelled(ds, label_set) < 2:
        assert proc.poll() is None and time.monotonic() < t_end, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert err.strip() == "vopdata label: interrupted", err
    done = _labelled(ds, label_set)
    assert 2 <= done < 6

    assert validate(str(ds)) == []  # no "sha256 differs from manifest.json"
    assert main(["info", str(ds)]) == 0
    assert f"{label_set} ({done} of 6 shards, " in capsys.readouterr().out

    assert main(["label", str(ds), "--directions", "12", "--quiet"]) == 0
    assert f"{6 - done} shards labelled, {done} already labelled" in capsys.readouterr().out
    assert _labelled(ds, label_set) == 6 and validate(str(ds)) == []
    assert label_set in json.loads((ds / "manifest.json").read_text())["label_sets"]
