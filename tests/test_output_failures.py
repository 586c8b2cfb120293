"""Every verb that writes fails in one line, and leaves no partial file that looks complete, when
its output cannot be written: a folder without write permission, a parent that is a file, a
path that exists as the wrong kind (a folder where a file goes, or the reverse), a full disk.

A full disk is simulated with RLIMIT_FSIZE (writes past the limit fail with EFBIG, as they fail
with ENOSPC on a full disk; Python ignores SIGXFSZ). A folder without write permission needs a
process without CAP_DAC_OVERRIDE when the tests run as root: those cases run in one child
process started through ``setpriv``.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("mujoco")
from train.vopsynth import tiny_config, write_dataset  # noqa: E402

from vopdata.cli import main  # noqa: E402

COLLECT = ["collect", "sim", "--scenario", "training", "--shards", "1", "--envs", "2",
           "--steps", "20", "--quiet", "--out"]  # fmt: skip


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("outfail")
    ds = write_dataset(root / "ds", shards=3)
    cfg = root / "c.json"
    cfg.write_text(json.dumps({"train": tiny_config(max_steps=2).to_dict()}))
    assert (
        main(["train", str(ds), "--out", str(root / "run"), "--config", str(cfg), "--quiet"]) == 0
    )
    return root, ds, cfg, root / "run" / "best.pt"


def _commands(ds: Path, cfg: Path, ckpt: Path, out: Path, label_ds: Path) -> dict[str, list[str]]:
    """verb -> argv writing to ``out`` (a folder for collect/train/demo, a file otherwise)."""
    return {
        "collect": [*COLLECT, str(out)],
        "train": ["train", str(ds), "--out", str(out), "--config", str(cfg), "--quiet"],
        "export": ["export", str(ckpt), "--out", str(out.with_suffix(".ts"))],
        "viz": ["viz", str(ds), "--out", str(out.with_suffix(".rrd"))],
        "viz --png": ["viz", str(ds), "--out", str(out.parent / "ok.rrd"), "--png", str(out)],
        "viz --mp4": [
            "viz",
            str(ds),
            "--out",
            str(out.parent / "ok.rrd"),
            "--mp4",
            str(out.with_suffix(".mp4")),
        ],  # fmt: skip
        "demo": ["demo", "--out", str(out)],
        "label": ["label", str(label_ds), "--directions", "12", "--quiet"],
    }


def _one_line(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, (argv, rc, err)
    return err[0]


def _no_partial_files(folder: Path) -> None:
    left = [p.name for p in folder.rglob("*") if ".tmp" in p.name or p.suffix in
            {".mcap", ".pt", ".ts", ".rrd", ".mp4", ".png"}]  # fmt: skip
    assert not left, left


@pytest.mark.parametrize("verb", ["collect", "train", "export", "viz", "viz --png", "viz --mp4",
                                  "demo"])  # fmt: skip
def test_a_parent_that_is_a_file(inputs, tmp_path, capsys, verb):
    _, ds, cfg, ckpt = inputs
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    argv = _commands(ds, cfg, ckpt, blocker / "out", ds)[verb]
    line = _one_line(capsys, argv)
    assert f"{blocker} is a file, not a folder" in line and "Errno" not in line, line
    _no_partial_files(tmp_path)


@pytest.mark.parametrize("verb", ["collect", "train", "export", "viz", "viz --png", "viz --mp4",
                                  "demo"])  # fmt: skip
def test_an_existing_path_of_the_wrong_kind(inputs, tmp_path, capsys, verb):
    _, ds, cfg, ckpt = inputs
    folders_out = verb in {"collect", "train", "demo", "viz --png"}
    out = tmp_path / "out"
    if folders_out:  # a file where the folder goes
        out.write_text("x")
        want = "exists and is a file, not a folder"
    else:  # a folder where the file goes
        for suffix in (".ts", ".rrd", ".mp4"):
            out.with_suffix(suffix).mkdir()
        want = "is a folder; name the file to write"
    line = _one_line(capsys, _commands(ds, cfg, ckpt, out, ds)[verb])
    assert want in line, line


@pytest.mark.parametrize("verb", ["collect", "train", "export", "viz", "viz --mp4", "label"])
def test_a_full_disk(inputs, tmp_path, capsys, verb):
    _, ds, cfg, ckpt = inputs
    label_ds = tmp_path / "label_ds"
    shutil.copytree(ds, label_ds)
    before = {p.name: p.read_bytes() for p in label_ds.glob("*.mcap")}
    out = tmp_path / "o" / "out"
    out.parent.mkdir()
    argv = _commands(ds, cfg, ckpt, out, label_ds)[verb]
    # viz writes a 0.16 MB recording before the 0.26 MB video: let that one through.
    limit = 200_000 if verb == "viz --mp4" else 20_000
    if verb.startswith("viz"):
        # rerun keeps process-wide state that a failed sink can leave stuck: its own process.
        def cap():
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))

        proc = subprocess.run([sys.executable, "-m", "vopdata.cli", *argv], capture_output=True,
                              text=True, timeout=300, preexec_fn=cap)  # fmt: skip
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr)
        line = lines[0]
    else:
        soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
        try:
            line = _one_line(capsys, argv)
        finally:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert "free some space or write elsewhere" in line or "free some space or choose" in line
    assert "Errno" not in line, line
    if verb == "label":  # the shards are as they were, and no temp file is left
        assert {p.name: p.read_bytes() for p in label_ds.glob("*.mcap")} == before
        assert not list(label_ds.glob("*.tmp*"))
        return
    left = [p for p in out.parent.rglob("*") if ".tmp" in p.name or p.suffix in
            {".mcap", ".pt", ".ts", ".mp4", ".png"}]  # fmt: skip
    if verb.startswith("viz --"):
        left = [p for p in left if p.name != "ok.rrd"]  # written before the limit was hit
    assert not left, left


def test_a_full_disk_for_the_stills(inputs, tmp_path):
    """A still is smaller than the recording written before it: write the stills alone."""
    pytest.importorskip("cv2")
    from vopdata.errors import OutputError
    from vopdata.viz.episode import load_episode
    from vopdata.viz.stills import StillConfig, write_pngs

    ep = load_episode(inputs[1])
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, hard))
    try:
        with pytest.raises(OutputError, match="free some space or write elsewhere"):
            write_pngs(ep, tmp_path / "stills", None, StillConfig())
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert not list((tmp_path / "stills").iterdir())


DRIVER = """
import json, sys
from contextlib import redirect_stderr
from io import StringIO
from vopdata.cli import main
out = {}
for verb, argv in json.loads(sys.argv[1]).items():
    buf = StringIO()
    with redirect_stderr(buf):
        rc = main(argv)
    out[verb] = [rc, buf.getvalue()]
print(json.dumps(out))
"""


def test_a_folder_without_write_permission(inputs, tmp_path):
    root, ds, cfg, ckpt = inputs
    prefix: list[str] = []
    if os.geteuid() == 0:  # root writes anywhere unless the capability is dropped
        setpriv = shutil.which("setpriv")
        if setpriv is None:
            pytest.skip("running as root without setpriv: cannot make a folder unwritable")
        prefix = [setpriv, "--bounding-set=-dac_override,-dac_read_search", "--inh-caps=-all"]
    ro = tmp_path / "ro"
    ro.mkdir()
    label_ds = tmp_path / "label_ds"
    shutil.copytree(ds, label_ds)
    for p in (ro, label_ds):
        p.chmod(0o555)
    cmds = _commands(ds, cfg, ckpt, ro / "out", label_ds)
    try:
        proc = subprocess.run([*prefix, sys.executable, "-c", DRIVER, json.dumps(cmds)],
                              capture_output=True, text=True, timeout=300)  # fmt: skip
    finally:
        for p in (ro, label_ds):
            p.chmod(0o755)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    for verb, (rc, err) in results.items():
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1, (verb, rc, err)
        assert "cannot write in" in lines[0] and "choose a location you can write to" in lines[0]
    assert not list(ro.iterdir())
