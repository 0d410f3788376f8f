"""Deterministic sample messages of any type, built from the type store's field definitions."""

from __future__ import annotations

import numpy as np
from rosbags.typesys.store import Nodetype

from keyspace import topics
from keyspace.types import msg_class, shipped_types, typestore

_NUMPY = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
          "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
          "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64}


def _base(kind: str, seed: int):
    if kind == "string":
        return f"s{seed}/é"
    if kind == "bool":
        return seed % 2 == 1
    if kind.startswith("float"):
        return float(np.float32(seed * 0.25 + 0.125))
    if kind in ("uint8", "byte", "char"):
        return seed % 200
    return seed % 100 + 1


def _value(node, seed: int):
    kind, spec = node
    if kind == Nodetype.BASE:
        return _base(spec[0], seed)
    if kind == Nodetype.NAME:
        return sample(spec, seed)
    sub, length = spec
    n = length if kind == Nodetype.ARRAY else 3
    if sub[0] == Nodetype.BASE and sub[1][0] in _NUMPY:
        return np.array([_base(sub[1][0], seed + i) for i in range(n)], dtype=_NUMPY[sub[1][0]])
    return [_value(sub, seed + i) for i in range(n)]


def sample(typename: str, seed: int = 1):
    _, fields = typestore().fielddefs[typename]
    return msg_class(typename)(**{name: _value(node, seed + i) for i, (name, node) in enumerate(fields)})


def contract_types() -> list[str]:
    """Every type in the topic contract plus every shipped .msg type."""
    return sorted({t.typename for t in topics.ALL} | set(shipped_types()))
