r"""Trainable policies: ``nn.Module``\ s whose forward returns a :class:`LinearGaussian`.

The mean matrix A is a free parameter; Σ = L Lᵀ is parameterised by the strictly lower part
of L and log diag(L), so every parameter value gives a valid positive-definite Σ and a torch
optimiser can move freely.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ._checks import as_tensor, check_finite, check_shape
from .distributions import LinearGaussian, checked_scale_tril, cholesky_factor

__all__ = ["LinearGaussianModule"]


class LinearGaussianModule(nn.Module):
    r"""A trainable N(θ; A Φ, L Lᵀ): what a torch optimiser (or a REPS loss) updates.

    Parameters
    ----------
    num_params : int
        P.
    num_features : int
        F (default 1: non-contextual).
    mean_matrix : tensor (P, F), optional
        Initial A (default zeros).
    covariance_matrix : tensor (P, P), optional
        Initial Σ (default identity).

    Examples
    --------
    >>> module = LinearGaussianModule(4, 2)
    >>> pi = module(torch.ones(10, 2))   # a LinearGaussian with batch shape (10,)
    """

    def __init__(self, num_params: int, num_features: int = 1, *, mean_matrix=None,
                 covariance_matrix=None, dtype=torch.float64, device=None) -> None:
        super().__init__()
        for name, value in (("num_params", num_params), ("num_features", num_features)):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        P, F = int(num_params), int(num_features)
        self.num_params, self.num_features = P, F
        self.mean_matrix = nn.Parameter(torch.zeros(P, F, dtype=dtype, device=device))
        self.tril_offdiag = nn.Parameter(torch.zeros(P, P, dtype=dtype, device=device))
        self.log_diag = nn.Parameter(torch.zeros(P, dtype=dtype, device=device))
        self.set(mean_matrix=mean_matrix, covariance_matrix=covariance_matrix)

    @torch.no_grad()
    def set(self, *, mean_matrix=None, covariance_matrix=None, scale_tril=None) -> None:
        """Overwrite A and/or Σ (or its Cholesky factor) in place, e.g. after a closed-form fit.

        Everything is validated before anything is written: a bad Σ leaves A as it was too.
        """
        P, F = self.num_params, self.num_features
        if mean_matrix is not None:
            mean_matrix = as_tensor(mean_matrix, "mean_matrix", dtype=self.mean_matrix.dtype)
            check_shape(mean_matrix, "mean_matrix", [P, F])
            check_finite(mean_matrix, "mean_matrix")
        if covariance_matrix is not None and scale_tril is not None:
            raise ValueError("give covariance_matrix or scale_tril, not both")
        if covariance_matrix is not None:
            covariance_matrix = as_tensor(covariance_matrix, "covariance_matrix",
                                          dtype=self.mean_matrix.dtype)
            check_shape(covariance_matrix, "covariance_matrix", [P, P])
            scale_tril = cholesky_factor(covariance_matrix)
        elif scale_tril is not None:
            scale_tril = checked_scale_tril(scale_tril, P, self.mean_matrix.dtype)
        if mean_matrix is not None:
            self.mean_matrix.copy_(mean_matrix)
        if scale_tril is not None:
            self.tril_offdiag.copy_(scale_tril.tril(-1))
            self.log_diag.copy_(scale_tril.diagonal().log())
            # exp(log d) is not d to the last bit: keep the factor that was set, valid until
            # an optimiser changes the parameters (their version counters tell).
            self._exact_tril = (scale_tril.clone(), self.tril_offdiag._version,
                                self.log_diag._version)

    @property
    def scale_tril(self) -> torch.Tensor:
        """L of shape (P, P), differentiable in the module's parameters.

        Without gradients, and while the parameters are those :meth:`set` wrote, it is the
        very factor that was set, so a closed-form M-step is reproduced to the last digit.
        """
        exact = getattr(self, "_exact_tril", None)
        if exact is not None and not torch.is_grad_enabled() and \
                exact[1] == self.tril_offdiag._version and exact[2] == self.log_diag._version:
            return exact[0]
        return self.tril_offdiag.tril(-1) + torch.diag(self.log_diag.exp())

    def forward(self, context=None) -> LinearGaussian:
        """The policy at context features Φ of shape (…, F) (omit for F = 1)."""
        return LinearGaussian(self.mean_matrix, scale_tril=self.scale_tril, context=context)

    def as_actor(self, *, generator: torch.Generator | None = None, context_key="context",
                 action_key="action", log_prob_key=None):
        """This policy as a torchrl actor: reads Φ, writes θ (see :mod:`vptorch.actor`).

        >>> actor = LinearGaussianModule(49).as_actor(generator=torch.Generator().manual_seed(0))
        >>> collector = Collector(env, actor, frames_per_batch=150, total_frames=4500)
        """
        from .actor import LinearGaussianActor  # tensordict loads only for actors

        return LinearGaussianActor(self, generator=generator, context_key=context_key,
                                   action_key=action_key, log_prob_key=log_prob_key)

    def extra_repr(self) -> str:
        return f"num_params={self.num_params}, num_features={self.num_features}"
