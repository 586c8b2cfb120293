"""The studies' job pool (``bench/study_cpu_recipe.py``'s ``Stages``, which
``bench/study_models.py`` shares) ends its jobs, and their children, when the study gets SIGTERM.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench"

# A job that starts a grandchild, writes both pids, and sleeps; "stubborn" ignores SIGTERM (and
# so does its grandchild, which inherits SIG_IGN), so only SIGKILL ends it.
JOB = """
import os, signal, subprocess, sys, time
if sys.argv[1] == "stubborn":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
kid = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
with open(sys.argv[2] + ".tmp", "w") as f:
    f.write(f"{os.getpid()} {kid.pid}")
os.replace(sys.argv[2] + ".tmp", sys.argv[2])
time.sleep(120)
"""

RUNNER = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import study_cpu_recipe as st
st.GRACE_S = 2.0
tmp = Path(sys.argv[2])
jobs = [(f"job{k}", [sys.executable, "-c", sys.argv[3], mode, str(tmp / f"pids{k}")],
         tmp / f"job{k}.log") for k, mode in enumerate(["plain", "stubborn", "plain"])]
st.Stages().run_pool(jobs, 2)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (reaped later by whoever adopted it) runs nothing
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_sigterm_ends_every_job_and_its_children(tmp_path):
    runner = subprocess.Popen([sys.executable, "-c", RUNNER, str(BENCH), str(tmp_path), JOB],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    pids: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not all((tmp_path / f"pids{k}").is_file() for k in (0, 1)):
            assert runner.poll() is None and time.monotonic() < deadline, runner.communicate()
            time.sleep(0.1)
        pids = [int(p) for k in (0, 1) for p in (tmp_path / f"pids{k}").read_text().split()]
        assert all(map(_alive, pids))
        t0 = time.monotonic()
        runner.send_signal(signal.SIGTERM)
        out, err = runner.communicate(timeout=60)
        ended_s = time.monotonic() - t0
        assert runner.returncode == 128 + signal.SIGTERM, err
        assert "study: SIGTERM: ending job0, job1 (rerun to resume)" in err
        assert "Traceback" not in err
        deadline = time.monotonic() + 5  # the grandchildren's adopter may reap them a bit later
        while any(map(_alive, pids)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [p for p in pids if _alive(p)]  # jobs, grandchildren, the stubborn pair too
        assert not (tmp_path / "pids2").exists()  # the queued job was never started
        assert 1.5 < ended_s < 30  # the stubborn job had its 2 s grace, then SIGKILL
    finally:
        for pid in [runner.pid, *pids]:
            with contextlib.suppress(ProcessLookupError):
                if _alive(pid):
                    os.kill(pid, signal.SIGKILL)
        runner.wait()
