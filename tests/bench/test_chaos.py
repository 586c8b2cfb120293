"""``bench/chaos.py``: the short fault run (10 faults) ends with nothing lost, and its checks can
fail (a differing shard, a missing one, a temp file left, a leftover process are all caught).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))
import chaos  # noqa: E402

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="reads /proc, sends POSIX signals")


# Two to five minutes of faults: `python -m pytest` leaves it out (pyproject's addopts) to keep
# the suite short, and .ci/run runs it as its own step (`python -m pytest -m chaos`).
@pytest.mark.chaos
def test_short_chaos_run_loses_nothing():
    p = subprocess.run([sys.executable, str(BENCH / "chaos.py"), "--faults", "10", "--seed", "0"],
                       capture_output=True, text=True, timeout=1500,
                       env={**os.environ, "PYTHONUNBUFFERED": "1"})  # fmt: skip
    assert p.returncode == 0, p.stdout + p.stderr
    out = p.stdout
    assert re.search(r"^lost: 0$", out, re.M), out
    assert re.search(r"^processes left: 0$", out, re.M), out
    assert re.search(r"^faults injected: 10 ", out, re.M), out
    assert int(re.search(r"^resumes: (\d+)$", out, re.M)[1]) >= 6, out
    assert int(re.search(r"^bytes compared: (\d+)", out, re.M)[1]) > 100_000, out
    # Every kind of fault was injected at least once; both corruptions were refused by name.
    for kind in (*chaos.KINDS, *chaos.CORRUPTIONS):
        row = re.search(rf"^{kind} +((?:\d+ +)+)(\d+)$", out, re.M)
        assert row and int(row[2]) >= 1, (kind, out)
    assert len(re.findall(r"^  refused: (label|train|eval) on shard-\d+\.mcap", out, re.M)) == 2
    assert len(
        re.findall(
            r"^  refused: \w+ full disk at \d+ B: vopdata \w+: error: .*file too large", out, re.M
        )
    ) == int(re.search(r"^full-disk .* (\d+)$", out, re.M)[1])
    assert "Traceback" not in p.stderr, p.stderr


def test_the_checks_catch_what_is_lost(tmp_path):
    ref, got = tmp_path / "ref", tmp_path / "got"
    for d in (ref, got):
        d.mkdir()
        for k in range(3):
            (d / f"shard-0000{k}.mcap").write_bytes(bytes([k]) * 100)
        (d / "manifest.json").write_text("{}")
    assert chaos.compare_dataset(ref, got) == (302, [])
    (got / "shard-00001.mcap").write_bytes(bytes([1]) * 99 + b"\x00")  # same size, other bytes
    (got / "shard-00002.mcap").unlink()
    (got / "shard-00003.mcap").write_bytes(b"x")
    assert chaos.compare_dataset(ref, got)[1] == [
        "ds/shard-00001.mcap: differs", "ds/shard-00002.mcap: missing",
        "ds/shard-00003.mcap: not in the straight run",
    ]  # fmt: skip
    assert chaos.temp_files(tmp_path) == []
    (got / ".shard-00004.mcap.tmp12").write_bytes(b"")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "last.pt.tmp").write_bytes(b"")
    assert chaos.temp_files(tmp_path) == [Path("got/.shard-00004.mcap.tmp12"),
                                          Path("run/last.pt.tmp")]  # fmt: skip


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def test_a_process_left_in_the_stage_group_is_found_and_ended(tmp_path):
    # A stage that exits at once but leaves a child running in its process group.
    code = ("import subprocess, sys; "
            "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])")  # fmt: skip
    t0 = time.monotonic()
    o = chaos._run([sys.executable, "-c", code], dict(os.environ))
    assert o.rc == 0 and len(o.left) == 1, o
    deadline = time.monotonic() + 10
    while _alive(o.left[0]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(o.left[0])  # _run ended the group's leftover with SIGKILL
    assert time.monotonic() - t0 < 30
