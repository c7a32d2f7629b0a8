"""REPS and contextual REPS: plain functions (:mod:`.functional`) and torchrl loss modules."""

from .functional import (
    creps_dual,
    creps_weights,
    decoupled_kl_update,
    effective_sample_size,
    kl_bounded_update,
    kl_to_uniform,
    reps_dual,
    reps_weights,
    weighted_fit,
)

# The loss modules need torchrl and tensordict (seconds to import): loaded on first use.
_LAZY = {"REPSLoss": ".reps", "ContextualREPSLoss": ".reps"}


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "ContextualREPSLoss",
    "REPSLoss",
    "creps_dual",
    "creps_weights",
    "decoupled_kl_update",
    "effective_sample_size",
    "kl_bounded_update",
    "kl_to_uniform",
    "reps_dual",
    "reps_weights",
    "weighted_fit",
]
