"""Reading YAML into frozen dataclasses: typed getters, one generic section parser, one ``--set`` walker.

A dataclass field says once what it may hold, with its default::

    dt: float = setting(0.0333, lo=0.0, lo_open=True, hi=1.0)
    integrator: str = setting("heun", choices=INTEGRATORS)   # a registry: its names are the choices

and :func:`parse_section` reads every field of the dataclass from a YAML mapping by its type
(``float``, ``int``, ``bool``, ``str``, a tuple of floats, a nested dataclass, ``X | None`` read
only when given). Every problem is a :class:`ConfigError` of one line naming the file and the key:
a wrong type, a value out of range, an unknown key (``scenes/x.yaml: water.densty: unknown key``).
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml


class ConfigError(ValueError):
    """A bad scene, agent, strokes or run file. ``str(err)`` is one line: file, key, problem."""

    def __init__(self, source: str, key: str, problem: str):
        self.source, self.key, self.problem = str(source), key, problem
        where = f"{self.source}: {key}: " if key else f"{self.source}: "
        super().__init__(where + problem)


def setting(default: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
            choices: Any = None, read: Callable | None = None, check: Callable | None = None) -> Any:
    """A dataclass field with its default and what :func:`parse_section` accepts for it: numbers
    in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``); a string among ``choices`` (a tuple, or a
    registry dict whose keys are the names); ``read(section, name, default)`` instead of the
    reader of the field's type; ``check(value, earlier) -> problem`` ("" when fine; ``earlier``:
    the section's fields read before it)."""
    meta = dict(lo=lo, hi=hi, lo_open=lo_open, choices=choices, read=read, check=check)
    return dataclasses.field(default=default, metadata={k: v for k, v in meta.items() if v is not None and v is not False})


# --------------------------------------------------------------------------- one mapping being read


class Section:
    """A mapping being read: typed getters that raise ConfigError naming file and key."""

    def __init__(self, data: Any, source: str, prefix: str = "", base_dir: Path | None = None):
        self.source, self.prefix, self.base_dir = source, prefix, base_dir  # base_dir: where relative files lie
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(source, prefix or "(top level)", f"must be a mapping, got {kind_of(data)}")
        self.data = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, problem: str):
        raise ConfigError(self.source, self.key(name), problem)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        self.used.add(name)
        return self.data.get(name, default)

    def number(self, name: str, default: float | None = None, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False) -> float:
        value = self.raw(name, default)
        if value is None:
            self.fail(name, "is required")
        return number_of(value, self.source, self.key(name), lo=lo, hi=hi, lo_open=lo_open)

    def integer(self, name: str, default: int, *, lo: int | None = None, hi: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, f"must be an integer, got {kind_of(value)}")
        if lo is not None and value < lo:
            self.fail(name, f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            self.fail(name, f"must be <= {hi}, got {value}")
        return int(value)

    def boolean(self, name: str, default: bool) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {kind_of(value)}")
        return value

    def choice(self, name: str, default: str, choices: tuple[str, ...]) -> str:
        value = self.raw(name, default)
        if value not in choices:
            self.fail(name, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def array(self, name: str, shape: tuple[int | None, ...], default: Any = None) -> np.ndarray:
        value = self.raw(name, default)
        if value is None:
            self.fail(name, "is required")
        return array_of(value, shape, self.source, self.key(name))

    def items(self, name: str, what: str) -> list:
        """A list (empty when absent); anything else fails with ``must be a list of {what}``."""
        raw = self.raw(name, [])
        if not isinstance(raw, list):
            self.fail(name, f"must be a list of {what}")
        return raw

    def section(self, name: str) -> "Section":
        return Section(self.raw(name, {}), self.source, self.key(name), self.base_dir)

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(str(unknown[0]), f"unknown key (known: {', '.join(sorted(self.used))})")


def kind_of(value: Any) -> str:
    """How an error message shows a value of the wrong kind."""
    return f"{type(value).__name__} {value!r}" if not isinstance(value, (dict, list)) else type(value).__name__


def number_of(value: Any, source: str, key: str, *, lo=None, hi=None, lo_open=False) -> float:
    """A finite number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, key, f"must be a number, got {kind_of(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(source, key, f"must be finite, got {value}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ConfigError(source, key, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
    if hi is not None and value > hi:
        raise ConfigError(source, key, f"must be <= {hi:g}, got {value:g}")
    return value


def array_of(value: Any, shape: tuple[int | None, ...], source: str, key: str) -> np.ndarray:
    """A nested list of finite numbers of the given shape (None: any length)."""
    want = "x".join("N" if s is None else str(s) for s in shape)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(source, key, f"must be a {want} list of numbers") from None
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise ConfigError(source, key, f"must be a {want} list of numbers, got shape {list(arr.shape)}")
    if isinstance(value, bool) or _has_bool(value):
        raise ConfigError(source, key, "must hold numbers, not true/false")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(source, key, "must hold finite numbers (no nan or inf)")
    return arr


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return False


_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's parser where PyYAML has it: 8x faster


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` of ``text``, parsed by libyaml where PyYAML was built with it (the same
    values: the safe constructor is PyYAML's own either way; an agent file parses in 5 ms, not 40)."""
    return yaml.load(text, Loader=_LOADER)


def read_yaml(path: Path, what: str) -> Any:
    """A YAML file's content; a missing file or bad YAML is a ConfigError naming the file (and line)."""
    if not path.is_file():
        raise ConfigError(path, "", f"{what} file not found")
    try:
        return load_yaml(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(path, "", f"not valid YAML{where}: {getattr(err, 'problem', err)}") from None


def read_mapping(path: Path, what: str, overrides=(), *, empty: bool = False) -> dict:
    """The YAML mapping of the file ``path`` (a ``what``: "scene", "library spec") with the
    ``key=value`` ``overrides`` applied (:func:`apply_override`); ``empty``: an empty file is
    the empty mapping. Anything but a mapping is a ConfigError naming the file."""
    data = read_yaml(path, what)
    if data is None and empty:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, "", f"a {what} must be a mapping")
    for item in overrides:
        apply_override(data, item, str(path))
    return data


# --------------------------------------------------------------------------- a dataclass from a mapping


def parse_section(cls: type, sec: Section, *, given: dict | None = None,
                  readers: dict[str, Callable] | None = None) -> Any:
    """``cls`` (a dataclass) from ``sec``: every field read in order (:func:`read_field`) but
    those ``given``; ``readers[name](section, name, default)`` reads a field instead. Unknown
    keys are errors; the section is finished."""
    hints = _hints(cls)
    values = dict(given or {})
    for f in dataclasses.fields(cls):
        if f.name not in values:
            values[f.name] = read_field(sec, f, hints[f.name], values, (readers or {}).get(f.name))
    sec.finish()
    return cls(**values)


def read_field(sec: Section, f: dataclasses.Field, hint: Any, earlier: dict, reader: Callable | None = None) -> Any:
    """One field of a section by its type and :func:`setting` metadata (its ``check`` run on the
    value); a field that defaults to None is None when its key is absent."""
    meta, name, default = f.metadata, f.name, f.default
    if default is None and not sec.has(name):
        sec.used.add(name)
        return None
    if default is dataclasses.MISSING:  # required: the getters say so
        default = None
    value = _read_by_type(sec, f, hint, default, reader or meta.get("read"))
    problem = meta["check"](value, earlier) if "check" in meta else ""
    if problem:
        sec.fail(name, problem)
    return value


def _read_by_type(sec: Section, f: dataclasses.Field, hint: Any, default: Any, reader: Callable | None) -> Any:
    meta, name = f.metadata, f.name
    if reader is not None:
        return reader(sec, name, default)
    kind = _strip_none(hint)
    if dataclasses.is_dataclass(kind):
        return parse_section(kind, sec.section(name))
    if kind is bool:
        return sec.boolean(name, default)
    if kind is int:
        return sec.integer(name, default, lo=meta.get("lo"), hi=meta.get("hi"))
    if kind is float:
        return sec.number(name, default, lo=meta.get("lo"), hi=meta.get("hi"), lo_open=meta.get("lo_open", False))
    if kind is str:
        choices = meta.get("choices")
        return sec.choice(name, default, tuple(choices)) if choices is not None else str(sec.raw(name, default))
    if typing.get_origin(kind) is tuple:
        args = typing.get_args(kind)
        shape = (None,) if len(args) == 2 and args[1] is Ellipsis else (len(args),)
        return tuple(float(v) for v in sec.array(name, shape, None if default is None else list(default)))
    raise TypeError(f"{name}: no reader for a field of type {hint!r}")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """A dataclass's field types, resolved once."""
    return typing.get_type_hints(cls)


def _strip_none(hint: Any) -> Any:
    """``X | None`` -> ``X``."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0] if len(args) == 1 else hint
    return hint


def read_setting(cls: type, name: str, sec: Section) -> Any:
    """One field ``name`` of the dataclass ``cls`` from ``sec`` (a section holding more than ``cls``)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return read_field(sec, f, _hints(cls)[name], {})


def default_of(cls: type, name: str) -> Any:
    """The default of a dataclass field (for readers that build a field by hand)."""
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


# --------------------------------------------------------------------------- --set key.path=value


def apply_override(data: dict, item: str, source: str) -> None:
    """Set ``a.b.c=value`` in a nested mapping, the value parsed as YAML."""
    if "=" not in item:
        raise ConfigError(source, item, "an override must look like key=value (e.g. water.density=1000)")
    key, text = item.split("=", 1)
    key = key.strip()
    try:
        value = load_yaml(text)
    except yaml.YAMLError:
        raise ConfigError(source, key, f"override value {text!r} is not valid YAML") from None
    node = data
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(source, ".".join(parts[: i + 1]), "is not a section, cannot set a key inside it")
        node = nxt
    node[parts[-1]] = value


def env_seconds(name: str, default: float) -> float:
    """A time limit in seconds from the environment variable ``name`` (``default`` if unset);
    anything but a finite number > 0 is a ConfigError naming the variable."""
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"${name}", "", f"must be a number of seconds > 0, got {text!r}")
    return value
