"""Which verbs start without the heavy dependencies: checked through ``sys.modules``, not timed.

``vopdata info``, ``validate`` and ``label`` run, and every verb's parser registers (``--help``),
without importing torch, mujoco, rerun or ray; the package faces import their modules on first
use only (:mod:`vopdata.lazy`); the optional-extra rule (:mod:`vopdata.extras`) offers a verb
only with its extra and turns a missing extra met at run time into one line.
``bench/bench_cli_start.py`` measures the start-up time itself.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

import vopdata.cli as cli
from vopdata.extras import register_verbs
from vopdata.lazy import face_names

HEAVY = ("torch", "mujoco", "rerun", "ray")

# Runs each argv (a JSON list of argv lists) through vopdata.cli.main in this one fresh
# interpreter and prints, after each, its exit code and the heavy modules imported so far.
RUNNER = textwrap.dedent(
    """
    import json, sys
    import vopdata.cli as cli
    for argv in json.loads(sys.argv[1]):
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # --help
            rc = exc.code
        heavy = [m for m in json.loads(sys.argv[2]) if m in sys.modules]
        print("RESULT " + json.dumps({"argv": argv, "rc": rc, "heavy": heavy}), flush=True)
    """
)


def _run(argvs: list[list[str]]) -> list[dict]:
    proc = subprocess.run(
        [sys.executable, "-c", RUNNER, json.dumps(argvs), json.dumps(HEAVY)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = [json.loads(ln[7:]) for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert [r["argv"] for r in results] == argvs, proc.stdout[-2000:]
    return results


def test_info_validate_and_label_import_no_torch(synthetic_dataset, capsys):
    ds = str(synthetic_dataset)
    argvs = [
        ["info", ds],
        ["info", ds, "--json"],
        ["validate", ds],
        ["label", ds, "--directions", "36", "--quiet"],
        ["info", ds, "--json"],  # now with a label set
    ]
    results = _run(argvs)
    for r in results:
        assert r["rc"] == 0, r
        assert r["heavy"] == [], f"vopdata {' '.join(r['argv'][:1])} imported {r['heavy']}"
    # The verbs really ran: the label set is there afterwards.
    assert cli.main(["info", ds, "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["label_sets"]) == 1


def test_every_verb_registers_without_heavy_imports():
    # `vopdata --help` registers all of them, train's parser included; `train --help` lists the
    # models' summaries from vopdata.model_names, plain text.
    verbs = ["info", "validate", "label", "collect", "eval", "export", "viz", "demo", "train"]
    argvs = [["--help"]] + [[v, "--help"] for v in verbs] + [["collect", "sim", "--help"]]
    for r in _run(argvs):
        assert r["rc"] == 0, r
        assert r["heavy"] == [], f"vopdata {' '.join(r['argv'])} imported {r['heavy']}"


FACES = ("vopdata.io", "vopdata.labels", "vopdata.evaluate", "vopdata.export", "vopdata.train")


def test_package_faces_import_their_modules_on_first_use_only():
    code = textwrap.dedent(
        f"""
        import importlib, sys
        before = set(sys.modules)
        for face in {FACES!r}:
            importlib.import_module(face)
        loaded = sorted(m for m in set(sys.modules) - before
                        if m.startswith({FACES!r}) and m not in {FACES!r})
        print(loaded, [m for m in {HEAVY + ("numba", "mcap", "zstandard")!r} if m in sys.modules])
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[] []"


@pytest.mark.parametrize("face", FACES)
def test_each_face_exports_exactly_its_type_checking_imports(face):
    import importlib

    module = importlib.import_module(face)
    names = face_names(face, module.__file__)
    assert sorted(names) == sorted(module.__all__)
    for name, where in names.items():
        value = getattr(module, name)  # imports `where`
        assert getattr(importlib.import_module(where), name) is value
    assert set(module.__all__) <= set(dir(module))
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        module.not_a_name  # noqa: B018


def _fake_verbs(tmp_path, monkeypatch):
    """Three verb modules: one needs a missing extra, one imports one, one is plain."""
    (tmp_path / "fake_needs.py").write_text(
        "REQUIRES = ('not_installed_mod',)\ndef register(sub): sub.add_parser('needs')\n"
    )
    (tmp_path / "fake_imports.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'rerun'\", name='rerun')\n"
    )
    (tmp_path / "fake_plain.py").write_text(
        "def run(args):\n"
        "    raise ModuleNotFoundError(\"No module named 'cv2'\", name='cv2')\n"
        "def register(sub): sub.add_parser('plain', help='p').set_defaults(func=run)\n"
    )
    (tmp_path / "fake_broken.py").write_text("import not_an_extra_at_all\n")
    monkeypatch.syspath_prepend(str(tmp_path))


def test_register_verbs_offers_a_verb_only_with_its_extra(tmp_path, monkeypatch):
    import argparse

    _fake_verbs(tmp_path, monkeypatch)
    sub = argparse.ArgumentParser().add_subparsers()
    register_verbs(sub, ["fake_needs", "fake_imports", "fake_plain"])
    assert list(sub.choices) == ["plain"]
    # A missing module that is no optional extra is a bug, not a missing stage: it is raised.
    with pytest.raises(ModuleNotFoundError, match="not_an_extra_at_all"):
        register_verbs(sub, ["fake_broken"])


def test_a_missing_extra_met_at_run_time_is_one_line(tmp_path, monkeypatch, capsys):
    _fake_verbs(tmp_path, monkeypatch)
    monkeypatch.setattr(cli, "_COMMAND_MODULES", {"fake_plain": ("plain",)})
    assert cli.main(["plain"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "vopdata plain: error: this needs the optional module cv2: pip install 'vopdata[viz]'\n"
    )
