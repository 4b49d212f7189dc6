"""Name-with-parameters specs shared by every registry: ``name:key=value,key=value``."""

from __future__ import annotations

from collections.abc import Mapping
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mts_eval.errors import MtsError


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """Split ``"sphere:r=0.09,polar=30"`` into ``("sphere", {"r": "0.09", "polar": "30"})``."""
    name, _, rest = spec.partition(":")
    params: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise MtsError(f"spec {spec!r}: parameter {item!r} is not key=value")
        if key.strip() in params:  # the last would replace the first, unsaid
            raise MtsError(f"spec {spec!r}: parameter {key.strip()!r} is given twice")
        params[key.strip()] = value.strip()
    if not name.strip():
        raise MtsError(f"spec {spec!r}: no name before ':'")
    return name.strip(), params


def with_full_paths(spec: str, folder: Path, keys: tuple[str, ...] = ("model",)) -> str:
    """``spec`` with each file its ``keys`` name (``model=pepper.toml``) that exists in
    ``folder`` given by its full path: how run.json keeps it, so that a later command
    reading the run (a report of a replay folder, say) reads the same file wherever it
    runs. A value that names no file there (a plugin's model name) is left as it is."""
    name, params = parse_spec(spec)
    moved = {
        k: str(folder / v)
        if k in keys and not Path(v).is_absolute() and (folder / v).is_file()
        else v
        for k, v in params.items()
    }
    if moved == params:
        return spec
    return f"{name}:" + ",".join(f"{k}={v}" for k, v in moved.items())


def plugin_names(builtins: Mapping[str, Any], group: str) -> list[str]:
    """Built-in names, then those of the entry-point ``group``'s installed plugins."""
    plugins = {ep.name for ep in entry_points(group=group)}
    return list(builtins) + sorted(plugins - set(builtins))


def find_class(kind: str, name: str, builtins: Mapping[str, Any], group: str) -> Any:
    """The class registered as ``name``: a built-in, else a plugin of the entry-point
    ``group`` (loaded); one error line naming the known ones otherwise."""
    if name in builtins:
        return builtins[name]
    plugins = {ep.name: ep for ep in entry_points(group=group)}
    if name in plugins:
        return plugins[name].load()
    known = ", ".join(plugin_names(builtins, group))
    raise MtsError(f"unknown {kind} {name!r}; known: {known}")


def float_params(spec: str, params: dict[str, str], allowed: dict[str, float]) -> dict[str, float]:
    """``allowed`` defaults overridden by ``params``, every value parsed as float."""
    unknown = set(params) - set(allowed)
    if unknown:
        raise MtsError(
            f"spec {spec!r}: unknown parameter(s) {sorted(unknown)}; known: {sorted(allowed)}"
        )
    out = dict(allowed)
    for key, value in params.items():
        try:
            out[key] = float(value)
        except ValueError:
            raise MtsError(f"spec {spec!r}: {key}={value!r} is not a number") from None
    return out


def parse_grid(text: str) -> NDArray[np.float64]:
    """``"a:b:n"`` (n values from a to b inclusive) or ``"x,y,z"`` as a float array."""
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            with np.errstate(invalid="ignore"):  # an infinite end: refused below
                values = np.linspace(float(start), float(stop), int(count))
        else:
            values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise MtsError(
            f"grid {text!r}: expected START:STOP:COUNT or comma-separated numbers"
        ) from None
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise MtsError(
            f"grid {text!r}: {'no values' if values.size == 0 else 'a value is not finite'}"
        )
    return values


def number_text(value: float) -> str:
    """A number as a spec or a command line takes it back exactly: a whole number as an
    integer, another as its short form (``0.06``) where that reads back to the same float,
    else in full (``2.9091569012525733``). Rounded, a threshold could land on the other
    side of a value and name another setting."""
    value = float(value)
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    short = f"{value:g}"
    return short if float(short) == value else repr(value)
