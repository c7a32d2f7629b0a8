r"""Trust regions for the M-step: move towards a weighted fit only as far as a KL bound allows.

Notation: π_old = N(A_old Φ, Σ_old) the sampling policy, (A, Σ) a weighted fit
(:func:`~vptorch.objectives.weighted_fit`). KL(π_new ‖ π_old) splits exactly into a mean part
(with the old covariance) and a covariance part; both are evaluated from one eigensolve of
Σ_old⁻¹ Σ, so every trial step costs O(P).
"""

from __future__ import annotations

import math

import torch

from .._checks import as_finite_tensor, check_positive
from ..distributions import LinearGaussian, check_symmetric

__all__ = ["decoupled_kl_update", "kl_bounded_update"]


class _KLSplit:
    """KL(π_new ‖ π_old) of the interpolated policies, split into its mean and covariance parts.

    With λ_i the eigenvalues of Σ_old⁻¹ Σ (one eigensolve), the covariance part at
    Σ_β = (1 - β) Σ_old + β Σ is ½ Σ_i (β (λ_i - 1) - log(1 + β (λ_i - 1))), and the mean
    part at A_α = A_old + α (A - A_old) is α² times its value at α = 1: every trial step then
    costs O(P), not a Cholesky factorisation.
    """

    def __init__(self, old: LinearGaussian, mean_matrix, covariance_matrix, context) -> None:
        old_A = old.mean_matrix
        P = old_A.shape[-2]
        mean_matrix = as_finite_tensor(mean_matrix, "mean_matrix", dtype=old_A.dtype)
        covariance_matrix = as_finite_tensor(covariance_matrix, "covariance_matrix",
                                             dtype=old_A.dtype)
        if mean_matrix.shape != old_A.shape or covariance_matrix.shape != (P, P):
            raise ValueError(f"mean_matrix must have shape {tuple(old_A.shape)} and "
                             f"covariance_matrix ({P}, {P}), got {tuple(mean_matrix.shape)} and "
                             f"{tuple(covariance_matrix.shape)}")
        # eigvalsh reads one triangle: an asymmetric Σ was bounded as its lower half, and the
        # step returned towards the asymmetric one.
        check_symmetric(covariance_matrix, "covariance_matrix")
        old_L = old.unbroadcasted_scale_tril
        if old_L.dim() > 2:
            old_L = old_L.reshape(-1, *old_L.shape[-2:])[0]
        self.old_A, self.old_S = old_A, old_L @ old_L.mT
        self.mean_matrix, self.covariance_matrix = mean_matrix, covariance_matrix
        step = mean_matrix - old_A
        shift = step if context is None else step @ context.T  # Δμ at α = 1, (P, N)
        whitened = torch.linalg.solve_triangular(old_L, shift, upper=False)
        # A number for the step-size search (α is not differentiated); detach says so.
        self.mean_at_one = 0.5 * float(whitened.pow(2).sum(0).mean().detach())
        half = torch.linalg.solve_triangular(old_L, covariance_matrix, upper=False)
        lam = torch.linalg.eigvalsh(torch.linalg.solve_triangular(old_L, half.mT, upper=False))
        # A singular fit (fewer episodes than parameters) has λ = 0 up to rounding, which the
        # step search handles (its KL grows without bound as β → 1); a clearly negative λ is
        # a covariance that is none (it was clamped and stepped towards without a word).
        smallest, largest = (float(x) for x in torch.stack([lam.min(), lam.max()]).detach())
        if smallest < -1e-8 * max(1.0, largest):
            raise ValueError("covariance_matrix must be positive semi-definite (its smallest "
                             f"eigenvalue relative to the old covariance is {smallest:.3g})")
        self._gap = lam.clamp_min(torch.finfo(lam.dtype).tiny) - 1

    def mean(self, alpha: float) -> float:
        return alpha**2 * self.mean_at_one

    def covariance(self, beta: float) -> float:
        x = beta * self._gap
        return 0.5 * float((x - torch.log1p(x)).sum())

    def mean_matrix_at(self, alpha: float) -> torch.Tensor:
        return self.old_A + alpha * (self.mean_matrix - self.old_A)

    def covariance_matrix_at(self, beta: float) -> torch.Tensor:
        return (1 - beta) * self.old_S + beta * self.covariance_matrix


def _largest_step(kl, bound: float, iterations: int) -> float:
    """The largest step in [0, 1] with ``kl(step) <= bound`` for an increasing ``kl``."""
    if kl(1.0) <= bound:
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if kl(mid) <= bound:
            lo = mid
        else:
            hi = mid
    return lo


def kl_bounded_update(old: LinearGaussian, mean_matrix, covariance_matrix, bound: float, *,
                      context=None, iterations: int = 40):
    r"""Move from ``old`` towards a fitted (A, Σ) only as far as KL(π_new ‖ π_old) ≤ ``bound``.

    The weights of REPS meet their bound, but a Gaussian fitted to fewer effective samples
    than parameters can move much further from the sampling policy. This M-step interpolates
    A_α = A_old + α (A - A_old), Σ_α = (1 - α) Σ_old + α Σ (positive definite for every α)
    and bisects for the largest α ∈ [0, 1] with mean KL over ``context`` (N, F) within the
    bound. The KL at each trial α costs O(P) after one eigensolve (see
    :func:`decoupled_kl_update` for its two parts).

    Returns
    -------
    mean_matrix : tensor (P, F)
    covariance_matrix : tensor (P, P)
    alpha : float
    """
    check_positive(bound, "bound")
    split = _KLSplit(old, mean_matrix, covariance_matrix, context)
    alpha = _largest_step(lambda a: split.mean(a) + split.covariance(a), bound, iterations)
    if alpha == 1.0:
        return split.mean_matrix, split.covariance_matrix, 1.0
    return split.mean_matrix_at(alpha), split.covariance_matrix_at(alpha), alpha


def decoupled_kl_update(old: LinearGaussian, mean_matrix, covariance_matrix,
                        mean_bound: float | None, covariance_bound: float, *, context=None):
    r"""Step the mean and the covariance towards a fitted (A, Σ) under separate KL bounds.

    KL(π_new ‖ π_old) splits exactly into a mean part, with the old covariance, and a
    covariance part (the decoupled bounds of MPO, Abdolmaleki et al. 2018):

    .. math::

        KL_μ = \tfrac12 E_Φ[Δμᵀ Σ_{old}^{-1} Δμ], \qquad
        KL_Σ = \tfrac12 \sum_i (λ_i - 1 - \log λ_i),

    with Δμ = (A_α - A_old) Φ and λ_i the eigenvalues of Σ_old^{-1} Σ_β. The mean moves to
    A_α = A_old + α (A - A_old), the largest α ≤ 1 with KL_μ ≤ ``mean_bound`` (closed form:
    KL_μ is quadratic in α); the covariance to Σ_β = (1 - β) Σ_old + β Σ, the largest β ≤ 1
    with KL_Σ ≤ ``covariance_bound`` (KL_Σ is convex and increasing in β). A small covariance
    bound lets the mean travel while Σ shrinks slowly, which a single bound — spent mostly
    on the covariance's shrinkage — does not.

    Parameters
    ----------
    old : LinearGaussian
        The sampling policy, mean matrix (P, F).
    mean_matrix : tensor (P, F)
    covariance_matrix : tensor (P, P)
        The weighted fit (:func:`weighted_fit`), positive definite.
    mean_bound : float or None
        Bound on KL_μ; ``None`` leaves the mean's step whole.
    covariance_bound : float
    context : tensor (N, F), optional
        Contexts over which KL_μ is averaged (F > 1).

    Returns
    -------
    mean_matrix : tensor (P, F)
    covariance_matrix : tensor (P, P)
    alpha, beta : float
        The mean's and the covariance's step.
    """
    if mean_bound is not None:
        check_positive(mean_bound, "mean_bound")
    check_positive(covariance_bound, "covariance_bound")
    split = _KLSplit(old, mean_matrix, covariance_matrix, context)
    alpha = 1.0
    if mean_bound is not None and split.mean_at_one > mean_bound:
        alpha = math.sqrt(mean_bound / split.mean_at_one)
    beta = _largest_step(split.covariance, covariance_bound, 60)  # 2⁻⁶⁰ in β
    return split.mean_matrix_at(alpha), split.covariance_matrix_at(beta), alpha, beta
