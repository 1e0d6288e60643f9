"""Where commands write: every output path checked before any work (a folder, an unwritable
place, two scenes onto one file, an input overwritten are ConfigErrors naming the path)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .config import ConfigError


def writable_file(path: str | Path, what: str = "-o") -> Path:
    """Check, before any work, that ``path`` can be written: not a folder, its folder made and
    writable. Raises ConfigError naming the path."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(path, "", f"is a folder; {what} wants a file name here")
    blocker = next((p for p in path.parents if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise ConfigError(path, "", f"cannot be written: {blocker} is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".probe")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ConfigError(path, "", f"cannot be written ({err.strerror or err})") from None
    return path


def plan_outputs(output: str, scenes) -> list[Path]:
    """Where ``plan`` writes each scene's run: ``-o RUN.npz`` for one scene, else (several
    scenes, an existing folder, or a name without ``.npz``) ``DIR/<scene name>.npz``. Checked
    before any work: clashing names and unwritable places are errors."""
    out = Path(output)
    if len(scenes) == 1 and out.suffix == ".npz" and not out.is_dir():
        return [writable_file(out)]
    if len(scenes) > 1 and out.suffix == ".npz" and not out.is_dir():
        raise ConfigError(output, "", "several scenes are planned into a folder: give -o DIR, not a .npz file")
    paths = [out / (Path(sc.source).stem + ".npz") for sc in scenes]
    seen: dict[Path, str] = {}
    for sc, p in zip(scenes, paths):
        if p in seen:
            raise ConfigError(sc.source, "", f"would write {p}, as {seen[p]} does: give the scenes different names")
        seen[p] = sc.source
    return [writable_file(p) for p in paths]


def not_an_input(out: Path, inputs, why: str) -> None:
    """``out`` (a checked output path) is none of ``inputs`` (paths read by the same command):
    a library is never overwritten by the job reading it. ``why`` ends the error line."""
    if any(Path(p).resolve() == out.resolve() for p in inputs):
        raise ConfigError(out, "", why)
