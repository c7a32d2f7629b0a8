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
from .reps import ContextualREPSLoss, REPSLoss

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
