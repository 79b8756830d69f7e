"""Frozen-dataclass configs and their command-line form.

Every run is described by a frozen dataclass; this module turns one into argparse
options (one per field, `help` from the field's metadata) and back, and saves the
resolved config next to the outputs so a run can be reproduced or resumed.

A config may be nested one level: a field whose type is a dataclass is a part, and its
fields are leaves of the config. Leaf names are unique across parts, so a flat name (a CLI
flag, a sweep override, a key of a config.json written before the parts existed) says by
itself where it goes, and the flat form (`flatten`) identifies a run whatever its layout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from cqdt.errors import ConfigError
from cqdt.io import atomic_write_text

T = TypeVar("T")


def field(default: Any, help: str, *, speed_only: bool = False, **kwargs: Any) -> Any:
    """A dataclass field with a one-line help text used by the CLI.

    `speed_only` marks a field that changes how fast a run goes, never its results: a
    resume may change it (`result_fields` leaves it out).
    """
    metadata = {"help": help, "speed_only": speed_only}
    if isinstance(default, list | dict | tuple) and not isinstance(default, str):
        value = default
        return dataclasses.field(
            default_factory=lambda: type(value)(value), metadata=metadata, **kwargs
        )
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


Leaf = tuple[str | None, dataclasses.Field[Any], Any]  # (its part or None, field, type)
_LAYOUTS: dict[type[Any], tuple[dict[str, type[Any]], dict[str, Leaf]]] = {}


def _layout(cls: type[Any]) -> tuple[dict[str, type[Any]], dict[str, Leaf]]:
    """`cls`'s parts and leaves, worked out once per class (type hints are slow to read)."""
    if cls not in _LAYOUTS:
        hints = typing.get_type_hints(cls)
        parts = {f.name: hints[f.name] for f in dataclasses.fields(cls) if _is_part(hints[f.name])}
        leaves: dict[str, Leaf] = {}
        for f in dataclasses.fields(cls):
            own: list[Leaf] = [(None, f, hints[f.name])]
            if f.name in parts:
                sub = typing.get_type_hints(parts[f.name])
                own = [(f.name, g, sub[g.name]) for g in dataclasses.fields(parts[f.name])]
            for leaf in own:
                name = leaf[1].name
                if name in leaves or name in parts:
                    raise TypeError(f"{cls.__name__}: field name {name!r} is not unique")
                leaves[name] = leaf
        _LAYOUTS[cls] = parts, leaves
    return _LAYOUTS[cls]


def _is_part(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def part_types(cls: type[Any]) -> dict[str, type[Any]]:
    """The parts of the dataclass `cls` (its dataclass-typed fields) by field name."""
    return _layout(cls)[0]


def flat_fields(cls: type[Any]) -> dict[str, Leaf]:
    """Every leaf field of the dataclass `cls` by name: (its part, None for `cls`'s own
    fields; the field; its type), in field order with each part in its place."""
    return _layout(cls)[1]


def flatten(cfg: Any) -> dict[str, Any]:
    """A (possibly nested) dataclass config as one dict, leaf name -> value: the form that
    identifies a run (resume checks, sweep keys), the same whatever the nesting."""
    return {
        name: getattr(cfg if where is None else getattr(cfg, where), name)
        for name, (where, _, _) in flat_fields(type(cfg)).items()
    }


def _route(
    cls: type[Any], values: Mapping[str, Any], where: str, *, nested: bool
) -> tuple[dict[str | None, dict[str, Any]], list[str]]:
    """`values` by the part each goes to (None: `cls` itself), lists as tuples where the
    field is a tuple, and the unknown names. Flat names go to their part; with `nested`, a
    part's name may also hold that part's values as a mapping (the layout `to_dict` writes)."""
    leaves, parts = flat_fields(cls), part_types(cls)
    routed: dict[str | None, dict[str, Any]] = {None: {}, **{p: {} for p in parts}}
    unknown: list[str] = []
    items: list[tuple[str | None, str, Any]] = []
    for key, value in values.items():
        if nested and key in parts:
            if not isinstance(value, Mapping):
                raise ConfigError(f"{where}: {key!r} must be an object of {parts[key].__name__}")
            items.extend((key, name, v) for name, v in value.items())
        else:
            items.append((None, key, value))
    for given, name, value in items:
        if name not in leaves or (given is not None and leaves[name][0] != given):
            unknown.append(name if given is None else f"{given}.{name}")
            continue
        target, _, tp = leaves[name]
        if name in routed[target]:
            raise ConfigError(f"{where}: {name!r} is given twice (flat and in its part)")
        if isinstance(value, list) and typing.get_origin(unwrap_optional(tp)[0]) is tuple:
            value = tuple(value)
        routed[target][name] = value
    return routed, unknown


def _assemble(cls: type[T], routed: dict[str | None, dict[str, Any]], base: T | None) -> T:
    changes = dict(routed[None])
    for name, values in routed.items():
        if name is not None and (values or base is None):
            start = getattr(base, name) if base is not None else part_types(cls)[name]()
            changes[name] = dataclasses.replace(start, **values)
    if base is None:
        return cls(**changes)
    return dataclasses.replace(base, **changes)  # type: ignore[type-var]


def replace_flat(cfg: T, values: Mapping[str, Any]) -> T:
    """`cfg` with the fields named (flat names, each routed to its part) set to `values`; a
    name `cfg` does not have is a ConfigError naming it."""
    cls = type(cfg)
    routed, unknown = _route(cls, values, cls.__name__, nested=False)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} fields {sorted(unknown)}")
    return _assemble(cls, routed, cfg)


def from_flat(cls: type[T], values: Mapping[str, Any]) -> T:
    """`cls` from flat field names (defaults for the rest); unknown names: ConfigError."""
    return replace_flat(cls(), values)


def resolve_preset(
    table: typing.Mapping[str, typing.Mapping[str, Any]], name: str, what: str
) -> dict[str, Any]:
    """The field values of preset `name` in `table` (a preset table, as data): its own
    entries over those of the preset its `base` key names, recursively. Both TrainConfig's
    and CPQConfig's presets are such tables."""
    chain: list[str] = []
    values: dict[str, Any] = {}
    while name is not None:
        if name not in table:
            raise ConfigError(f"unknown {what} preset {name!r}; choose from {sorted(table)}")
        if name in chain:
            raise ConfigError(f"{what} presets: {' -> '.join([*chain, name])} is a cycle")
        chain.append(name)
        entry = dict(table[name])
        name = entry.pop("base", None)
        values = {**entry, **values}
    return values


def result_fields(cls: type[Any], values: dict[str, Any]) -> dict[str, Any]:
    """`values` (a config in flat form, `flatten`) without the fields of `cls` marked
    `speed_only`: what must match for a run to be resumed."""
    skip = {name for name, (_, f, _) in flat_fields(cls).items() if f.metadata.get("speed_only")}
    return {k: v for k, v in values.items() if k not in skip}


def unwrap_optional(tp: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def add_dataclass_arguments(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type[Any],
    parts: typing.Mapping[str, tuple[str, ...]] | None = None,
) -> None:
    """Add one `--field-name` option per leaf field of the dataclass `cls`; with `parts`
    (group name -> field names), the options are listed in one help group per part."""
    target: dict[str, Any] = {}
    if parts is not None and isinstance(parser, argparse.ArgumentParser):
        for name, names in parts.items():
            group = parser.add_argument_group(f"{name} options")
            target.update(dict.fromkeys(names, group))
    for _, f, hint in flat_fields(cls).values():
        where = target.get(f.name, parser)
        tp, optional = unwrap_optional(hint)
        flag = "--" + f.name.replace("_", "-")
        default = (
            f.default
            if f.default is not dataclasses.MISSING
            else (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        )
        help_text = f.metadata.get("help", "")
        help_text = f"{help_text} (default: {default!r})"
        origin = typing.get_origin(tp)
        if tp is bool:
            where.add_argument(
                flag,
                dest=f.name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=help_text,
            )
        elif origin in (list, tuple):
            (elem,) = typing.get_args(tp)[:1]
            where.add_argument(
                flag, dest=f.name, type=elem, nargs="+", default=None, help=help_text
            )
        elif origin is typing.Literal:
            choices = typing.get_args(tp)
            where.add_argument(flag, dest=f.name, choices=choices, default=None, help=help_text)
        else:
            conv = (
                (lambda s: None if s.lower() == "none" else float(s))
                if (optional and tp is float)
                else (
                    (lambda s: None if s.lower() == "none" else int(s))
                    if (optional and tp is int)
                    else tp
                )
            )
            where.add_argument(flag, dest=f.name, type=conv, default=None, help=help_text)


def from_namespace(cls: type[T], ns: argparse.Namespace, base: T | None = None) -> T:
    """Build `cls` from parsed options; unset options keep `base`'s (or the default) value."""
    names = flat_fields(cls)
    given = {k: v for k, v in vars(ns).items() if k in names and v is not None}
    start = base if base is not None else cls()
    return replace_flat(start, given)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (possibly nested) dataclass config, nested as `cfg` is."""
    return dataclasses.asdict(cfg)


def save_config(cfg: Any, path: str | Path) -> None:
    """Write the resolved config as JSON, atomically."""
    atomic_write_text(Path(path), json.dumps(to_dict(cfg), indent=2, sort_keys=True) + "\n")


def load_config(cls: type[T], path: str | Path) -> T:
    """Read a config written by `save_config`; unknown keys are an error, missing keep defaults."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{path}: unreadable config ({err}); fix or delete it") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config is a JSON object, got {type(data).__name__}")
    return from_dict(cls, data, where=str(path))


def from_dict(cls: type[T], values: Mapping[str, Any], where: str = "config") -> T:
    """`cls` from a `to_dict` result, or from its flat form: a flat name goes to its part, so
    every config.json written before the parts were nested still loads. Unknown keys are
    an error, missing ones keep their defaults, lists become tuples."""
    routed, unknown = _route(cls, values, where, nested=True)
    if unknown:
        raise ConfigError(f"{where}: unknown config keys {sorted(unknown)} for {cls.__name__}")
    try:
        return _assemble(cls, routed, None)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: invalid {cls.__name__} ({err})") from None
