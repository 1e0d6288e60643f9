"""Controller library files: one ``.npz`` of precomputed optimal cycles, ``allow_pickle=False``.

Every cycle that the search controller swam in a build becomes an *entry*: the situation at the
cycle's start as a context vector (:mod:`controllers.context`), the optimal strokes and the best
few runners-up of the search, the real cycle's penalty (eq. 13), and where it came from (cell,
cycle, with the state and the water at the cycle's start). Per cell the file keeps the current,
the path, the shape label and the seed. It carries the agent (YAML) and a checksum of it, the
settings the entries are valid for, the build spec, the format version and the build time.
Fields are listed in docs/formats.md ("Library file"). This module alone reads and writes the format.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import yaml

from torchagent.agree import check_library, library_settings
from torchagent.backends import build_difference, build_of, describe_build
from torchagent.config import AgentConfig, ConfigError, parse_agent
from torchagent.reading import load_yaml
from torchagent.runfile import save_npz

FORMAT = "torchagent-library"
# the default library: the sweep of jellyfish.npz (also shipped) and the cells grown from grow.yaml's
# swims (``library grow``), which reach currents of up to 0.069 m/s (docs/library.md, "The shipped libraries")
SHIPPED = Path(__file__).resolve().parent / "libraries" / "jellyfish_grown.npz"
VERSION = 1
# field -> shape (None: any length; N entries, C cells, K groups, R runners-up, D context size)
ENTRY_FIELDS = {
    "context": ("N", "D"), "strokes": ("N", "K", 2), "runners_up": ("N", "R", "K", 2), "runner_penalty": ("N", "R"),
    "penalty": ("N",), "cell": ("N",), "cycle": ("N",), "time": ("N",), "progress": ("N",),
    "position": ("N", 3), "orientation": ("N", 4), "momentum": ("N", 3), "angular_momentum": ("N", 3),
    "water": ("N", 3),
}
CELL_FIELDS = {"cell_current": ("C", 3), "cell_path": ("C", 4, 3), "cell_shape": ("C",), "cell_curvature": ("C",),
               "cell_start": ("C",), "cell_seed": ("C",), "cell_reached": ("C",), "cell_cycles": ("C",)}
# cell fields that libraries from before them lack, and the value they are read with there:
# where a cell came from ("" built by a spec's sweep, "grow:<cases file>:<case>" grown from the
# situations a swim of that case visited), the time (s) of that swim it was collected at, and the
# flow field the cell swam in (sweep.fields, as YAML; "": none, the cell's current alone)
OPTIONAL_CELL_FIELDS = {"cell_origin": "", "cell_origin_time": 0.0, "cell_field": ""}
TEXT_FIELDS = ("format", "agent", "agent_checksum", "settings", "spec", "context_names", "built")
SCALAR_FIELDS = ("version", "build_seconds", "body_length", "lookahead")


def settings_of(scene) -> dict:
    """The settings a library's entries hold for: what changes a cycle's outcome or its penalty
    (:func:`torchagent.agree.library_settings`)."""
    return library_settings(scene)


def save_library(path: str | Path, fields: dict) -> Path:
    """Write a library atomically (a temporary file, then a rename)."""
    return save_npz(path, fields, "library")


class DerivedTables:
    """The tables worked out from a library's fields (the lookup index, the confidence reference),
    each made at its first use and kept while the library is: :meth:`get`. The fields are not
    changed after loading, so a table never goes stale."""

    def __init__(self):
        self._tables: dict[tuple, object] = {}

    def get(self, kind: str, key: tuple, make):
        """The table ``kind`` made with the settings ``key`` (e.g. ``(quantile, symmetries, dtype,
        device)``): ``make()`` the first time it is asked for, the same object after."""
        if (kind, *key) not in self._tables:
            self._tables[kind, *key] = make()
        return self._tables[kind, *key]

    def __len__(self) -> int:
        return len(self._tables)


class Library(dict):
    """A loaded library: a dict of arrays, text fields as ``str``, plus accessors. ``tables``: its
    :class:`DerivedTables`."""

    source: str = ""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.tables = DerivedTables()

    @property
    def n_entries(self) -> int:
        return len(self["penalty"])

    @property
    def n_cells(self) -> int:
        return len(self["cell_seed"])

    @property
    def successor(self) -> np.ndarray:
        """Each entry's successor ``[N]`` (:func:`successors`), made once per library (``tables``)."""
        return self.tables.get("successor", (), lambda: successors(self["cell"], self["cycle"]))

    def agent_config(self) -> AgentConfig:
        return parse_agent(load_yaml(self["agent"]), f"{self.source} (agent)")

    def settings(self) -> dict:
        return load_yaml(self["settings"])

    def check_world(self, world) -> None:
        """Raise ConfigError unless the library was built for this world's agent and settings
        (:func:`torchagent.agree.check_library`)."""
        check_library(self.source, self.settings(), str(self["agent_checksum"]), world.scene)


def successors(cell: np.ndarray, cycle: np.ndarray) -> np.ndarray:
    """Each entry's successor: the entry of the same ``cell [N]`` with the next ``cycle [N]``,
    -1 where there is none (the cell's last cycle, or a cycle the cell did not keep). ``[N]``
    int64 entry indices."""
    cell, cycle = np.asarray(cell, dtype=np.int64), np.asarray(cycle, dtype=np.int64)
    out = np.full(len(cell), -1, dtype=np.int64)
    if not len(cell):
        return out
    order = np.lexsort((cycle, cell))  # by cell, then cycle
    c, k = cell[order], cycle[order]
    follows = (c[1:] == c[:-1]) & (k[1:] == k[:-1] + 1)
    out[order[:-1][follows]] = order[1:][follows]
    return out


def load_library(path: str | Path) -> Library:
    """Read and check a library; a missing, truncated, foreign or wrong-version file raises
    ConfigError naming the file (and the field)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "library file not found")
    if not zipfile.is_zipfile(path):
        raise ConfigError(path, "", "not a library file (not an .npz archive: truncated, or another kind of file)")
    try:
        with np.load(path, allow_pickle=False) as data:
            lib = Library({k: data[k] for k in data.files})
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as err:
        raise ConfigError(path, "", f"not a readable library file ({type(err).__name__}: {err})") from None
    lib.source = str(path)
    if "format" not in lib or str(lib["format"]) != FORMAT:
        what = "a run file" if "position" in lib and "scene" in lib else "another kind of .npz"
        raise ConfigError(path, "format", f"not a torchagent controller library (it looks like {what})")
    version = int(lib["version"]) if "version" in lib else -1
    if version != VERSION:
        raise ConfigError(path, "version", f"library format version {version}; this torchagent reads version {VERSION}")
    for key in TEXT_FIELDS:
        if key not in lib:
            raise ConfigError(path, key, "missing from the library")
        if key != "context_names":
            lib[key] = str(lib[key])
    n_cells = len(lib["cell_seed"]) if "cell_seed" in lib else 0
    for key, default in OPTIONAL_CELL_FIELDS.items():
        if key not in lib:
            lib[key] = np.full(n_cells, default)
    sizes: dict[str, int] = {}
    for key, shape in {**ENTRY_FIELDS, **CELL_FIELDS, **{k: ("C",) for k in OPTIONAL_CELL_FIELDS}}.items():
        if key not in lib:
            raise ConfigError(path, key, "missing from the library")
        arr = lib[key]
        if arr.ndim != len(shape):
            raise ConfigError(path, key, f"has shape {list(arr.shape)}, expected {list(shape)}")
        for n, s in zip(arr.shape, shape):
            if isinstance(s, str) and sizes.setdefault(s, n) != n:
                raise ConfigError(path, key, f"has {n} along {s}, other fields have {sizes[s]}")
            if isinstance(s, int) and n != s:
                raise ConfigError(path, key, f"has shape {list(arr.shape)}, expected {list(shape)}")
        if arr.dtype.kind == "f" and key not in ("runner_penalty", "runners_up") and not np.all(np.isfinite(arr)):
            raise ConfigError(path, key, "holds non-finite values")
    if sizes.get("D") != len(lib["context_names"]):
        raise ConfigError(path, "context_names", f"names {len(lib['context_names'])} values, contexts hold {sizes.get('D')}")
    if sizes.get("N", 0) and (lib["cell"].min() < 0 or lib["cell"].max() >= sizes.get("C", 0)):
        raise ConfigError(path, "cell", "refers to cells the library does not hold")
    return lib


def specs(lib: Library) -> list[dict]:
    """The build specs a library came from: one, or those of every library merged into it."""
    spec = load_yaml(lib["spec"]) or {}
    return list(spec["merged"]) if isinstance(spec, dict) and "merged" in spec else [spec]


def merge_libraries(libs: list[Library]) -> dict:
    """The fields of one library holding every entry and cell of ``libs`` (in order; entries'
    ``cell`` renumbered), for libraries built for one agent with the same settings, e.g. halves of
    a sweep built on different machines. Raises ConfigError naming the file and the field that
    differs."""
    if len(libs) < 2:
        raise ConfigError("library merge", "", "needs at least two libraries")
    first = libs[0]
    for lib in libs[1:]:
        for key in ("agent_checksum", "settings", "body_length", "lookahead"):
            if str(lib[key]) != str(first[key]):
                raise ConfigError(lib.source, key, f"differs from {first.source}: only libraries built for the same "
                                  "agent and settings can be merged")
        if list(lib["context_names"]) != list(first["context_names"]):
            raise ConfigError(lib.source, "context_names", f"differs from {first.source}")
        if lib["runners_up"].shape[1] != first["runners_up"].shape[1]:
            raise ConfigError(lib.source, "runners_up", f"keeps {lib['runners_up'].shape[1]} runners-up per entry, "
                              f"{first.source} {first['runners_up'].shape[1]}")
    made = merged_build(libs)
    offsets = np.cumsum([0] + [lib.n_cells for lib in libs[:-1]])
    def column(lib, k):  # an optional cell field a library lacks reads as its default
        return lib[k] if k in lib else np.full(len(lib["cell_seed"]), OPTIONAL_CELL_FIELDS[k])

    fields = {k: np.concatenate([column(lib, k) for lib in libs]) for k in (*ENTRY_FIELDS, *CELL_FIELDS, *OPTIONAL_CELL_FIELDS)
              if k != "cell"}
    if not any(fields["cell_field"]):  # no cell swam in a field: the file is as before fields
        del fields["cell_field"]
    fields["cell"] = np.concatenate([lib["cell"] + off for lib, off in zip(libs, offsets)])
    merged = [sp for lib in libs for sp in specs(lib)]
    fields.update({k: np.array(first[k]) for k in ("format", "agent", "agent_checksum", "settings", "context_names")})
    fields.update({k: np.array(v) for k, v in (made or {}).items()})
    fields.update({
        "version": np.int64(VERSION), "body_length": np.float64(first["body_length"]),
        "lookahead": np.float64(first["lookahead"]),
        "spec": np.array(yaml.safe_dump({"merged": merged}, sort_keys=True)),
        "built": np.array(max(str(lib["built"]) for lib in libs)),
        "build_seconds": np.float64(sum(float(lib["build_seconds"]) for lib in libs)),
    })
    return fields


def merged_build(libs: list[Library]) -> dict | None:
    """The step build (:func:`torchagent.backends.build_of`) every library of ``libs`` records, for
    the merged file; None (and a warning naming the file) where one records none (a library from
    before builds were recorded: its entries' step cannot be told). Two that record different
    builds (another backend, or a C step for another target or width: entries that differ in their
    last bits) are a ConfigError naming the file and the key."""
    import warnings

    builds = [(lib, build_of(lib)) for lib in libs]
    known = [(lib, b) for lib, b in builds if b is not None and b["step_target"] is not None]
    for lib, b in known[1:]:
        if build_difference(b, known[0][1]):
            raise ConfigError(lib.source, "step_target", f"was made with {describe_build(b)}, {known[0][0].source} "
                              f"with {describe_build(known[0][1])}: entries made by different code are not mixed; "
                              "build both for one target (TORCHAGENT_MARCH, docs/library.md)")
    unknown = [lib.source for lib, b in builds if b is None or b["step_target"] is None]
    if unknown and known:
        warnings.warn(f"{', '.join(map(str, unknown))} records no step build: the merged library records none "
                      f"(the others' is {describe_build(known[0][1])})", RuntimeWarning)
    return None if unknown or not known else known[0][1]


def summary(lib: Library) -> dict:
    """What ``torchagent library info`` prints."""
    cur = lib["cell_current"]
    speed = np.linalg.norm(cur, axis=1)
    moving = cur[speed > 1e-12]
    dirs = {tuple(np.round(v / np.linalg.norm(v), 3)) for v in moving}
    built = [sp for sp in specs(lib) if not (isinstance(sp, dict) and "grow" in sp)]  # not the grows' records
    optimizers = [sp.get("optimizer", {}) for sp in built]
    shapes = {}
    for s, k in zip(lib["cell_shape"], lib["cell_curvature"]):
        shapes.setdefault(str(s), set()).add(round(float(k), 4))
    origin = lib["cell_origin"]
    grown = origin != ""
    by_case: dict[str, dict] = {}
    for o in sorted(set(origin[grown].tolist())):
        cells = np.nonzero(origin == o)[0]
        by_case[o] = {"cells": int(len(cells)), "entries": int(np.isin(lib["cell"], cells).sum())}
    return {
        "file": lib.source,
        "format_version": int(lib["version"]),
        "entries": lib.n_entries,
        "cells": lib.n_cells,
        "cells_reached_end": int(lib["cell_reached"].sum()),
        "current_speeds_m_s": sorted({round(float(s), 4) for s in speed}),
        "current_directions": len(dirs),
        "still_water_cells": int(((speed <= 1e-12) & (lib["cell_field"] == "")).sum()),
        "field_cells": int((lib["cell_field"] != "").sum()),  # swept in a flow field (cell_field)
        "path_shapes": {s: sorted(k) for s, k in sorted(shapes.items())},
        "starts": {str(s): int((lib["cell_start"] == s).sum()) for s in sorted(set(lib["cell_start"].tolist()))},
        "mean_penalty": float(lib["penalty"].mean()) if lib.n_entries else float("nan"),
        "context_size": int(lib["context"].shape[1]),
        "runners_up": int(lib["runners_up"].shape[1]),
        "agent": load_yaml(lib["agent"]).get("name", "agent"),
        "agent_checksum": lib["agent_checksum"],
        "symmetries": len(load_yaml(lib["agent"]).get("symmetries", []) or []),
        "settings": lib.settings(),
        "optimizer": optimizers[0] if all(o == optimizers[0] for o in optimizers) else optimizers,
        "merged_from": len(optimizers),
        "grown_cells": int(grown.sum()),
        "grown_entries": int(grown[lib["cell"]].sum()) if lib.n_entries else 0,
        "grown_from": by_case,
        "built": lib["built"],
        "build_seconds": float(lib["build_seconds"]),
        "made_with": describe_build(build_of(lib)),
    }


def info_lines(s: dict) -> list[str]:
    """``torchagent library info``'s text of a :func:`summary`."""
    lines = [f"{s['file']}: controller library, format version {s['format_version']}, built {s['built']} "
             f"in {s['build_seconds']:.0f} s of shard work"
             + (f", merged from {s['merged_from']} libraries" if s["merged_from"] > 1 else ""),
             f"  agent {s['agent']} (checksum {s['agent_checksum']}, {s['symmetries']} symmetries)",
             f"  made with {s['made_with']}",
             f"  {s['entries']} entries from {s['cells']} cells ({s['cells_reached_end']} swam to their path's "
             f"end); context of {s['context_size']}, {s['runners_up']} runners-up per entry; mean penalty "
             f"{s['mean_penalty']:.4f}",
             f"  currents: speeds {', '.join(f'{v:g}' for v in s['current_speeds_m_s'])} m/s, "
             f"{s['current_directions']} directions, {s['still_water_cells']} still-water cells"
             + (f", {s['field_cells']} cells in flow fields" if s["field_cells"] else ""),
             "  path shapes: " + ", ".join(f"{k}" + (f" (curvature {', '.join(f'{c:g}' for c in v)} /BL)"
                                                     if any(v) else "") for k, v in s["path_shapes"].items()),
             "  starts: " + ", ".join(f"{k} {v}" for k, v in s["starts"].items()),
             "  settings: " + ", ".join(f"{k} {v}" for k, v in s["settings"].items()),
             f"  optimizer: {s['optimizer']}"]
    if s["grown_cells"]:
        lines.append(f"  grown: {s['grown_entries']} entries from {s['grown_cells']} cells, from "
                     + ", ".join(f"{o.split(':', 1)[1]} ({v['cells']} cells, {v['entries']} entries)"
                                 for o, v in s["grown_from"].items()))
    return lines
