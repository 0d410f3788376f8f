"""``--set key=value`` overrides on nested frozen config dataclasses (``icoil resim --set``).

``mpc.d_safe_m=0.06`` replaces the field ``d_safe_m`` of the ``mpc`` member of the config
(``dataclasses.replace`` all the way down; the configs are never mutated). Values are Python
literals (``0.2``, ``True``, ``(1, 2)``, ``'ipopt'``); a bare word that is not a literal is
taken as a string (``mpc.solver=ipopt``). Unknown keys, a path through a field that is not a
dataclass, and a value whose type does not fit the field's current value are rejected with
:class:`OverrideError`, naming the fields that do exist.
"""

from __future__ import annotations

import ast
import dataclasses
from collections.abc import Iterable
from typing import Any

from .errors import ReplayError


class OverrideError(ReplayError, ValueError):
    """A ``--set`` assignment that names no field or gives a value of the wrong kind."""


def parse_assignment(text: str) -> tuple[list[str], Any]:
    """``"mpc.d_safe_m=0.06"`` -> (["mpc", "d_safe_m"], 0.06)."""
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key or any(not part.isidentifier() for part in key.split(".")):
        raise OverrideError(f"--set {text!r}: expected dotted.key=value")
    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw  # a bare word: a string
    return key.split("."), value


def _coerce(path: str, old: Any, value: Any) -> Any:
    """Fit ``value`` to the kind of the field's current value (int -> float is fine)."""
    if old is None or value is None:
        return value
    if isinstance(old, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(old, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(old, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif isinstance(old, str):
        return str(value)
    elif isinstance(old, tuple):
        if isinstance(value, (tuple, list)):
            return tuple(value)
    elif dataclasses.is_dataclass(old):
        raise OverrideError(f"{path} is a group of settings ({type(old).__name__}); set one of its "
                            f"fields: {', '.join(_names(old))}")
    else:
        return value
    raise OverrideError(f"{path}: {value!r} is not a {type(old).__name__} (now {old!r})")


def _names(cfg: Any) -> list[str]:
    return [f.name for f in dataclasses.fields(cfg) if f.init]


def set_path(cfg: Any, path: list[str], value: Any, _done: str = "") -> Any:
    """A copy of the dataclass ``cfg`` with the field at ``path`` replaced by ``value``."""
    name = path[0]
    here = f"{_done}.{name}" if _done else name
    if not dataclasses.is_dataclass(cfg):
        raise OverrideError(f"{_done} is not a group of settings; cannot set {here}")
    if name not in _names(cfg):
        raise OverrideError(f"unknown setting {here!r}; {type(cfg).__name__} has: {', '.join(_names(cfg))}")
    old = getattr(cfg, name)
    new = set_path(old, path[1:], value, here) if len(path) > 1 else _coerce(here, old, value)
    try:
        return dataclasses.replace(cfg, **{name: new})
    except (TypeError, ValueError) as exc:  # a config's own __post_init__ check
        raise OverrideError(f"{here}={value!r} rejected: {exc}") from exc


def apply_overrides(cfg: Any, assignments: Iterable[str]) -> Any:
    """Apply ``key=value`` strings in order; returns the new config (``cfg`` is unchanged)."""
    for text in assignments:
        path, value = parse_assignment(text)
        cfg = set_path(cfg, path, value)
    return cfg
