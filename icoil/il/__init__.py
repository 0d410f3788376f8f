"""Imitation learning (IL): the paper's discretized actions, CNN, dataset, training and fast inference.

Modules: ``actions`` (the M-class action table), ``model`` (network + checkpoints), ``dataset``
(the demonstration format), ``train`` (cross-entropy training), ``infer`` (batch-1 CPU path),
``plots``, ``cli`` (``icoil train``), ``errors``. See docs/il.md.
"""

from icoil.il.actions import DEFAULT_ACTION_TABLE, ActionCommand, ActionTable
from icoil.il.errors import (
    DatasetError,
    DatasetNotFoundError,
    IncompatibleModelError,
    ILError,
    InvalidActionError,
    InvalidInputError,
    ModelNotFoundError,
)

__all__ = [
    "ActionCommand", "ActionTable", "DEFAULT_ACTION_TABLE",
    "ILError", "ModelNotFoundError", "IncompatibleModelError", "InvalidActionError",
    "InvalidInputError", "DatasetError", "DatasetNotFoundError",
]
