"""One writer per dataset folder: an advisory lock that writing verbs take on their folder.

``vopdata label`` and ``vopdata collect`` hold :data:`LOCK_FILE` in the dataset folder for the
whole run, with ``fcntl.flock``. The kernel drops the lock when the holder's file descriptor
closes, so a killed holder (even by SIGKILL) never leaves the folder locked and no stale-lock
cleanup is needed. The file records the holder's pid, host and command, for the message a
second writer prints. Readers (info, validate, train, eval) do not lock.

The lock file is hidden and not a ``*.mcap``, so it is never a shard, never in the manifest and
never part of a dataset's bytes; it is removed when the holder finishes normally.

What is guaranteed: two writers on one host are kept apart, on any filesystem. Across hosts, a
network filesystem carries ``flock`` only in some setups (NFS with a working lock manager and no
``local_lock``/``nolock``, Lustre mounted with ``-o flock``, CephFS), and not on others (sshfs,
CIFS/SMB, NFS with ``local_lock=flock``); from inside a client this cannot be told for sure. So
when the folder is on a network filesystem (found in ``/proc/self/mountinfo``), the writer says
so in one warning line, naming the folder and the filesystem type, and goes on.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import re
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from vopdata.errors import ConfigError, DatasetError, OutputError
from vopdata.io.outputs import check_output, explain_os_error

__all__ = ["LOCK_FILE", "NETWORK_FS", "add_lock_timeout", "dataset_lock", "network_filesystem"]

LOCK_FILE = ".vopdata.lock"
_POLL_S = 0.1

# Filesystem types (as /proc/self/mountinfo names them) whose files other hosts can write.
NETWORK_FS = frozenset({
    "nfs", "nfs4", "cifs", "smb3", "smbfs", "fuse.sshfs", "sshfs", "lustre", "gpfs", "ceph",
    "fuse.ceph", "fuse.ceph-fuse", "glusterfs", "fuse.glusterfs", "9p", "afs", "beegfs",
    "fuse.s3fs", "fuse.gcsfuse", "fuse.rclone", "fuse.juicefs", "ocfs2", "gfs2", "panfs",
    "orangefs", "fuse.lizardfs", "fuse.moosefs", "wekafs",
})  # fmt: skip
# The mount table read; VOPDATA_MOUNTINFO points elsewhere (tests give a fabricated table).
_MOUNTINFO = "/proc/self/mountinfo"


def add_lock_timeout(parser: argparse.ArgumentParser) -> None:
    """Add ``--lock-timeout`` to a writing verb's parser (see :func:`dataset_lock`)."""
    parser.add_argument(
        "--lock-timeout", type=float, default=0.0, metavar="SECONDS",
        help="when another run is writing the same dataset folder, wait up to SECONDS for it "
        "to finish (default 0: refuse at once, naming its pid)",
    )  # fmt: skip


def _unescape(field: str) -> str:
    """A mount point as the kernel writes it (space, tab, newline, backslash as octal escapes)."""
    return re.sub(r"\\([0-7]{3})", lambda m: chr(int(m.group(1), 8)), field)


def network_filesystem(folder: str | os.PathLike[str],
                       mountinfo: str | os.PathLike[str] | None = None) -> str | None:  # fmt: skip
    """The type of the network filesystem that holds ``folder``, or None (local, or unknown).

    Args:
        folder: an existing folder.
        mountinfo: the mount table, in ``/proc/self/mountinfo`` format (default: that file, or
            ``$VOPDATA_MOUNTINFO``); a table that cannot be read means "unknown".

    Returns:
        the filesystem type of the mount that holds ``folder`` (the longest mount point above
        it; the last mounted one where several share it) when that type is in
        :data:`NETWORK_FS`, else None.
    """
    table = mountinfo or os.environ.get("VOPDATA_MOUNTINFO") or _MOUNTINFO
    try:
        lines = Path(table).read_text(errors="replace").splitlines()
    except OSError:
        return None
    target = os.path.realpath(folder)
    best, fstype = -1, None
    for line in lines:
        fields = line.split()
        # id parent major:minor root MOUNTPOINT options [optional...] - FSTYPE source superopts
        if len(fields) < 7 or "-" not in fields[6:]:
            continue
        point = _unescape(fields[4])
        sep = fields.index("-", 6)
        if sep + 1 >= len(fields):
            continue
        inside = target == point or target.startswith(point.rstrip("/") + "/")
        if inside and len(point) >= best:
            best, fstype = len(point), fields[sep + 1]
    return fstype if fstype in NETWORK_FS else None


def _warn_if_network(folder: Path, verb: str) -> None:
    """One warning line when ``folder`` is on a network filesystem (see the module's docstring)."""
    fstype = network_filesystem(folder)
    if fstype is not None:
        print(f"{verb}: warning: {folder} is on {fstype}, a network filesystem: the lock keeps "
              f"writers on this host apart, but writers on other hosts only if {fstype} carries "
              "flock locks between hosts; run one writer per folder across hosts",
              file=sys.stderr, flush=True)  # fmt: skip


def _holder(path: Path) -> str:
    """Who holds the lock, as 'pid N (command)', from the lock file the holder wrote."""
    deadline = time.monotonic() + 1.0  # the holder writes its record right after locking
    while True:
        try:
            rec = json.loads(path.read_text())
            host = "" if rec["host"] == socket.gethostname() else f" on {rec['host']}"
            return f"pid {int(rec['pid'])}{host} ({rec['command']})"
        except (OSError, ValueError, KeyError, TypeError):
            if time.monotonic() > deadline:
                return "another process"
            time.sleep(0.02)


def _try_lock(path: Path) -> int | None:
    """The open, flock-ed descriptor of ``path``, or None when another process holds it."""
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        except BaseException:
            os.close(fd)
            raise
        # A holder unlinks the file before it unlocks: a lock won on that unlinked file would
        # exclude nobody, so check that the name still leads to the locked file.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextlib.contextmanager
def dataset_lock(folder: str | os.PathLike[str], *, timeout: float = 0.0,
                 command: str | None = None, verb: str = "vopdata",
                 flag: str = "--out") -> Iterator[Path]:  # fmt: skip
    """Hold the dataset folder's write lock for the duration of the block.

    Args:
        folder: the dataset folder; created when missing (and removed again on exit if the
            block left nothing in it, so a refused or failed run leaves no empty folder).
        timeout: seconds to wait for another holder (0: refuse at once; ``inf``: no limit).
        command: recorded for the message another writer prints (default: this command line).
        verb: prefix of the one "waiting" line printed on stderr.
        flag: the option that named ``folder``, for the messages.

    Yields:
        the lock file's path.

    Raises:
        DatasetError: another process holds the lock (at once, or after ``timeout`` s).
        OutputError: ``folder`` is not a folder, or cannot be created or written.
        ConfigError: ``timeout`` is negative or NaN.
    """
    if not timeout >= 0:
        raise ConfigError(f"--lock-timeout: must be >= 0 seconds, got {timeout}")
    # The same checks, and the same messages, as every other output of the verbs.
    folder = check_output(folder, flag=flag, kind="folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(explain_os_error(exc, folder)) from None
    path = folder / LOCK_FILE
    try:
        fd = _try_lock(path)
        if fd is None:
            who = _holder(path)
            if timeout == 0:
                raise DatasetError(
                    f"{folder}: locked by {who}, which is writing this dataset; wait for it to "
                    "finish, or pass --lock-timeout SECONDS to wait for it"
                )
            print(f"{verb}: {folder} is locked by {who}; waiting up to {timeout:g} s "
                  "(--lock-timeout)", file=sys.stderr, flush=True)  # fmt: skip
            deadline = time.monotonic() + timeout
            while fd is None:
                if time.monotonic() >= deadline:
                    raise DatasetError(
                        f"{folder}: still locked by {_holder(path)} after {timeout:g} s; wait "
                        "for it to finish, or pass a longer --lock-timeout"
                    )
                time.sleep(_POLL_S)
                fd = _try_lock(path)
    except OSError as exc:
        _remove_if_empty(folder, created)
        raise DatasetError(f"{path}: cannot create the lock file ({exc.strerror}); pass a "
                           "writable dataset folder") from None  # fmt: skip
    except BaseException:
        _remove_if_empty(folder, created)
        raise
    try:
        rec = {"pid": os.getpid(), "host": socket.gethostname(),
               "command": command or " ".join(["vopdata", *sys.argv[1:]])}  # fmt: skip
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(rec).encode())
        _warn_if_network(folder, verb)
        yield path
    finally:
        # Unlink while still holding the lock (see _try_lock), then unlock by closing.
        path.unlink(missing_ok=True)
        os.close(fd)
        _remove_if_empty(folder, created)


def _remove_if_empty(folder: Path, created: bool) -> None:
    if created:
        with contextlib.suppress(OSError):
            folder.rmdir()  # only succeeds when empty
