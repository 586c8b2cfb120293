"""Two writers on one dataset folder: the second refuses or waits; a killed holder frees it.

Every run is a real ``python -m vopdata.cli`` process. The holder is a real ``vopdata label``
that the test freezes with SIGSTOP once it holds the lock, so the overlap is certain.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from synthetic import write_synthetic

from vopdata.io import read_manifest
from vopdata.io.dataset import list_shards
from vopdata.io.lock import LOCK_FILE, dataset_lock
from vopdata.io.validate import validate

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="fcntl.flock is POSIX")

CLI = [sys.executable, "-m", "vopdata.cli"]


def _env(tmp_path) -> dict[str, str]:
    return {**os.environ, "VOPDATA_CACHE_DIR": str(tmp_path / "cache")}


def _frozen_holder(tmp_path, ds) -> subprocess.Popen:
    """A `vopdata label DS` process stopped (SIGSTOP) while it holds the folder's lock."""
    lock = ds / LOCK_FILE
    for _ in range(5):  # a holder that finishes before it can be frozen is simply retried
        p = subprocess.Popen([*CLI, "label", str(ds), "--quiet"],
                             env=_env(tmp_path), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)  # fmt: skip
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            try:
                if json.loads(lock.read_text())["pid"] == p.pid:
                    p.send_signal(signal.SIGSTOP)
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.002)
        if p.poll() is None and lock.is_file():
            return p
        p.kill()
        p.communicate()
        # It labelled everything before it could be frozen: relabel from scratch next time.
        write_synthetic(ds)
    pytest.fail("could not catch the label run while it held the lock")


@pytest.fixture
def ds(tmp_path):
    return write_synthetic(tmp_path / "ds")


def test_second_writer_refuses_naming_the_pid_or_waits_and_succeeds(tmp_path, ds, capsys):
    from vopdata.errors import DatasetError

    holder = _frozen_holder(tmp_path, ds)
    try:
        # Second writers at once (each CLI start takes seconds): label and both collectors
        # refuse, one more label waits until the holder is done.
        refusers = [
            subprocess.Popen([*CLI, *argv, "--quiet"], env=_env(tmp_path), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
            for argv in (["label", str(ds)],
                         ["collect", "sim", "--out", str(ds), "--shards", "1", "--no-label"],
                         ["collect", "bag", str(tmp_path / "x.bag"), "--out", str(ds)])
        ]  # fmt: skip
        waiter = subprocess.Popen([*CLI, "label", str(ds), "--quiet", "--lock-timeout", "120"],
                                  env=_env(tmp_path), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)  # fmt: skip
        for p in refusers:
            _, err = p.communicate(timeout=120)
            assert p.returncode == 2 and "Traceback" not in err, err
            lines = err.strip().splitlines()
            assert len(lines) == 1, err
            assert f"locked by pid {holder.pid} (vopdata label {ds}" in lines[0]
            assert "--lock-timeout SECONDS to wait" in lines[0]
        # A wait that runs out (in this process, against the real holder): one line, then one
        # error.
        capsys.readouterr()
        with pytest.raises(DatasetError, match=rf"still locked by pid {holder.pid} .* after 0.5 s"):
            with dataset_lock(ds, timeout=0.5, verb="vopdata label"):
                pass
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and f"is locked by pid {holder.pid}" in err[0]
        assert "waiting up to 0.5 s" in err[0]
        line = waiter.stderr.readline()
        assert f"is locked by pid {holder.pid}" in line and "waiting up to 120 s" in line
        holder.send_signal(signal.SIGCONT)
        assert holder.wait(timeout=120) == 0
        out, err = waiter.communicate(timeout=120)
        assert waiter.returncode == 0, err
        assert err == "" and "0 shards labelled, 2 already labelled" in out
    finally:
        if holder.poll() is None:
            holder.send_signal(signal.SIGCONT)
            holder.kill()
        holder.communicate()
    # The lock file is gone, and never in the shard list or the manifest; the data is valid.
    assert not (ds / LOCK_FILE).exists()
    assert [f.name for f in list_shards(ds)] == ["shard-00000.mcap", "shard-00001.mcap"]
    assert all(s["path"].endswith(".mcap") for s in read_manifest(ds)["shards"])
    assert validate(str(ds)) == []


def test_a_killed_holder_leaves_the_folder_unlocked(tmp_path, ds):
    holder = _frozen_holder(tmp_path, ds)
    holder.send_signal(signal.SIGKILL)
    holder.communicate()
    assert (ds / LOCK_FILE).is_file()  # the file stays behind, but no lock does
    p = subprocess.run([*CLI, "label", str(ds), "--quiet"], env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "2 shards labelled" in p.stdout
    assert not (ds / LOCK_FILE).exists() and validate(str(ds)) == []


def test_lock_in_process(tmp_path):
    """The library side: a refused lock names the holder; a fresh folder that stays empty goes."""
    from vopdata.errors import ConfigError, DatasetError, OutputError

    new = tmp_path / "new"
    with pytest.raises(DatasetError, match=rf"new: locked by pid {os.getpid()} \(test\)"):
        with dataset_lock(new, command="test"):
            # flock locks are per open file: a second open in this process is refused too.
            with dataset_lock(new):
                pass
    assert not new.exists()  # created for the lock, left empty: removed
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="f: exists and is a file, not a folder"):
        with dataset_lock(tmp_path / "f"):
            pass
    with pytest.raises(OutputError, match=r"/f is a file, not a folder"):
        with dataset_lock(tmp_path / "f" / "sub" / "ds"):
            pass
    with pytest.raises(ConfigError, match="--lock-timeout: must be >= 0"):
        with dataset_lock(tmp_path, timeout=-1):
            pass


def _mountinfo(tmp_path, rows: list[tuple[str, str]]) -> str:
    """A fabricated /proc/self/mountinfo with one row per (mount point, filesystem type)."""
    lines = [f"{20 + k} 1 0:{k} / {point.replace(' ', chr(92) + '040')} rw,relatime shared:{k} "
             f"- {fstype} server:/export rw" for k, (point, fstype) in enumerate(rows)]  # fmt: skip
    path = tmp_path / "mountinfo"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_network_filesystem_from_a_fabricated_mount_table(tmp_path):
    from vopdata.io.lock import network_filesystem

    ds = tmp_path / "my data" / "ds"
    ds.mkdir(parents=True)
    nested = str(tmp_path / "my data")
    table = _mountinfo(tmp_path, [("/", "ext4"), (str(tmp_path), "nfs4"), (nested, "tmpfs")])
    # The longest mount point above the folder wins (here a local tmpfs inside an NFS mount).
    assert network_filesystem(ds, table) is None
    assert network_filesystem(tmp_path, table) == "nfs4"
    for fstype in ("nfs", "cifs", "smb3", "fuse.sshfs", "lustre", "gpfs", "ceph"):
        table = _mountinfo(tmp_path, [("/", "ext4"), (nested, fstype)])
        assert network_filesystem(ds, table) == fstype
    # Mounted twice at one point: the last mount is the one seen.
    table = _mountinfo(tmp_path, [("/", "ext4"), (nested, "nfs"), (nested, "xfs")])
    assert network_filesystem(ds, table) is None
    # A sibling whose name starts the same is not inside the mount.
    table = _mountinfo(tmp_path, [("/", "ext4"), (str(tmp_path / "my"), "nfs")])
    assert network_filesystem(ds, table) is None
    # An unreadable or garbled table means "unknown": no warning.
    assert network_filesystem(ds, tmp_path / "missing") is None
    (tmp_path / "garbled").write_text("not a mount table\n\n1 2 3\n")
    assert network_filesystem(ds, tmp_path / "garbled") is None
    # This machine's own table: its test folder is local.
    assert network_filesystem(tmp_path) is None


def test_a_writer_on_a_network_filesystem_warns_in_one_line(tmp_path, ds):
    table = _mountinfo(tmp_path, [("/", "ext4"), (str(tmp_path), "nfs4")])
    p = subprocess.run([*CLI, "label", str(ds), "--quiet"],
                       env={**_env(tmp_path), "VOPDATA_MOUNTINFO": table},
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith(f"vopdata label: warning: {ds} is on nfs4, a network filesystem")
    assert "writers on this host apart" in lines[0] and "one writer per folder" in lines[0]
    assert validate(str(ds)) == [] and not (ds / LOCK_FILE).exists()
    # The same folder on a local filesystem: nothing said.
    write_synthetic(ds)
    p = subprocess.run([*CLI, "label", str(ds), "--quiet"], env=_env(tmp_path),
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0 and p.stderr == "", p.stderr
