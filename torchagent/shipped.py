"""The shipped scenes, evaluation cases, library build specs, strokes and agents, found by name.

They live in ``scenes/`` at the repository root, and an installed wheel carries the same tree as
``torchagent/scenes_data`` (setup.py maps that package onto ``scenes/``), so the same names work
in a clone, an editable install and an installed wheel. Each kind is the ``*.yaml`` files of one
folder of that tree, whatever files it holds: a name is a file's stem. Files inside refer to each
other by relative paths (a scene's ``agent: agents/jellyfish.yaml``, a case's
``scene: ../long_straight.yaml``), which hold in every copy of the tree.
"""
from __future__ import annotations

from pathlib import Path

DATA = ("*.yaml", "*.npz")  # what the tree holds: YAML files and the grid files scenes read (scenes/fields)
KINDS = {"scene": ".", "cases": "cases", "spec": "library", "strokes": "strokes", "agent": "agents"}
WHAT = {"scene": "scenes", "cases": "evaluation cases", "spec": "library build specs", "strokes": "strokes",
        "agent": "agents"}


def root() -> Path:
    """The shipped tree: the installed package's copy, else the clone's ``scenes/``."""
    installed = Path(__file__).resolve().with_name("scenes_data")
    return installed if installed.is_dir() else Path(__file__).resolve().parents[1] / "scenes"


def names(kind: str) -> dict[str, Path]:
    """``{name: file}`` of the shipped files of ``kind`` (a key of :data:`KINDS`), by name."""
    return {p.stem: p for p in sorted((root() / KINDS[kind]).glob("*.yaml"))}


DEFAULT_AGENT = root() / "agents" / "jellyfish.yaml"  # a scene or spec without an agent swims it


def resolve(arg: str | Path, kind: str) -> Path:
    """The file a command-line argument means: ``arg`` itself where that is a file, else the
    shipped ``kind`` of that name (``paper_sharp`` or ``paper_sharp.yaml``, no folder). Neither:
    ConfigError naming the argument and the shipped names."""
    from .reading import ConfigError

    path = Path(arg)
    if path.is_file():
        return path
    shipped = names(kind)
    name = path.name[:-5] if path.name.endswith(".yaml") else path.name
    if path.parent == Path(".") and name in shipped:
        return shipped[name]
    raise ConfigError(arg, "", f"no such file, nor a shipped {kind} of that name (shipped {WHAT[kind]}: "
                               f"{', '.join(shipped) or 'none'}; torchagent scenes lists them)")


def files() -> list[Path]:
    """Every shipped file (:data:`DATA`: the YAML files and the grid files they read), relative to :func:`root`."""
    base = root()
    return sorted(p.relative_to(base) for pattern in DATA for p in base.rglob(pattern))


def summary(path: Path) -> str:
    """A shipped file's first comment line, its description ("" if it has none)."""
    first = path.read_text(encoding="utf-8").split("\n", 1)[0]
    return first[1:].strip() if first.startswith("#") else ""


def copy_to(folder: str | Path) -> list[Path]:
    """Copy the shipped tree into ``folder`` (made if missing), relative paths kept, so the copies
    refer to each other as the originals do. A file already there is an error, before anything is
    copied: nothing is overwritten."""
    import shutil

    from .reading import ConfigError
    from .durable import write_file

    folder, base = Path(folder), root()
    todo = [(base / rel, folder / rel) for rel in files()]
    there = next((dest for _, dest in todo if dest.exists()), None)
    if there is not None:
        raise ConfigError(there, "", "is there already: --copy writes only new files (give a new or empty folder)")
    for src, dest in todo:
        dest.parent.mkdir(parents=True, exist_ok=True)
        write_file(dest, lambda tmp, src=src: shutil.copyfile(src, tmp))
    return [dest for _, dest in todo]
