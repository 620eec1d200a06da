"""Settings read from JSON: a frozen dataclass built from a dict, every value checked against
its field's type where it is read, with one error naming the setting."""

from __future__ import annotations

import dataclasses
import types
import typing

from dexman.errors import InvalidInputError

__all__ = ["build"]

_KINDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def build(cls, data, key: str = ""):
    """See :func:`_build`; errors start with ``config:``."""
    if key:
        return _build(cls, data, key)
    try:
        return _build(cls, data, key)
    except InvalidInputError as exc:
        text = str(exc)
        raise InvalidInputError(text if text.startswith("config") else f"config: {text}") from exc


def _build(cls, data, key: str = ""):
    """An instance of the dataclass ``cls`` from ``data``, a dict of its fields (those left
    out keep their defaults; nested dataclasses are dicts too). Raises
    :class:`InvalidInputError` naming the setting's dotted path (``train.task.lookahead``)
    for an unknown setting, a value of the wrong type (``"no"`` for a boolean, ``"zero"``
    for an integer, ``null`` where a value is needed) or one its class refuses."""
    where = key or "config"
    if not isinstance(data, dict):
        raise InvalidInputError(f"{where}: a JSON object of settings, got {_shown(data)}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise InvalidInputError(
            f"{where}: unknown setting(s) {[_join(key, u) for u in unknown]} (known: {names})"
        )
    values = {n: _value(hints[n], data[n], _join(key, n)) for n in names if n in data}
    try:
        return cls(**values)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{where}: {exc}" if key else str(exc)) from exc
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{where}: {exc}") from exc


def _join(key: str, name: str) -> str:
    return f"{key}.{name}" if key else name


def _shown(v) -> str:
    return "null" if v is None else f"{type(v).__name__} {v!r}"


def _value(tp, v, key: str):
    if dataclasses.is_dataclass(tp):
        return build(tp, v, key)
    args = typing.get_args(tp)
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        if v is None and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        for a in kinds:
            try:
                return _value(a, v, key)
            except InvalidInputError:
                continue
        what = " or ".join(_KINDS.get(a, getattr(a, "__name__", str(a))) for a in kinds)
        if type(None) in args:
            what += " or null"
        raise InvalidInputError(f"{key}: {what}, got {_shown(v)}")
    if typing.get_origin(tp) is tuple:
        if not isinstance(v, list | tuple):
            raise InvalidInputError(f"{key}: a list, got {_shown(v)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_value(args[0], x, f"{key}[{i}]") for i, x in enumerate(v))
        if len(v) != len(args):
            raise InvalidInputError(f"{key}: a list of {len(args)}, got {len(v)} items")
        return tuple(
            _value(a, x, f"{key}[{i}]") for i, (a, x) in enumerate(zip(args, v, strict=True))
        )
    if tp is bool:
        if isinstance(v, bool):
            return v
    elif tp is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
    elif tp is float:
        if isinstance(v, int | float) and not isinstance(v, bool):
            return float(v)
    elif tp is str:
        if isinstance(v, str):
            return v
    else:
        return v
    raise InvalidInputError(f"{key}: {_KINDS[tp]}, got {_shown(v)}")
