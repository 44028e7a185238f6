"""Typed, validated configuration: YAML mappings -> frozen dataclasses, with errors that name the key.

Both programs use this: the bridge on the Pi (which must stay free of numpy) and the ground station. A
section is a frozen dataclass whose fields are declared with `option(...)`: a default, a one-line
description and the constraints. `build(SectionClass, mapping)` checks every key against the
declaration and fails with the full key path and what was expected, for example::

    controller.cbf.gamma_theta: expected a number > 0, got "ten"
    controller.cbf.gama: unknown key (did you mean "gamma_phi"?)

Unknown keys are errors, never silently ignored (the python-control rule: a misspelled option must not
fall back to a default without anyone noticing).

Files and `--set` values are read by `load_yaml`, which takes only true/false as booleans (as YAML 1.2 does):
YAML 1.1 also reads yes/no/on/off as booleans, which made `realtime: off` a refused `false`. A choice gets the
word the user wrote; a boolean option still takes yes/no/on/off (see `_BOOL_WORDS`).
"""

from __future__ import annotations

import dataclasses
import difflib
import enum
import math
import re
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import yaml

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")  # a section: a dataclass

# What a boolean option accepts besides true/false: the YAML 1.1 words, which `load_yaml` leaves as strings.
_BOOL_WORDS = {"yes": True, "on": True, "true": True, "no": False, "off": False, "false": False}


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range.

    `path` is the dotted key path (``controller.cbf.gamma_theta``), `message` what was expected.
    """

    def __init__(self, path: str, message: str) -> None:
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


class _WordLoader(yaml.SafeLoader):
    """SafeLoader whose booleans are true/false only (YAML 1.2): yes/no/on/off stay the words they are."""


_WordLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_WordLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)


def load_yaml(text: str) -> Any:
    """Parse YAML text as configuration: `yaml.safe_load`, except that only true/false are booleans."""
    return yaml.load(text, Loader=_WordLoader)


def parse_assignment(text: str, example: str = "controller.cbf.gamma_phi=3") -> dict[str, Any]:
    """`controller.cbf.gamma_phi=3` -> {"controller": {"cbf": {"gamma_phi": 3}}} (the value read by `load_yaml`).

    `example` is the assignment the error for a text without '=' shows (each program names one of its own keys)."""
    if "=" not in text:
        raise ConfigError(text, f"expected KEY=VALUE (for example {example})")
    key, value = text.split("=", 1)
    parts = [p for p in key.strip().split(".") if p]
    if not parts:
        raise ConfigError(text, "expected a dotted key before '='")
    out: dict[str, Any] = {}
    node = out
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    try:
        node[parts[-1]] = load_yaml(value)
    except yaml.YAMLError as exc:
        raise ConfigError(key.strip(), f"the value is not valid YAML: {exc}") from None
    return out


def option(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    length: int | None = None,
    min_length: int | None = None,
    unit: str = "",
) -> Any:
    """Declare a configuration field: its default, its documentation and its constraints.

    Numeric bounds (gt/ge/lt/le) apply to a number and to every element of a tuple of numbers.
    `length` fixes the number of elements of a tuple; `min_length` sets a lower bound.
    """
    meta = {
        "doc": doc,
        "gt": gt,
        "ge": ge,
        "lt": lt,
        "le": le,
        "length": length,
        "min_length": min_length,
        "unit": unit,
    }
    if isinstance(default, (list, dict)) or dataclasses.is_dataclass(default):
        frozen = _freeze(default)
        return dataclasses.field(default_factory=lambda: frozen, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _freeze(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def _describe_value(value: Any) -> str:
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, str):
        return f'"{value}"'
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    return repr(value)


def _as_written(value: Any, choices: Iterable[Any]) -> Any:
    """A choice of words given as a number (`natnet_version: 4.1`): the word it is, if that is a choice.

    YAML reads an unquoted 4.1 as a float; the choice is the text "4.1". Other values pass through unchanged."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        words = [c for c in choices if isinstance(c, str)]
        for word in words:
            try:
                if float(word) == value:
                    return word
            except ValueError:
                continue
    return value


def _bounds_text(meta: Mapping[str, Any]) -> str:
    parts = []
    for key, sym in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{sym} {meta[key]:g}")
    return " and ".join(parts)


def _check_number(value: Any, path: str, meta: Mapping[str, Any], integer: bool) -> float | int:
    kind = "an integer" if integer else "a number"
    bounds = _bounds_text(meta)
    expected = f"{kind} {bounds}".strip()
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(path, f"expected {expected}, got {_describe_value(value)}")
    if integer and not isinstance(value, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ConfigError(path, f"expected {expected}, got {_describe_value(value)}")
    if not math.isfinite(value):
        raise ConfigError(path, f"expected {expected} (finite), got {_describe_value(value)}")
    for key, ok in (
        ("gt", lambda v, b: v > b),
        ("ge", lambda v, b: v >= b),
        ("lt", lambda v, b: v < b),
        ("le", lambda v, b: v <= b),
    ):
        bound = meta.get(key)
        if bound is not None and not ok(value, bound):
            raise ConfigError(path, f"expected {expected}, got {_describe_value(value)}")
    return value if integer else float(value)


def _convert(value: Any, tp: Any, path: str, meta: Mapping[str, Any]) -> Any:
    """`value` as the declared type `tp`, checked against the field's constraints `meta`; ConfigError names `path`."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _convert_union(value, get_args(tp), path, meta)
    if (isinstance(tp, type) and issubclass(tp, enum.Enum)) or origin is Literal:
        return _convert_choice(value, tp, path)
    if tp is bool:
        if isinstance(value, str) and value.lower() in _BOOL_WORDS:
            return _BOOL_WORDS[value.lower()]
        if not isinstance(value, bool):
            raise ConfigError(path, f"expected true or false, got {_describe_value(value)}")
        return value
    if tp in (int, float):
        return _check_number(value, path, meta, integer=tp is int)
    if tp is str:
        return _convert_str(value, path, meta)
    if origin is tuple:
        return _convert_tuple(value, get_args(tp), path, meta)
    if origin is dict:
        key_t, val_t = get_args(tp)
        if not isinstance(value, Mapping):
            raise ConfigError(path, f"expected a mapping, got {_describe_value(value)}")
        return {
            _convert(k, key_t, f"{path}.{k}", {}): _convert(v, val_t, f"{path}.{k}", meta)
            for k, v in value.items()
        }
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a type hint is a class, never an instance
        return build(tp, value, path)
    raise TypeError(f"{path}: unsupported configuration type {tp!r}")  # a bug in a section, not in a file


def _convert_union(value: Any, args: tuple[Any, ...], path: str, meta: Mapping[str, Any]) -> Any:
    non_none = [a for a in args if a is not type(None)]
    if value is None and len(non_none) < len(args):
        return None
    if len(non_none) == 1:
        return _convert(value, non_none[0], path, meta)
    errors = []
    for alt in non_none:
        try:
            return _convert(value, alt, path, meta)
        except ConfigError as exc:
            errors.append(exc.message)
    raise ConfigError(path, " or ".join(errors))


def _convert_choice(value: Any, tp: Any, path: str) -> Any:
    """An Enum member or a Literal's value: the word as written (or the word a number stands for)."""
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, tp):
            return value
        members: dict[Any, Any] = {m.value: m for m in tp}
    else:
        members = {a: a for a in get_args(tp)}
    value = _as_written(value, members)
    if value not in members:
        choices = ", ".join(_describe_value(v) for v in members)
        raise ConfigError(path, f"expected one of {choices}, got {_describe_value(value)}")
    return members[value]


def _convert_str(value: Any, path: str, meta: Mapping[str, Any]) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):  # YAML read a number (`id: 01` is 1)
        raise ConfigError(path, f"expected a string, got {_describe_value(value)} (YAML reads this as a number: "
                                "write it in quotes)")
    if not isinstance(value, str):
        raise ConfigError(path, f"expected a string, got {_describe_value(value)}")
    if meta.get("min_length") and len(value) < meta["min_length"]:
        raise ConfigError(path, f"expected a string of at least {meta['min_length']} characters, got {_describe_value(value)}")
    return value


def _convert_tuple(value: Any, args: tuple[Any, ...], path: str, meta: Mapping[str, Any]) -> tuple[Any, ...]:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(path, f"expected a list, got {_describe_value(value)}")
    if len(args) == 2 and args[1] is Ellipsis:
        item_types = [args[0]] * len(value)
        length = meta.get("length")
        if length is not None and len(value) != length:
            raise ConfigError(path, f"expected a list of {length} elements, got {_describe_value(value)}")
        min_length = meta.get("min_length")
        if min_length is not None and len(value) < min_length:
            raise ConfigError(path, f"expected a list of at least {min_length} elements, got {_describe_value(value)}")
    else:
        item_types = list(args)
        if len(value) != len(item_types):
            raise ConfigError(path, f"expected a list of {len(item_types)} elements, got {_describe_value(value)}")
    return tuple(_convert(v, t, f"{path}[{i}]", meta) for i, (v, t) in enumerate(zip(value, item_types)))


def build(cls: type[T], data: Any, path: str = "") -> T:
    """Build the dataclass `cls` from a mapping, validating every key; missing keys take their defaults."""
    if data is None:
        data = {}
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(path, f"expected a mapping, got {_describe_value(data)}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            where = f"{path}.{key}" if path else str(key)
            close = difflib.get_close_matches(str(key), list(fields), n=1)
            hint = f' (did you mean "{close[0]}"?)' if close else f" (known keys: {', '.join(fields)})"
            raise ConfigError(where, f"unknown key{hint}")
    kwargs = {}
    for name, field in fields.items():
        if name in data:
            where = f"{path}.{name}" if path else name
            kwargs[name] = _convert(data[name], hints[name], where, field.metadata)
    try:
        obj = cls(**kwargs)
    except ConfigError:
        raise
    check = getattr(obj, "validate", None)
    if check is not None:
        try:
            check()
        except ConfigError as exc:
            if path and not exc.path.startswith(path):
                raise ConfigError(f"{path}.{exc.path}" if exc.path else path, exc.message) from None
            raise
    return obj


def merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge two raw mappings: keys of `override` win, nested mappings merge recursively."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain mappings and lists (what a YAML file of the same values would hold)."""
    if isinstance(obj, enum.Enum):
        return obj.value
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple):
        return [to_plain(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj


def iter_options(cls: type, prefix: str = "") -> typing.Iterator[tuple[str, dataclasses.Field, Any]]:
    """Every option of a section tree: (dotted path, field, resolved type), depth first."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        path = f"{prefix}.{f.name}" if prefix else f.name
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):  # a type hint is a class, never an instance
            yield path, f, tp
            yield from iter_options(tp, path)
        else:
            yield path, f, tp


def with_updates(obj: T, updates: Mapping[str, Any]) -> T:
    """Rebuild a validated section with some keys replaced (validation runs again)."""
    return build(type(obj), merge(to_plain(obj), updates))


def read_yaml_files(paths: Iterable[str | Path]) -> dict[str, Any]:
    """Read and deep-merge YAML files in order (later files override earlier ones)."""
    merged: dict[str, Any] = {}
    for p in paths:
        path = Path(p)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ConfigError("", f"cannot read config file {path}: {exc.strerror}") from None
        try:
            data = load_yaml(text)
        except yaml.YAMLError as exc:
            raise ConfigError("", f"{path}: not valid YAML: {exc}") from None
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError("", f"{path}: expected a mapping of sections at the top level")
        merged = merge(merged, data)
    return merged
