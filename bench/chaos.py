"""A bounded fault run of the whole pipeline through the real CLI, checked against a clean run.

The pipeline (tiny: 4 shards of 2 envs x 30 steps, a 24-direction label set, a tiny VOP-Net for
30 steps)::

    vopdata collect sim --workers 2 -> vopdata label -> vopdata train --stream -> vopdata eval
    -> vopdata export

runs twice in a temp folder: once straight, once while faults are injected, each fault followed
by the same command again (a resume) until the stage completes:

* ``SIGKILL``, ``SIGTERM`` (to the stage's process, as ``kill`` or a scheduler sends them) and
  ``SIGINT`` (to its whole process group, as Ctrl-C in a terminal), at a random moment within
  the stage's clean duration;
* a full disk mid-write: ``RLIMIT_FSIZE`` set in the child (Python ignores ``SIGXFSZ``, so a write
  past the limit fails with ``EFBIG``, as one past a full disk fails with ``ENOSPC``) at a random
  size;
* a truncated or bit-flipped shard between stages: the next stage must refuse, naming the shard
  (no traceback); the shard is then restored from a copy (before ``train``/``eval``) or deleted
  and collected again (before ``label``), and the pipeline goes on.

At the end it compares with the straight run: shards and manifest byte for byte (the labels live
in the shards), the final weights and the export's tensors bit for bit, the eval JSON, then runs
``vopdata validate``, looks for temp files and for processes left in any stage's process group.
It prints a table and ``lost: N``; the exit status is 0 only when nothing is lost or left.

    python bench/chaos.py --faults 30 --seed 0
"""

from __future__ import annotations

import argparse
import collections
import filecmp
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

STAGES = ("collect", "label", "train", "eval", "export")
SIGNALS = {"SIGKILL": signal.SIGKILL, "SIGTERM": signal.SIGTERM, "SIGINT": signal.SIGINT}
KINDS = (*SIGNALS, "full-disk")
CORRUPTIONS = ("truncate", "bit-flip")
STAGE_TIMEOUT_S = 300.0
TRAIN = {
    "model": {"width": 0.25, "stem_channels": 8, "head_channels": 4, "hidden": 32},
    "batch_size": 16, "max_steps": 30, "warmup_steps": 2, "eval_every": 10, "ckpt_every": 10,
    "log_every": 1, "num_threads": 1, "device": "cpu", "seed": 0,
}  # fmt: skip
TEMP_PATTERNS = ("*.tmp*", ".*tmp*", "*.partial", ".vopdata.lock")


def _commands(root: Path) -> dict[str, list[str]]:
    """Each stage's command line, writing under ``root`` (the same line resumes it)."""
    cli = [sys.executable, "-m", "vopdata.cli"]
    ds, run = str(root / "ds"), root / "run"
    cfg = root / "train.json"
    if not cfg.exists():
        cfg.write_text(json.dumps({"train": TRAIN}))
    return {
        "collect": [*cli, "collect", "sim", "--out", ds, "--shards", "4", "--envs", "2",
                    "--steps", "30", "--workers", "2", "--seed", "3", "--chain-shards", "1",
                    "--warmup-steps", "5", "--no-label", "--quiet"],
        "label": [*cli, "label", ds, "--directions", "24", "--quiet"],
        "train": [*cli, "train", ds, "--out", str(run), "--stream", "--config", str(cfg),
                  "--quiet"],
        "eval": [*cli, "eval", str(run / "last.pt"), ds, "--json", "--device", "cpu"],
        "export": [*cli, "export", str(run / "last.pt"), "--out", str(root / "model.pt")],
    }  # fmt: skip


def _group_members(pgid: int) -> list[int]:
    """Live (not zombie) processes whose process group is ``pgid``."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        rest = stat[stat.rindex(")") + 2 :].split()  # state ppid pgrp ...
        if int(rest[2]) == pgid and rest[0] != "Z":
            pids.append(int(entry))
    return pids


@dataclass
class Outcome:
    """One run of one stage."""

    rc: int
    out: str
    err: str
    seconds: float
    landed: bool  # the fault reached a running process (or filled the disk)
    left: list[int] = field(default_factory=list)  # processes left in its group


def _run(cmd: list[str], env: dict[str, str], *, fault: str | None = None, delay: float = 0.0,
         fsize: int | None = None) -> Outcome:  # fmt: skip
    """Run one stage in its own session; send ``fault`` after ``delay`` s, or cap file sizes."""

    def limit() -> None:
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    t0 = time.monotonic()
    # Output goes to files, not pipes: a leftover child holding a pipe open would hide the
    # leader's exit from communicate(), and hide itself from the check below.
    with tempfile.TemporaryFile("w+") as fout, tempfile.TemporaryFile("w+") as ferr:
        p = subprocess.Popen(cmd, env=env, stdout=fout, stderr=ferr, text=True,
                             start_new_session=True, preexec_fn=limit)  # fmt: skip
        landed = False
        if fault in SIGNALS:
            try:
                p.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                landed = True
                if fault == "SIGINT":
                    os.killpg(p.pid, signal.SIGINT)  # Ctrl-C reaches the whole foreground group
                else:
                    os.kill(p.pid, SIGNALS[fault])
        try:
            p.wait(timeout=STAGE_TIMEOUT_S)
            late = ""
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            late = f"\nchaos: killed after {STAGE_TIMEOUT_S:g} s"
        fout.seek(0)
        ferr.seek(0)
        out, err = fout.read(), ferr.read() + late
    if fsize is not None:
        landed = p.returncode != 0 and ("too large" in err or "EFBIG" in err)
    # Children of a killed stage get a moment to notice and exit; whatever stays is a leak.
    deadline = time.monotonic() + 10.0
    left = _group_members(p.pid)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = _group_members(p.pid)
    if left:
        os.killpg(p.pid, signal.SIGKILL)
    return Outcome(p.returncode, out, err, time.monotonic() - t0, landed, left)


def _one_line(text: str) -> str:
    lines = [line for line in text.strip().splitlines() if line.strip()]
    return lines[-1] if lines else ""


def _corrupt(shard: Path, kind: str, rng: random.Random) -> str:
    data = bytearray(shard.read_bytes())
    if kind == "truncate":
        cut = rng.randrange(1, len(data))
        shard.write_bytes(bytes(data[:cut]))
        return f"{shard.name} cut to {cut} of {len(data)} bytes"
    at, bit = rng.randrange(len(data)), rng.randrange(8)
    data[at] ^= 1 << bit
    shard.write_bytes(bytes(data))
    return f"{shard.name} bit {bit} of byte {at} flipped"


@dataclass
class Chaos:
    """The faulted run's book-keeping."""

    injected: collections.Counter = field(default_factory=collections.Counter)  # (kind, stage)
    missed: int = 0  # signals that came after the stage had finished
    resumes: int = 0
    refusals: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # anything that is not as it must be
    left: list[str] = field(default_factory=list)
    tracebacks: list[str] = field(default_factory=list)


def straight(root: Path, env: dict[str, str]) -> dict[str, Outcome]:
    """The uninterrupted reference run."""
    runs = {}
    for stage, cmd in _commands(root).items():
        o = _run(cmd, env)
        if o.rc != 0:
            sys.exit(f"chaos: the straight run's {stage} failed (rc {o.rc}): {_one_line(o.err)}")
        runs[stage] = o
    return runs


def _plan(n: int, rng: random.Random) -> tuple[dict[str, list[str]], dict[str, str]]:
    """``n`` faults: per stage the list of kinds, and the corruptions before some stages."""
    n_corrupt = 2 if n < 30 else 3
    # Every kind at least once (round robin, in a seeded order); stages drawn at random.
    corrupt = [*CORRUPTIONS, *(rng.choice(CORRUPTIONS) for _ in range(n_corrupt - 2))]
    before = dict(zip(("label", "train", "eval")[:n_corrupt], corrupt, strict=True))
    kinds = [KINDS[k % len(KINDS)] for k in range(n - n_corrupt)]
    rng.shuffle(kinds)
    per_stage: dict[str, list[str]] = {s: [] for s in STAGES}
    for kind in kinds:
        # eval writes no file: a file size limit cannot reach it
        stages = [s for s in STAGES if s != "eval"] if kind == "full-disk" else STAGES
        per_stage[rng.choice(stages)].append(kind)
    return per_stage, before


def faulted(root: Path, env: dict[str, str], n: int, seed: int,
            clean: dict[str, Outcome]) -> tuple[Chaos, dict[str, Outcome]]:  # fmt: skip
    """The same pipeline under ``n`` faults, each followed by the same command."""
    rng = random.Random(seed)
    plan, before = _plan(n, rng)
    ch = Chaos()
    cmds = _commands(root)
    final: dict[str, Outcome] = {}
    for stage in STAGES:
        if stage in before:
            _corruption(root, stage, before[stage], cmds, env, rng, ch)
        queue = list(plan[stage])
        scale = 1.0  # shrinks after each fault that came too late (or too large) to land
        runs = 0
        while True:
            runs += 1
            if runs > 3 * len(plan[stage]) + 10:
                ch.problems.append(f"{stage}: not complete after {runs - 1} runs")
                return ch, final
            fault = queue[0] if queue else None
            kw: dict = {}
            if fault in SIGNALS:
                kw = {"fault": fault, "delay": rng.uniform(0.2, scale * clean[stage].seconds)}
            elif fault == "full-disk":
                kw = {"fsize": rng.randrange(256, max(512, int(scale * 256 * 1024)))}
            o = _run(cmds[stage], env, **kw)
            if o.left:
                ch.left.append(f"{stage} after {fault or 'no fault'}: pids {o.left}")
            if "Traceback" in o.err:
                # Python's own traceback for a signal that lands while it starts up is reported;
                # one for anything else is a defect ("never a traceback").
                where = f"{stage} after {fault or 'no fault'}: {_one_line(o.err)}"
                (ch.tracebacks if fault in SIGNALS else ch.problems).append(where)
            if fault is not None and (o.landed or o.rc != 0):
                queue.pop(0)
                ch.injected[(fault, stage)] += 1
                if fault == "full-disk":
                    line = f"{stage} full disk at {kw['fsize']} B: {_one_line(o.err)}"
                    if len(o.err.strip().splitlines()) == 1 and o.landed:
                        ch.refusals.append(line)
                    else:  # a full disk must be said in one line
                        ch.problems.append(f"{line} ({len(o.err.splitlines())} stderr lines)")
            elif fault is not None:
                ch.missed += 1
                scale /= 2
            if o.rc != 0:
                if fault is None:
                    ch.problems.append(f"{stage}: failed, no fault (rc {o.rc}): {_one_line(o.err)}")
                    return ch, final
                ch.resumes += 1
                continue
            if not queue:
                final[stage] = o
                break
    return ch, final


def _corruption(root: Path, stage: str, kind: str, cmds: dict[str, list[str]],
                env: dict[str, str], rng: random.Random, ch: Chaos) -> None:  # fmt: skip
    """Damage a shard before ``stage``; the stage must refuse naming it; then repair it."""
    shards = sorted((root / "ds").glob("*.mcap"))
    shard = rng.choice(shards)
    backup = root / "backup.bin"
    shutil.copyfile(shard, backup)
    what = _corrupt(shard, kind, rng)
    o = _run(cmds[stage], env)
    ch.injected[(kind, stage)] += 1
    said = o.out + o.err
    if o.rc == 0 or shard.name not in said or "Traceback" in said:
        ch.problems.append(f"{stage} took {what}: rc {o.rc}, {_one_line(said)!r}")
    else:
        lines = [ln for ln in o.err.strip().splitlines() if shard.name in ln]
        ch.refusals.append(f"{stage} on {what}: {lines[0] if lines else _one_line(said)}")
    if stage == "label":  # not labelled yet: collect it again
        shard.unlink()
        r = _run(cmds["collect"], env)
        if r.rc != 0 or not shard.exists():
            ch.problems.append(f"recollecting {shard.name} failed: {_one_line(r.err)}")
            shutil.copyfile(backup, shard)
        elif shard.read_bytes() != backup.read_bytes():
            ch.problems.append(f"recollected {shard.name} differs from the one collected first")
    else:
        shutil.copyfile(backup, shard)
    backup.unlink()
    ch.resumes += 1


def _tensors(path: Path, export: bool) -> dict:
    import torch

    if export:
        return dict(torch.jit.load(str(path), map_location="cpu").state_dict())
    from vopdata.models import read_checkpoint

    return read_checkpoint(path)["model_state"]


def compare(ref: Path, got: Path, ref_runs: dict[str, Outcome],
            got_runs: dict[str, Outcome], env: dict[str, str]) -> tuple[int, list[str]]:  # fmt: skip
    """Bytes compared, and what differs, is missing or is left over."""
    import torch

    compared, lost = compare_dataset(ref / "ds", got / "ds")
    for rel, export in (("run/last.pt", False), ("model.pt", True)):
        if not (got / rel).is_file():
            lost.append(f"{rel}: missing")
            continue
        ta, tb = _tensors(ref / rel, export), _tensors(got / rel, export)
        if ta.keys() != tb.keys():
            lost.append(f"{rel}: other tensors")
            continue
        for k in ta:
            if not torch.equal(ta[k], tb[k]):
                lost.append(f"{rel}: {k} differs")
            compared += ta[k].numel() * ta[k].element_size()
    # The eval JSON names the checkpoint it read: compare it with the run folders' names removed.
    if "eval" in got_runs and (ref_runs["eval"].out.replace(str(ref), "ROOT")
                               != got_runs["eval"].out.replace(str(got), "ROOT")):  # fmt: skip
        lost.append("eval: its JSON differs")
    v = _run([sys.executable, "-m", "vopdata.cli", "validate", str(got / "ds")], env)
    if v.rc != 0:
        lost.append(f"validate: rc {v.rc}: {_one_line(v.out + v.err)}")
    lost += [f"temp file left: {p}" for p in temp_files(got)]
    return compared, lost


def compare_dataset(ref: Path, got: Path) -> tuple[int, list[str]]:
    """Bytes compared between two dataset folders' shards and manifests, and what differs."""
    lost: list[str] = []
    compared = 0
    names = sorted(p.name for p in ref.glob("*.mcap")) + ["manifest.json"]
    for name in names:
        a, b = ref / name, got / name
        if not b.is_file():
            lost.append(f"ds/{name}: missing")
        elif not filecmp.cmp(a, b, shallow=False):
            lost.append(f"ds/{name}: differs")
        else:
            compared += a.stat().st_size
    extra = {p.name for p in got.glob("*.mcap")} - set(names)
    lost += [f"ds/{n}: not in the straight run" for n in sorted(extra)]
    return compared, lost


def temp_files(root: Path) -> list[Path]:
    """Temp files and lock files left anywhere under ``root``, relative to it."""
    found = {p for pat in TEMP_PATTERNS for p in root.rglob(pat) if p.is_file()}
    return sorted(p.relative_to(root) for p in found)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", type=int, default=30, help="faults to inject (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the faults' kinds and moments")
    ap.add_argument("--keep", action="store_true", help="keep the temp folder (its path printed)")
    args = ap.parse_args(argv)
    if args.faults < 3:
        ap.error("--faults: at least 3 (two corruptions and one signal or full disk)")
    t0 = time.monotonic()
    top = Path(tempfile.mkdtemp(prefix="vopdata-chaos-"))
    try:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "VOPDATA_CACHE_DIR": str(top / "cache"),
               "PYTHONUNBUFFERED": "1"}  # fmt: skip
        ref, got = top / "straight", top / "faulted"
        ref.mkdir()
        got.mkdir()
        clean = straight(ref, env)
        ch, final = faulted(got, env, args.faults, args.seed, clean)
        compared, lost = compare(ref, got, clean, final, env)
        _report(args, ch, clean, compared, lost, time.monotonic() - t0)
        bad = len(lost) + len(ch.problems) + len(ch.left)
        return 0 if bad == 0 else 1
    finally:
        if args.keep:
            print(f"kept {top}")
        else:
            shutil.rmtree(top, ignore_errors=True)


def _report(args, ch: Chaos, clean: dict[str, Outcome], compared: int, lost: list[str],
            seconds: float) -> None:  # fmt: skip
    kinds = (*KINDS, *CORRUPTIONS)
    w = max(len(k) for k in kinds) + 2
    print(f"chaos run: --faults {args.faults} --seed {args.seed}, {seconds:.0f} s "
          f"(straight pipeline {sum(o.seconds for o in clean.values()):.0f} s)")  # fmt: skip
    print("fault".ljust(w) + "".join(s.rjust(9) for s in STAGES) + "total".rjust(8))
    for kind in kinds:
        row = [ch.injected[(kind, s)] for s in STAGES]
        print(kind.ljust(w) + "".join(str(c).rjust(9) for c in row) + str(sum(row)).rjust(8))
    total = sum(ch.injected.values())
    print(f"faults injected: {total} (and {ch.missed} signals or disk limits that came too late "
          "or too large to land, drawn again)")  # fmt: skip
    print(f"resumes: {ch.resumes}")
    print(f"bytes compared: {compared} (shards, manifest, weights, export tensors)")
    for line in ch.refusals:
        print(f"  refused: {line}")
    for line in ch.tracebacks:
        print(f"  traceback: {line}")
    for line in ch.problems:
        print(f"  PROBLEM: {line}")
    for line in ch.left:
        print(f"  process left: {line}")
    print(f"processes left: {len(ch.left)}")
    for line in lost:
        print(f"  LOST: {line}")
    print(f"lost: {len(lost) + len(ch.problems)}")


if __name__ == "__main__":
    sys.exit(main())
