"""REPS and contextual REPS in plain functions, in one namespace (as torchrl's ``functional``).

The math lives in :mod:`.duals` (duals and sample weights), :mod:`.mstep` (the weighted fit),
:mod:`.trust_region` (KL-bounded M-steps) and :mod:`.mixture_em` (a mixture's shares of the
episodes); this module gathers them.
"""

from .duals import (
    creps_dual,
    creps_weights,
    effective_sample_size,
    kl_to_uniform,
    reps_dual,
    reps_weights,
)
from .mixture_em import em_shares, per_component_shares
from .mstep import check_fit_options, weighted_fit
from .trust_region import decoupled_kl_update, kl_bounded_update

__all__ = [
    "check_fit_options",
    "creps_dual",
    "creps_weights",
    "decoupled_kl_update",
    "effective_sample_size",
    "em_shares",
    "kl_bounded_update",
    "kl_to_uniform",
    "per_component_shares",
    "reps_dual",
    "reps_weights",
    "weighted_fit",
]
