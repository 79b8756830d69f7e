"""Frozen-dataclass configs and their command-line form.

Every run is described by a frozen dataclass; this module turns one into argparse
options (one per field, `help` from the field's metadata) and back, and saves the
resolved config next to the outputs so a run can be reproduced or resumed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import types
import typing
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
    """`values` (a config as a dict) without the fields of `cls` marked `speed_only`:
    what must match for a run to be resumed."""
    skip = {f.name for f in dataclasses.fields(cls) if f.metadata.get("speed_only")}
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
    """Add one `--field-name` option per field of the dataclass `cls`; with `parts` (part
    name -> field names), the options are listed in one help group per part."""
    hints = typing.get_type_hints(cls)
    target: dict[str, Any] = {}
    if parts is not None and isinstance(parser, argparse.ArgumentParser):
        for name, names in parts.items():
            group = parser.add_argument_group(f"{name} options")
            target.update(dict.fromkeys(names, group))
    for f in dataclasses.fields(cls):
        where = target.get(f.name, parser)
        tp, optional = unwrap_optional(hints[f.name])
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
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    given = {k: v for k, v in vars(ns).items() if k in names and v is not None}
    hints = typing.get_type_hints(cls)
    for k, v in given.items():
        if typing.get_origin(unwrap_optional(hints[k])[0]) is tuple:
            given[k] = tuple(v)
    start = base if base is not None else cls()
    return dataclasses.replace(start, **given)  # type: ignore[type-var]


def to_dict(cfg: Any) -> dict[str, Any]:
    """A JSON-ready dict of a (possibly nested) dataclass config."""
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


def from_dict(cls: type[T], values: dict[str, Any], where: str = "config") -> T:
    """`cls` from a `to_dict` result (lists back to tuples); unknown keys are an error."""
    data = dict(values)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{where}: unknown config keys {sorted(unknown)} for {cls.__name__}")
    hints = typing.get_type_hints(cls)
    for k, v in list(data.items()):
        if isinstance(v, list) and typing.get_origin(unwrap_optional(hints[k])[0]) is tuple:
            data[k] = tuple(v)
    try:
        return cls(**data)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: invalid {cls.__name__} ({err})") from None
