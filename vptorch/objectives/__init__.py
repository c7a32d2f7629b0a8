"""REPS and contextual REPS: plain functions (:mod:`.functional`) and torchrl loss modules."""

from . import functional
from .functional import *  # noqa: F403  (the functions, listed once in functional.__all__)

# The loss modules need torchrl and tensordict (seconds to import): loaded on first use.
_LAZY = {"REPSLoss": ".reps", "ContextualREPSLoss": ".reps"}

__all__ = sorted([*_LAZY, *functional.__all__])


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
