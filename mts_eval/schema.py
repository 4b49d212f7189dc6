"""Checks of the TOML files a user writes (rig profiles, manifests, grids): an unknown key
is an error naming its nearest known spelling, a value of the wrong type names the key
and the type expected. Nothing is silently ignored or coerced."""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from mts_eval.errors import MtsError


def check_keys(where: str, doc: Mapping[str, Any], known: Iterable[str]) -> None:
    """MtsError for the first key of ``doc`` not in ``known``."""
    known = list(known)
    for key in doc:
        if key not in known:
            near = difflib.get_close_matches(str(key), known, n=1)
            hint = f"; did you mean {near[0]!r}?" if near else f"; known: {', '.join(known)}"
            raise MtsError(f"{where}: unknown key {key!r}{hint}")


def check_fields(where: str, doc: Mapping[str, Any], cls: type, skip: Iterable[str] = ()) -> None:
    """``doc`` may hold only the fields of the dataclass ``cls`` (less ``skip``), each of
    its annotated type; the fields without a default are required."""
    skip = set(skip)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in skip}
    check_keys(where, doc, fields)
    hints = typing.get_type_hints(cls)
    for name, f in fields.items():
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if name not in doc:
            if required:
                raise MtsError(f"{where}: {name!r} is missing ({type_name(hints[name])})")
            continue
        if not matches(doc[name], hints[name]):
            raise MtsError(f"{where}: {name!r} must be {type_name(hints[name])}, got {doc[name]!r}")


def matches(value: Any, hint: Any) -> bool:
    """Whether a TOML value has the type ``hint`` (a list stands for a tuple; an int is a
    float; a bool is neither)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(matches(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is tuple:
        return isinstance(value, list | tuple) and all(matches(v, args[0]) for v in value)
    if origin is dict:
        return isinstance(value, dict) and all(
            matches(k, args[0]) and matches(v, args[1]) for k, v in value.items()
        )
    return isinstance(value, hint)


def type_name(hint: Any) -> str:
    """'a string', 'an integer', 'a list of strings', ... for an error message."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(type_name(a) for a in args if a is not type(None))
    if origin is tuple:
        return f"a list of {type_name(args[0]).split(' ', 1)[1]}s"
    if origin is dict:
        return "a table of strings"
    names = {str: "a string", int: "an integer", float: "a number", bool: "true or false"}
    names |= {dict: "a table", list: "an array"}
    return names.get(hint, f"a {getattr(hint, '__name__', hint)}")
