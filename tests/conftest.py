from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchagent.config import load_scene
from torchagent.scene import build_world

# auto's choice pinned, not calibrated (torchagent/backends.py): no test depends on a timing; the C step
# where it builds, as the calibration finds on every machine measured (docs/benchmarks.md)
os.environ.setdefault("TORCHAGENT_AUTO", "native")

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"


@pytest.fixture(scope="session")
def straight_scene():
    return load_scene(SCENES / "straight.yaml")


@pytest.fixture(scope="session")
def world64(straight_scene):
    return build_world(straight_scene, dtype="float64")


def strokes_const(batch: int, cycles: int, K: int, a: float, b: float, dtype=torch.float64) -> torch.Tensor:
    s = torch.empty(batch, cycles, K, 2, dtype=dtype)
    s[..., 0] = a
    s[..., 1] = b
    return s


def random_strokes(gen: torch.Generator, batch: int, cycles: int, K: int, dtype=torch.float64) -> torch.Tensor:
    a = (torch.rand(batch, cycles, K, generator=gen, dtype=dtype) * 2 - 1) * (np.pi / 6)
    b = 0.2 + 0.6 * torch.rand(batch, cycles, K, generator=gen, dtype=dtype)
    return torch.stack([a, b], -1)


def wait_for_file(proc: subprocess.Popen, path: Path, timeout: float = 180.0, changed_from=None) -> None:
    """Wait until ``proc`` has written ``path`` (or, given ``changed_from``, the ``(size, mtime)`` it
    had then, written it again); fail the test, naming the file, if ``proc`` ends first or
    ``timeout`` s pass. Polls the file: the process's own write is the event waited for."""
    deadline = time.monotonic() + timeout

    def there():
        return path.exists() if changed_from is None else path.exists() and file_mark(path) != changed_from

    while not there():
        if proc.poll() is not None:
            err = proc.stderr.read() if proc.stderr else ""
            pytest.fail(f"the process ended (exit {proc.returncode}) before it wrote {path}: {err[-2000:]!s}")
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait(timeout=30)
            pytest.fail(f"{path} was not written within {timeout:.0f} s")
        time.sleep(0.02)


def file_mark(path: Path) -> tuple[int, int]:
    """What changes when a file is written again: its size and modification time."""
    st = path.stat()
    return st.st_size, st.st_mtime_ns


def kill_when_there(cmd: list[str], path: Path, timeout: float = 180.0) -> None:
    """Run ``cmd`` (in the repository) and SIGKILL it as soon as ``path`` appears; fail the test if
    it ends first or ``path`` does not appear within ``timeout`` s."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for_file(proc, path, timeout)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


class Watched:
    """``cmd`` run in the repository with its stdout and stderr read on threads as they come, so a
    test can wait for a line (``wait_for``: a marker the process prints) rather than for a time."""

    def __init__(self, cmd: list[str], env=None):
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.text = {"stdout": "", "stderr": ""}
        self.cond = threading.Condition()
        self.readers = [threading.Thread(target=self._read, args=(name,), daemon=True) for name in self.text]
        for r in self.readers:
            r.start()

    def _read(self, name: str) -> None:
        stream = getattr(self.proc, name)
        for ch in iter(lambda: stream.read(1), ""):  # a character at a time: tqdm redraws with \r, no newline
            with self.cond:
                self.text[name] += ch
                self.cond.notify_all()
        with self.cond:
            self.text[name] += "\0"  # end of stream
            self.cond.notify_all()

    def wait_for(self, marker: str, timeout: float = 120.0, stream: str = "stderr") -> None:
        """Return once ``marker`` is in ``stream``; fail the test if the stream ends first or at ``timeout``."""
        with self.cond:
            self.cond.wait_for(lambda: marker in self.text[stream] or self.text[stream].endswith("\0"), timeout)
            seen = self.text[stream]
        if marker not in seen:
            self.proc.kill()
            why = "the process ended" if seen.endswith("\0") else f"{timeout:.0f} s passed"
            pytest.fail(f"{why} before {marker!r} was printed on its {stream}: {seen[-2000:]}")

    def finish(self, timeout: float = 120.0) -> tuple[str, str]:
        """Wait for the process to end; its whole stdout and stderr."""
        self.proc.wait(timeout=timeout)
        for r in self.readers:
            r.join(timeout=30)
        return self.text["stdout"].rstrip("\0"), self.text["stderr"].rstrip("\0")


# the tiny libraries the library, lookup, live and grow tests read (built once for the session)


@pytest.fixture(scope="session")
def small_library(tmp_path_factory):
    from controllers.build import build_library
    from controllers.sweep import load_spec

    from .library_helpers import _spec_file

    d = tmp_path_factory.mktemp("lib")
    spec = load_spec(_spec_file(d, **C_STEP_BUILD))
    out = d / "lib.npz"
    build_library(spec, out)
    return spec, out


@pytest.fixture(scope="session")
def cruise_library(tmp_path_factory):
    from controllers.build import build_library
    from controllers.sweep import load_spec

    from .library_helpers import _spec_file

    d = tmp_path_factory.mktemp("cruise")
    spec = load_spec(_spec_file(d, **{"sweep.paths.shapes": ["straight"], "sweep.seed": 1000,
                                      "sweep.starts": {"on_path": False, "perturbed": 0, "cruise": {"count": 1}},
                                      **C_STEP_BUILD}))
    out = d / "cruise.npz"
    build_library(spec, out)
    return spec, out


def start_at_origin(model, batch: int = 1, direction=(1.0, 0.0, 0.0)):
    """``batch`` agents at rest at the origin, heading along ``direction`` (float64)."""
    from torchagent.rollout import start_state

    pos = torch.zeros(batch, 3, dtype=torch.float64)
    d = torch.tensor(direction, dtype=torch.float64).expand(batch, 3)
    return start_state(model, pos, d)


def _c_step_missing() -> str:
    """Why no C step can be built here ("" where one can): with no C compiler, the tests that need
    the C step are skipped with this reason (:func:`pytest_runtest_makereport`)."""
    from torchagent import native

    lib, why = native.build(torch.float64)
    return "" if lib is not None else why


C_STEP_MISSING = _c_step_missing()
# the tiny libraries are built with the scene's step (auto: the C step the suite pins) where it builds,
# not the spec's default eager step: that is two orders of magnitude slower, and the grows of these
# libraries swim with the step that built them (a spec's own default: tests/test_library_build.py)
C_STEP_BUILD = {} if C_STEP_MISSING else {"sweep.compile": True}
FAST_STEP = "eager" if C_STEP_MISSING else "native"  # the quickest step here, for swims that are not about the step


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """Where no C step can be built (:data:`C_STEP_MISSING`), a test that fails because it needs
    one (its error says the C step cannot be had, or gives the build's reason) is reported as
    skipped with that reason; anywhere a C step builds, nothing changes."""
    report = yield
    if C_STEP_MISSING and report.failed and call.excinfo is not None:
        text = str(call.excinfo.value)
        if "C step cannot be had" in text or C_STEP_MISSING in text or "cannot be had here" in text:
            report.outcome, report.longrepr = "skipped", (str(item.path), item.location[1] or 0,
                                                          f"Skipped: needs the C step: {C_STEP_MISSING}")
    return report


needs_c_step = pytest.mark.skipif(bool(C_STEP_MISSING), reason=f"needs the C step: {C_STEP_MISSING}")
