"""Durable writes: a file is flushed, renamed into place and its folder flushed; a failed write leaves the
old file and no temporary one."""
from __future__ import annotations

from pathlib import Path

import pytest


def test_a_durable_write_flushes_the_file_then_renames_then_flushes_the_folder(tmp_path, monkeypatch):
    import os

    from torchagent import durable

    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}"))),
                                                 real_fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append(("replace", str(b))), real_replace(a, b)))
    out = durable.write_text(tmp_path / "table.md", "| a |\n")
    assert out.read_text() == "| a |\n" and sorted(tmp_path.iterdir()) == [out]
    (kind0, tmp), *rest = events
    assert kind0 == "fsync" and Path(tmp).parent == tmp_path and Path(tmp).name.startswith(".table.md.")
    assert rest == [("replace", str(out)), ("fsync", str(tmp_path))]
    plain = tmp_path / "plain"
    plain.write_text("")
    assert out.stat().st_mode == plain.stat().st_mode  # the permissions of any new file, not mkstemp's 0600


@pytest.mark.parametrize("error", [OSError("disk full"), KeyboardInterrupt()])
def test_a_failed_durable_write_leaves_the_old_file_and_no_temporary_one(tmp_path, error):
    from torchagent import durable

    out = durable.write_text(tmp_path / "r.json", "old")

    def half(tmp):
        tmp.write_text("ne")
        raise error

    with pytest.raises(type(error)):
        durable.write_file(out, half)
    assert out.read_text() == "old" and sorted(tmp_path.iterdir()) == [out]
