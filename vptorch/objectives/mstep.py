r"""The weighted maximum-likelihood M-step of (contextual) REPS, in closed form.

Notation: N episodes with parameters θ_i (rows of Θ, N × P), normalised weights d_i
(D = diag(d)) and context features Φ_i (rows of Φ, N × F, last entry 1). The weighted fit is

.. math::

    A = Θᵀ D Φ (Φᵀ D Φ)^{-1}, \qquad Σ = \sum_i d_i (θ_i - A Φ_i)(θ_i - A Φ_i)ᵀ

(without context, A is the weighted mean), the minimiser of Σ_i d_i (-log N(θ_i; A Φ_i, Σ)).
"""

from __future__ import annotations

import math

import torch

from .._checks import as_finite_tensor, as_tensor, check_finite, check_positive, is_finite
from ._linalg import lstsq

__all__ = ["check_fit_options", "weighted_fit"]


def _check_weights(weights, n: int) -> torch.Tensor:
    weights = as_tensor(weights, "weights")
    if weights.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got {tuple(weights.shape)}")
    total = weights.sum()
    # A NaN or ±Inf entry makes the sum non-finite. One sync for all three checks on an
    # accelerator; on the CPU two reads are cheaper than stacking (3 µs against 4.5).
    if weights.is_cpu:
        smallest, total_value = weights.min().item(), total.item()
    else:
        smallest, total_value = torch.stack([weights.min(), total]).tolist()
    if not math.isfinite(total_value):
        raise ValueError("weights must be finite, got NaN or Inf entries")
    if smallest < 0 or not total_value > 0:
        raise ValueError("weights must be non-negative with a positive sum")
    # A solver's weights often sum to exactly 1 (6 in 10 of REPS's): x / 1 is x, bit for bit.
    return weights if total_value == 1.0 else weights / total



def _check_scalars(ridge, shrinkage, min_variance, prior_episodes, name="{}") -> None:
    """The scalar options of :func:`weighted_fit`; ``name`` formats each option's name."""
    if (ridge.__class__ is shrinkage.__class__ is min_variance.__class__
            is prior_episodes.__class__ is float
            and ridge == shrinkage == min_variance == prior_episodes == 0.0):
        return  # the defaults need no checks (1 µs of a 0.1 ms fit)
    check_positive(ridge, name.format("ridge"), allow_zero=True)
    check_positive(min_variance, name.format("min_variance"), allow_zero=True)
    try:
        inside = 0.0 <= float(shrinkage) <= 1.0
    except (TypeError, ValueError):
        inside = False
    if not inside:
        raise ValueError(f"{name.format('shrinkage')} must be a number in [0, 1], got "
                         f"{shrinkage!r}")
    check_positive(prior_episodes, name.format("prior_episodes"), allow_zero=True)


def check_fit_options(options: dict, name: str = "fit_options") -> dict:
    """Check the values of :func:`weighted_fit` keyword options where they are given.

    A search takes them long before its first fit: a bad value is named at once, not after
    the first iteration's episodes. ``prior_mean_matrix``'s shape is checked by the fit.
    """
    given = options.get
    _check_scalars(given("ridge", 0.0), given("shrinkage", 0.0), given("min_variance", 0.0),
                   given("prior_episodes", 0.0), name=f"{name}[{{!r}}]")
    return options


def weighted_fit(theta, weights, context=None, *, ridge: float = 0.0, shrinkage: float = 0.0,
                 min_variance: float = 0.0, unbiased: bool = False, prior_mean_matrix=None,
                 prior_episodes: float = 0.0):
    r"""Closed-form weighted maximum likelihood: the REPS M-step.

    Parameters
    ----------
    theta : tensor (N, P)
        Sampled parameters.
    weights : tensor (N,)
        Non-negative sample weights (normalised inside).
    context : tensor (N, F), optional
        Context features (last column 1). Without it the mean is the weighted average (F = 1).
    ridge : float
        λ ≥ 0 of the weighted ridge regression A = Θᵀ D Φ (Φᵀ D Φ + λ I')^{-1}, I' sparing the
        constant feature (locally weighted regression needs it when contexts are few).
    shrinkage : float in [0, 1]
        Shrinks the covariance towards its diagonal: (1 - s) Σ + s diag(Σ).
    min_variance : float
        Added to Σ's diagonal, so Σ stays positive definite with fewer effective samples
        than parameters.
    unbiased : bool
        Divide the residuals' weighted scatter by its expectation factor instead of 1:
        1 - tr(G⁻¹ Φᵀ D² Φ) with G = Φᵀ D Φ, which is 1 - Σ d_i² (the reliability-weights
        correction) without context; exact for ``ridge = prior_episodes = 0``. A regression
        on F features leaves residuals smaller than the noise by about F / ESS, so without it
        a contextual fit shrinks Σ faster than an episodic one.
    prior_mean_matrix : tensor (P, F), optional
        A Gaussian prior on the context columns of A (all but the constant one), centred on
        this matrix's (typically the sampling policy's: the slopes then change only as far
        as the episodes insist). The constant column stays free.
    prior_episodes : float
        The prior's weight, in episodes: the penalty
        (m / N) tr((B - B₀) C (B - B₀)ᵀ) on the context columns B, with C the episodes'
        context covariance, equals m pseudo-episodes (of weight 1/N each) spread like the
        contexts, on which B₀'s slopes fit exactly. 0 (default) is no prior; with F = 1 it
        has no effect.

    Returns
    -------
    mean_matrix : tensor (P, F)
    covariance_matrix : tensor (P, P)

    With ``ridge = shrinkage = min_variance = prior_episodes = 0`` and ``unbiased=False``
    this is exactly the minimiser of the weighted negative log-likelihood
    Σ d_i (-log N(θ_i; A Φ_i, Σ)); with ``prior_episodes > 0`` the mean is the MAP estimate
    under the slope prior, and Σ the weighted scatter of its residuals.
    """
    # Without context θ's finiteness is read off the result (below, one read for two checks);
    # with it θ is checked here, since LAPACK's least squares refuses a NaN right-hand side.
    theta = as_tensor(theta, "theta") if context is None else as_finite_tensor(theta, "theta")
    if theta.dim() != 2:
        raise ValueError(f"theta must have shape (N, P), got {tuple(theta.shape)}")
    n = theta.shape[0]
    if not n:
        raise ValueError(f"theta must hold at least one episode, got shape {tuple(theta.shape)}")
    w = _check_weights(weights, n)
    if w.dtype != theta.dtype or w.device != theta.device:
        w = w.to(theta)
    _check_scalars(ridge, shrinkage, min_variance, prior_episodes)
    if context is None:
        mean = w @ theta
        mean_matrix = mean.unsqueeze(-1)
        residual = theta - mean
        if unbiased:
            leverage = (w**2).sum()
    else:
        context = as_finite_tensor(context, "context", dtype=theta.dtype)
        if context.dim() != 2 or context.shape[0] != n or not context.shape[1]:
            raise ValueError(f"context must have shape ({n}, F) with F >= 1 (the constant 1 "
                             f"last), got {tuple(context.shape)}")
        F = context.shape[1]
        if prior_episodes > 0:
            if prior_mean_matrix is None:
                raise ValueError("prior_episodes > 0 needs prior_mean_matrix (P, F)")
            prior_mean_matrix = as_finite_tensor(prior_mean_matrix, "prior_mean_matrix",
                                                 dtype=theta.dtype)
            if tuple(prior_mean_matrix.shape) != (theta.shape[1], F):
                raise ValueError(f"prior_mean_matrix must have shape ({theta.shape[1]}, {F}), "
                                 f"got {tuple(prior_mean_matrix.shape)}")
        gram = (context.T * w) @ context  # Φᵀ D Φ
        cross = (context.T * w) @ theta  # Φᵀ D Θ, (F, P)
        if ridge > 0:
            penalty = torch.full((F,), float(ridge), dtype=theta.dtype, device=theta.device)
            penalty[-1] = 0.0
            gram = gram + torch.diag(penalty)
        if prior_episodes > 0 and F > 1:
            # MAP with the slope prior: its precision Λ = (m / N) C on the context rows of the
            # normal equations, and Λ B₀ᵀ on the right; the constant row is untouched.
            slopes = context[:, :-1] - context[:, :-1].mean(0)
            precision = (float(prior_episodes) / n) * (slopes.T @ slopes) / n
            gram = gram.clone()
            gram[:-1, :-1] += precision
            cross = cross.clone()
            cross[:-1] += precision @ prior_mean_matrix[:, :-1].T
        solution = lstsq(gram, cross)  # minimum norm if Φ is collinear
        mean_matrix = solution.T
        residual = theta - context @ solution
        if unbiased:  # E[Σ d_i r_i r_iᵀ] = (1 - tr(G⁻¹ Φᵀ D² Φ)) Σ for r = (I - H) ε
            leverage = torch.trace(lstsq(gram, (context.T * w**2) @ context))
    covariance = (residual.T * w) @ residual
    if unbiased:
        covariance = covariance / (1.0 - leverage).clamp_min(1e-12)
    covariance = torch.add(covariance, covariance.T).mul_(0.5)  # = 0.5 (C + Cᵀ), one temporary
    if shrinkage > 0:
        covariance = (1 - shrinkage) * covariance + shrinkage * torch.diag(covariance.diagonal())
    scatter = covariance  # for the error below: did min_variance overflow it?
    if min_variance > 0:
        covariance = covariance + min_variance * torch.eye(
            covariance.shape[0], dtype=covariance.dtype, device=covariance.device)
    # One read checks θ and the result: a NaN or ±Inf entry θ_ij makes Σ_jj non-finite (it
    # sums d_i r_ij² over every episode, d_i = 0 included: 0 · inf is NaN, and each step
    # above keeps a NaN), and so does finite θ whose squares overflow (1e200), which gave
    # inf and NaN without a word.
    # The read written out (is_finite's first step): the call cost 2 µs after a dual's loop.
    if not math.isfinite(covariance.sum().item()) and not is_finite(covariance):
        check_finite(theta, "theta")
        if scatter is not covariance and is_finite(scatter):
            raise ValueError(f"min_variance = {min_variance:g} overflows the covariance in "
                             f"{theta.dtype} (largest finite "
                             f"{torch.finfo(theta.dtype).max:.3g}): pass a smaller one")
        raise ValueError(f"the weighted fit's covariance overflows {theta.dtype} (|theta| up "
                         f"to {theta.abs().max().item():.3g}): rescale theta")
    return mean_matrix, covariance
