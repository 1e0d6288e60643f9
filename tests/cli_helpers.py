"""What the CLI tests share: the shipped symmetric strokes, a command run as a user runs it, and a scene
file with some values changed."""
from __future__ import annotations

import yaml

from torchagent.cli import main

from .conftest import SCENES


STROKES = SCENES / "strokes" / "symmetric.yaml"


def _run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def _scene_with(tmp_path, **changes):
    data = yaml.safe_load((SCENES / "straight.yaml").read_text())
    data["agent"] = str(SCENES / "agents" / "jellyfish.yaml")
    for dotted, value in changes.items():
        node = data
        parts = dotted.split("__")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(data))
    return path
