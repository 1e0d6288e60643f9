"""The installed package runs on its own: the sdist, a wheel built from it
as pip builds one, installed into a fresh virtual environment, plans a shipped scene by name from
an empty folder. About half a minute; the shipped names in a clone are tested in test_shipped."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tarfile
import zipfile

import pytest

from torchagent import shipped

from .conftest import ROOT

BUILD = "import sys; from setuptools import build_meta as b; print(getattr(b, sys.argv[1])(sys.argv[2]))"
LEFT_OUT = shutil.ignore_patterns(".git", ".venv", "build", "dist", "runs", "*.egg-info", "__pycache__", ".pytest_cache",
                                  "*.npz.parts", ".gl", ".whl")


def _run(args, **kw):
    done = subprocess.run(args, capture_output=True, text=True, timeout=300, **kw)
    assert done.returncode == 0, f"{' '.join(map(str, args))}:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def _build(kind: str, source, out) -> str:
    """``build_sdist`` or ``build_wheel`` of the PEP 517 backend, run in ``source`` as pip runs it."""
    return _run([sys.executable, "-c", BUILD, kind, str(out)], cwd=source).strip().splitlines()[-1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(venv python, its torchagent command)`` of a fresh virtual environment holding the wheel
    built from the sdist; the dependencies (torch, numpy, ...) come from this environment, as
    ``--system-site-packages`` would give them."""
    pytest.importorskip("setuptools", reason="building the wheel needs setuptools")
    tmp = tmp_path_factory.mktemp("install")
    shutil.copytree(ROOT, tmp / "src", ignore=LEFT_OUT)
    sdist = tmp / "dist" / _build("build_sdist", tmp / "src", tmp / "dist")
    with tarfile.open(sdist) as tar:
        members = {m.name.split("/", 1)[1] for m in tar.getmembers() if "/" in m.name}
        tar.extractall(tmp / "unpacked", filter="data")
    assert {"tests/__init__.py", "tests/conftest.py", "setup.py", "MODEL.md"} <= members
    assert {f"scenes/{rel}" for rel in shipped.files()} <= members  # every shipped file, found by glob
    wheel = tmp / "wheel" / _build("build_wheel", tmp / "unpacked" / sdist.name[:-7], tmp / "wheel")
    with zipfile.ZipFile(wheel) as zf:
        held = set(zf.namelist())
    assert {f"torchagent/scenes_data/{rel}" for rel in shipped.files()} <= held
    assert {"torchagent/native_step.c", "controllers/libraries/jellyfish.npz",
            "controllers/libraries/jellyfish_grown.npz"} <= held
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", "--no-index", str(wheel)])
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip()
    with open(os.path.join(site, "dependencies.pth"), "w") as fh:  # after the venv's own: its torchagent wins
        fh.write(sysconfig.get_paths()["purelib"] + "\n")
    return python, venv / "bin" / "torchagent"


def _env():
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return env | {"OMP_NUM_THREADS": "1"}


def test_the_installed_wheel_plans_a_shipped_scene_by_name_from_an_empty_folder(installed, tmp_path):
    python, torchagent = installed
    where = _run([str(python), "-c", "import torchagent.shipped as s; print(s.__file__); print(s.root())"],
                 cwd=tmp_path, env=_env()).split()
    assert all(p.startswith(str(python.parents[1])) for p in where), where  # the installed copy, not the clone
    out = _run([str(torchagent), "plan", "paper_sharp", "-o", "r.npz", "--set", "planner.max_cycles=1", "-q"],
               cwd=tmp_path, env=_env())
    assert "scenes_data/paper_sharp.yaml" in out and "wrote r.npz" in out
    from torchagent.runfile import load_run
    assert len(load_run(tmp_path / "r.npz")["strokes"]) == 1
    listed = _run([str(torchagent), "scenes"], cwd=tmp_path, env=_env())
    assert "paper_sharp" in listed and "adaptive_validation" in listed and "jellyfish_cruise" in listed


def test_every_shipped_file_loads_in_the_installed_copy(installed, tmp_path):
    """Scenes, specs and cases refer to the agent and to scenes by relative paths: they hold there."""
    python, _ = installed
    check = ("from torchagent import shipped; from torchagent.config import load_scene, load_strokes\n"
             "from controllers.sweep import load_spec; from controllers.evaluate import load_cases\n"
             "n = [load_scene(p) for p in shipped.names('scene').values()]\n"
             "n += [load_spec(p) for p in shipped.names('spec').values()]\n"
             "n += [load_cases(p) for p in shipped.names('cases').values()]\n"
             "n += [load_strokes(p, 8) for p in shipped.names('strokes').values()]\n"
             "print(len(n), shipped.root())")
    count, root = _run([str(python), "-c", check], cwd=tmp_path, env=_env()).split()
    assert int(count) == sum(len(shipped.names(k)) for k in ("scene", "spec", "cases", "strokes"))
    assert root.startswith(str(python.parents[1]))
