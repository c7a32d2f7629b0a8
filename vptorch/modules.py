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
from .distributions import LinearGaussian, cholesky_factor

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
        """Overwrite A and/or Σ (or its Cholesky factor) in place, e.g. after a closed-form fit."""
        P, F = self.num_params, self.num_features
        if mean_matrix is not None:
            mean_matrix = as_tensor(mean_matrix, "mean_matrix", dtype=self.mean_matrix.dtype)
            check_shape(mean_matrix, "mean_matrix", [P, F])
            self.mean_matrix.copy_(check_finite(mean_matrix, "mean_matrix"))
        if covariance_matrix is not None:
            covariance_matrix = as_tensor(covariance_matrix, "covariance_matrix",
                                          dtype=self.mean_matrix.dtype)
            check_shape(covariance_matrix, "covariance_matrix", [P, P])
            scale_tril = cholesky_factor(covariance_matrix)
        if scale_tril is not None:
            scale_tril = as_tensor(scale_tril, "scale_tril", dtype=self.mean_matrix.dtype)
            check_shape(scale_tril, "scale_tril", [P, P])
            diagonal = scale_tril.diagonal()
            if bool((diagonal <= 0).any()) or not bool(torch.isfinite(scale_tril).all()):
                raise ValueError("scale_tril must be finite with a strictly positive diagonal")
            self.tril_offdiag.copy_(scale_tril.tril(-1))
            self.log_diag.copy_(diagonal.log())

    @property
    def scale_tril(self) -> torch.Tensor:
        """L of shape (P, P), differentiable in the module's parameters."""
        return self.tril_offdiag.tril(-1) + torch.diag(self.log_diag.exp())

    def forward(self, context=None) -> LinearGaussian:
        """The policy at context features Φ of shape (…, F) (omit for F = 1)."""
        return LinearGaussian(self.mean_matrix, scale_tril=self.scale_tril, context=context)

    def extra_repr(self) -> str:
        return f"num_params={self.num_params}, num_features={self.num_features}"
