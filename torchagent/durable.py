"""Durable writes: a result file is either whole on disk or not there at all, even after a crash
or a power cut.

:func:`write_file` has the content written to a new temporary file in the target's folder,
flushes it to the disk (fsync), renames it over the target (atomic) and flushes the folder, so
the rename itself survives a power cut. On any error, Ctrl-C included, the temporary file is
removed and the target is left as it was.
"""
from __future__ import annotations

import os
import secrets
from pathlib import Path
from typing import Callable


def write_file(path: str | Path, write: Callable[[Path], None], *, mode: int | None = None) -> Path:
    """Make ``path`` by ``write(tmp)``, which writes the whole content to ``tmp``: a new, empty
    file beside ``path`` whose name ends as ``path``'s does (writers that choose a format by the
    suffix see the right one). Created with the permissions a new file gets (``0o666`` less the
    umask), or ``mode`` where given. Returns ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix}")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    os.close(fd)
    try:
        write(tmp)
        if mode is not None:
            os.chmod(tmp, mode)
        _fsync(tmp, os.O_RDWR)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        _fsync(path.parent, os.O_RDONLY)
    except OSError:  # a folder cannot be opened for fsync on every platform (Windows)
        pass
    return path


def write_text(path: str | Path, text: str) -> Path:
    """:func:`write_file` of a text (UTF-8)."""
    return write_file(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
