"""Start-up time of the ``vopdata`` command line, against ``python -c pass`` in the same run.

Each command runs ``--runs`` times in a fresh subprocess, the commands interleaved (so drifts in
machine load hit all of them alike); the table gives the median and the minimum wall time, the
median minus the baseline's, and the heavy modules the command left in ``sys.modules`` (one
extra run through ``vopdata.cli.main`` in a fresh interpreter). The dataset is the test suite's
synthetic one (2 shards x 3 envs x 12 steps, 36 beams), labelled once before timing, so
``info``, ``validate``, ``label`` (finds it labelled) and ``eval baseline:static`` time their
start and a small read, not a big dataset. Targets (issue 25): ``vopdata --help`` <= 0.5 s; the
torch-free verbs import no torch.

    python bench/bench_cli_start.py [--runs 7] [--data DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "torch._dynamo", "mujoco", "rerun", "ray", "cv2", "numba", "vopdata.io.shard")
TARGET_HELP_S = 0.5

# One verb through vopdata.cli.main, then the heavy modules it imported (stdout: the last line).
PROBE = """
import json, sys, contextlib, io
import vopdata.cli as cli
with contextlib.redirect_stdout(io.StringIO()):
    try:
        rc = cli.main(sys.argv[2:])
    except SystemExit as exc:
        rc = exc.code
print(json.dumps({"rc": rc, "heavy": [m for m in json.loads(sys.argv[1]) if m in sys.modules]}))
"""


WITHOUT_TRAIN = """
import sys, vopdata.cli as cli
del cli._COMMAND_MODULES["vopdata.train.cli"]
sys.exit(cli.main(["--help"]))
"""


def _vopdata() -> list[str]:
    """The console script next to this interpreter (what a user types), else ``-m``."""
    script = Path(sys.executable).with_name("vopdata")
    return [str(script)] if script.exists() else [sys.executable, "-m", "vopdata.cli"]


def _time(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="subprocess runs per command")
    parser.add_argument("--data", type=Path, default=None, help="dataset folder (default: a "
                        "synthetic one in a temp folder)")  # fmt: skip
    args = parser.parse_args()
    tmp = tempfile.TemporaryDirectory()
    data = args.data
    if data is None:
        sys.path.insert(0, str(ROOT / "tests"))
        from synthetic import write_synthetic

        data = write_synthetic(Path(tmp.name) / "ds")
    ds = str(data)
    subprocess.run([*_vopdata(), "label", ds, "--directions", "36", "--quiet"], check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    verbs = {
        "python -c pass": None,
        "vopdata --help": ["--help"],
        "vopdata info DIR": ["info", ds],
        "vopdata validate DIR": ["validate", ds],
        "vopdata label DIR": ["label", ds, "--directions", "36", "--quiet"],
        "vopdata eval baseline:static DIR": ["eval", "baseline:static", ds],
        "vopdata train --help": ["train", "--help"],
        "vopdata export --help": ["export", "--help"],
        "vopdata collect sim --help": ["collect", "sim", "--help"],
    }
    commands = {
        name: [sys.executable, "-c", "pass"] if v is None else [*_vopdata(), *v]
        for name, v in verbs.items()
    }
    # What --help costs without train's parser (vopdata/train/cli.py imports torch while it
    # registers, until it is made light): every other verb's registration, as --help does it.
    commands["vopdata --help, train not registered"] = [sys.executable, "-c", WITHOUT_TRAIN]
    times: dict[str, list[float]] = {name: [] for name in commands}
    for argv in commands.values():  # warm the page cache and numba's cache once
        _time(argv)
    for _ in range(args.runs):
        for name, argv in commands.items():
            times[name].append(_time(argv))
    base = statistics.median(times["python -c pass"])
    print(f"{args.runs} runs each, interleaved; python {sys.version.split()[0]}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(f"{'command':38s} {'median s':>9s} {'min s':>7s} {'- pass':>7s}  heavy modules imported")
    for name in commands:
        med, low = statistics.median(times[name]), min(times[name])
        heavy = "-"
        if verbs.get(name) is not None:
            probe = subprocess.run(
                [sys.executable, "-c", PROBE, json.dumps(HEAVY), *verbs[name]],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            found = json.loads(probe.stdout.strip().splitlines()[-1])
            heavy = ", ".join(found["heavy"]) or "none"
        print(f"{name:38s} {med:9.3f} {low:7.3f} {med - base:7.3f}  {heavy}")
    help_s = statistics.median(times["vopdata --help"])
    verdict = "met" if help_s <= TARGET_HELP_S else "MISSED"
    print(f"target vopdata --help <= {TARGET_HELP_S} s: {verdict} ({help_s:.3f} s)")
    rest = statistics.median(times["vopdata --help, train not registered"])
    print(f"  without train's parser: {rest:.3f} s")


if __name__ == "__main__":
    main()
