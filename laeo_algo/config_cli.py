"""Every config field on the command line: ``--set FIELD=VALUE``, type-checked.

The configs are frozen dataclasses (``laeo_algo/agents/*.py``); :func:`parse_overrides` turns
``["critic_lr=1e-4", "actor_hidden=256,256"]`` into typed values by each field's annotation:
``int``, ``float``, ``bool`` (true/false/1/0/yes/no), ``str`` and ``Literal`` choices,
``X | None`` (``none``), tuples (``256,256`` or ``(256, 256)``; nested:
``"((32, 8, 4), (64, 4, 2))"``). A field the config does not have is one error listing the
valid names with a "did you mean"; a value of the wrong type names the field, the type and an
example. Errors are :class:`ConfigArgumentError` (a ``ValueError``), one line each.
"""

from __future__ import annotations

import ast
import dataclasses
import types
import typing
from collections.abc import Sequence
from typing import Any, Literal, get_args, get_origin, get_type_hints

from laeo_data.paths import did_you_mean


class ConfigArgumentError(ValueError):
    """A ``--set`` item that does not fit the config (unknown field, bad value)."""


def field_types(config_class: type[Any]) -> dict[str, Any]:
    """Field name -> resolved annotation of a config dataclass."""
    hints = get_type_hints(config_class)
    return {f.name: hints[f.name] for f in dataclasses.fields(config_class)}


def describe_type(tp: Any) -> str:
    """A short human name of an annotation (``int``, ``one of 'a', 'b'``, ``tuple of int``)."""
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        inner = " or ".join(describe_type(a) for a in rest)
        return f"{inner} or none" if len(rest) < len(args) else inner
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"tuple of {describe_type(args[0])}"
        return "tuple (" + ", ".join(describe_type(a) for a in args) + ")"
    return getattr(tp, "__name__", str(tp))


def _example(tp: Any) -> str:
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        return str(args[0])
    if origin in (typing.Union, types.UnionType):
        return _example(next(a for a in args if a is not type(None)))
    if origin is tuple:
        inner = args[0]
        if get_origin(inner) is tuple:
            return '"((32, 8, 4), (64, 4, 2))"'
        return ",".join([_example(inner)] * 2)
    return {int: "256", float: "3e-4", bool: "true", str: "text"}.get(tp, "...")


_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}


def _convert(tp: Any, value: Any) -> Any:
    """``value`` (a string, or a parsed literal inside a tuple) as type ``tp``; ValueError."""
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        text = str(value)
        for choice in args:
            if text == str(choice):
                return choice
        raise ValueError
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and str(value).strip().lower() in ("none", "null", ""):
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value)
            except ValueError:
                continue
        raise ValueError
    if origin is tuple:
        items = _items(value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v) for v in items)
        if len(items) != len(args):
            raise ValueError
        return tuple(_convert(a, v) for a, v in zip(args, items, strict=True))
    if tp is bool:
        if isinstance(value, bool):
            return value
        text = str(value).strip().lower()
        if text in _TRUE | _FALSE:
            return text in _TRUE
        raise ValueError
    if tp is int:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        if isinstance(value, int | float):
            return int(value)
        text = str(value).strip().replace("_", "")
        try:
            return int(text)
        except ValueError:
            number = float(text)  # 1e5 is a whole number
            if not number.is_integer():
                raise
            return int(number)
    if tp is float:
        if isinstance(value, bool):
            raise ValueError
        return float(str(value).strip().replace("_", "") if isinstance(value, str) else value)
    if tp is str:
        return str(value)
    raise ValueError


def _items(value: Any) -> Sequence[Any]:
    if isinstance(value, list | tuple):
        return value
    text = str(value).strip()
    if text in ("", "()"):
        return ()
    try:
        parsed = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        parsed = None
    if isinstance(parsed, list | tuple):
        return parsed
    return [part.strip() for part in text.strip("()[]").split(",") if part.strip()]


def parse_overrides(config_class: type[Any], items: Sequence[str]) -> dict[str, Any]:
    """``["field=value", ...]`` -> ``{field: typed value}`` for ``config_class``.

    Raises:
        ConfigArgumentError: an item without ``=``, a field ``config_class`` lacks (the message
            lists the valid names and the closest one) or a value that is not of the field's
            type (the message names the type and gives an example).
    """
    types_by_name = field_types(config_class)
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not name:
            raise ConfigArgumentError(
                f"--set {item!r} is not FIELD=VALUE; write e.g. --set critic_lr=1e-4"
            )
        if name not in types_by_name:
            raise ConfigArgumentError(
                f"--set {name}: {config_class.__name__} has no field {name!r}"
                f"{did_you_mean(name, types_by_name)}; valid fields: "
                f"{', '.join(sorted(types_by_name))}"
            )
        tp = types_by_name[name]
        try:
            out[name] = _convert(tp, text)
        except (ValueError, TypeError, OverflowError):
            raise ConfigArgumentError(
                f"--set {name}={text}: expected {describe_type(tp)}, got {text!r}; "
                f"write e.g. --set {name}={_example(tp)}"
            ) from None
    return out


def format_config(cfg: Any) -> str:
    """One ``field = value`` line per field of a config dataclass, in field order."""
    fields = dataclasses.fields(cfg)
    width = max(len(f.name) for f in fields)
    return "\n".join(f"  {f.name:<{width}} = {getattr(cfg, f.name)!r}" for f in fields)


__all__ = [
    "ConfigArgumentError",
    "describe_type",
    "did_you_mean",
    "field_types",
    "format_config",
    "parse_overrides",
]
