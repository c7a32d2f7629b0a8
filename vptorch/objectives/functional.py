r"""Episodic and contextual REPS in plain functions: duals, weights and the weighted M-step.

Notation (Peters et al. 2010; Kupcsik et al. 2013; Schroecker et al. 2016, Sec. 2). N episodes
with returns R_i, parameters θ_i and context features Φ_i (last entry 1); ε bounds the KL
divergence of the reweighted sample distribution d from the sampling one.

Episodic REPS dual and weights:

.. math::

    g(η) = η ε + η \log \frac1N \sum_i e^{R_i / η}, \qquad d_i ∝ e^{R_i / η}

g'(η) = ε - KL(d ‖ uniform), so the optimum is where the weights' KL equals ε; that 1-D root
is found by safeguarded Newton in log η, with log-sum-exp throughout.

Contextual REPS dual (with Φ̂ the mean feature):

.. math::

    g(η, v) = η ε + vᵀ Φ̂ + η \log \frac1N \sum_i e^{(R_i - vᵀΦ_i) / η},
    \qquad d_i ∝ e^{(R_i - vᵀΦ_i) / η}

Its gradient is (ε - KL(d ‖ u), Φ̂ - Σ_i d_i Φ_i) and its Hessian (1/η) Cov_d([a, Φ]) with
a_i = (R_i - vᵀΦ_i)/η, so the dual is convex and Newton's method with Levenberg–Marquardt
damping converges; at the optimum the weighted mean feature equals Φ̂ and KL = ε.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch

from .._checks import as_tensor, check_finite, check_positive
from ..distributions import LinearGaussian

__all__ = [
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


_CREPS_STALL = 1e-7  # gradient residual below which a stalled C-REPS solve is converged


def _lstsq(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Minimum-norm least squares, bitwise reproducible on the CPU.

    torch's default CPU driver (gelsy, QR with column pivoting) gives results that differ in
    the last bits from call to call on identical input (measured: 7e-16 on a 2 x 2 Gram
    matrix), which breaks "same seed, same numbers"; the SVD driver gelsd does not. CUDA
    has only gels.
    """
    driver = "gelsd" if A.device.type == "cpu" else None
    return torch.linalg.lstsq(A, B, driver=driver).solution


def _check_rewards(rewards) -> torch.Tensor:
    rewards = as_tensor(rewards, "rewards")
    if rewards.dim() == 2 and rewards.shape[-1] == 1:
        rewards = rewards.squeeze(-1)
    if rewards.dim() != 1:
        raise ValueError(f"rewards must have shape (N,), got {tuple(rewards.shape)}")
    if rewards.numel() == 0:
        raise ValueError("rewards must hold at least one episode, got an empty tensor")
    return check_finite(rewards, "rewards")


def _check_weights(weights, n: int) -> torch.Tensor:
    weights = as_tensor(weights, "weights")
    if weights.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got {tuple(weights.shape)}")
    total = weights.sum()
    # One sync for all three checks: a NaN or ±Inf entry makes the sum non-finite.
    smallest, total_value = torch.stack([weights.min(), total]).tolist()
    if not math.isfinite(total_value):
        raise ValueError("weights must be finite, got NaN or Inf entries")
    if smallest < 0 or not total_value > 0:
        raise ValueError("weights must be non-negative with a positive sum")
    return weights / total


def kl_to_uniform(weights: torch.Tensor) -> torch.Tensor:
    """KL(d ‖ uniform) = Σ d_i log(N d_i) of normalised weights (N,): the REPS bound."""
    n = weights.shape[-1]
    return torch.special.xlogy(weights, weights * n).sum(-1)  # 0 log 0 = 0


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """Kish's effective sample size 1 / Σ d_i² of normalised weights (N,)."""
    return 1.0 / (weights**2).sum(-1)


def reps_dual(eta, rewards, epsilon):
    """The episodic REPS dual g(η) (for checks and plots); ``eta`` scalar or batch."""
    rewards = _check_rewards(rewards)
    eta = as_tensor(eta, "eta", dtype=rewards.dtype).unsqueeze(-1)
    lse = torch.logsumexp(rewards / eta, -1) - math.log(rewards.numel())
    return eta.squeeze(-1) * (epsilon + lse)


def reps_weights(rewards, epsilon: float, *, tol: float = 1e-10, max_iter: int = 100):
    r"""Weights and temperature of episodic REPS.

    Parameters
    ----------
    rewards : tensor (N,)
        Returns of N episodes; any scale and offset.
    epsilon : float
        The KL bound ε > 0.

    Returns
    -------
    weights : tensor (N,)
        Normalised d_i ∝ exp(R_i / η); KL(d ‖ uniform) = ε to ``tol`` when the bound is active.
    eta : tensor ()
        The dual's minimiser η. Zero when the bound is inactive — ε ≥ log(N / #argmax), so
        the dual decreases towards η → 0 and the weights are uniform over the best episodes —
        which includes constant rewards (uniform weights).
    """
    rewards = _check_rewards(rewards)
    epsilon = check_positive(epsilon, "epsilon")
    n = rewards.numel()
    # The solve runs in float64 whatever the rewards' dtype (a float32 softmax would limit
    # the KL's accuracy), on their device: on the CPU through a NumPy view of the same
    # memory, since torch's per-call overhead is most of the cost on 150 numbers.
    on_cpu = rewards.device.type == "cpu"
    xp = np if on_cpu else torch
    r = rewards.detach().to(torch.float64)
    r = r.numpy() if on_cpu else r
    shifted = r - r.max()
    spread = float(-shifted.min())
    best = shifted == 0
    count = int(best.sum())
    if spread == 0.0 or epsilon >= math.log(n / count) - tol:
        weights = torch.as_tensor(best, device=rewards.device).to(rewards.dtype) / count
        return weights, rewards.new_zeros(())
    # In [-1, 0] with maximum 0: the solve is scale- and offset-free, and exp never overflows.
    values = shifted / spread
    log_n = math.log(n)

    def kl_and_slope(x: float):
        a = values * math.exp(-x)  # R / η with η = spread · e^x
        w = xp.exp(a)
        total = float(w.sum())  # >= 1: the best episode has a = 0
        w = w / total
        mean = float(w @ a)
        kl = mean - math.log(total) + log_n
        return kl, float(w @ (a - mean) ** 2), w  # dKL/dx = -Var_d(a)

    lo, hi = -math.inf, math.inf  # KL(lo) > ε > KL(hi); KL falls as x grows
    x = 0.0
    for _ in range(max_iter):
        kl, var, w = kl_and_slope(x)
        gap = kl - epsilon
        if abs(gap) <= tol:
            break
        if gap > 0:
            lo = x
        else:
            hi = x
        step = gap / max(var, 1e-300)  # Newton on KL(x) - ε
        step = max(min(step, 2.0), -2.0)
        x_new = x + step
        if not lo < x_new < hi:
            x_new = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else x + 2 * (
                1.0 if gap > 0 else -1.0)
        x = x_new
    else:
        kl, _, w = kl_and_slope(x)
        if abs(kl - epsilon) > tol:
            warnings.warn(
                f"reps_weights did not converge in max_iter={max_iter} Newton steps: "
                f"|KL(d || uniform) - epsilon| = {abs(kl - epsilon):.3g} > tol = {tol:g}",
                RuntimeWarning, stacklevel=2)
    eta = spread * math.exp(x)
    weights = torch.as_tensor(w, device=rewards.device).to(rewards.dtype)
    return weights, rewards.new_tensor(eta)


def creps_dual(eta, v, rewards, features, epsilon):
    """The contextual REPS dual g(η, v) (for checks): scalar ``eta``, ``v`` of shape (F,)."""
    rewards = _check_rewards(rewards)
    features = as_tensor(features, "features", dtype=rewards.dtype)
    v = as_tensor(v, "v", dtype=rewards.dtype)
    eta = float(eta)
    a = (rewards - features @ v) / eta
    lse = torch.logsumexp(a, 0) - math.log(rewards.numel())
    return eta * epsilon + v @ features.mean(0) + eta * lse


def creps_weights(rewards, features, epsilon: float, *, tol: float = 1e-9,
                  max_iter: int = 200):
    r"""Weights, temperature and context baseline of contextual REPS.

    Parameters
    ----------
    rewards : tensor (N,)
    features : tensor (N, F)
        Context features Φ_i; constant, collinear or superfluous columns are allowed.
    epsilon : float

    Returns
    -------
    weights : tensor (N,)
        d_i ∝ exp((R_i - vᵀΦ_i)/η); Σ d_i Φ_i = Φ̂ and KL(d ‖ u) = ε at the optimum.
    eta : tensor ()
    v : tensor (F,)
        The baseline's coefficients. Entries of constant features (the trailing 1) and of
        collinear ones are not identified by the dual — any value gives the same weights —
        and the minimum-norm choice is returned (0 for a constant feature).
    """
    rewards = _check_rewards(rewards)
    epsilon = check_positive(epsilon, "epsilon")
    features = check_finite(as_tensor(features, "features", dtype=rewards.dtype), "features")
    n = rewards.numel()
    if features.dim() != 2 or features.shape[0] != n:
        raise ValueError(f"features must have shape ({n}, F), got {tuple(features.shape)}")
    F = features.shape[1]
    # Work in float64 on the inputs' device, on centred, scaled features and rewards in
    # [-1, 0]: the Φ̂ term cancels against the shift inside the log-sum-exp, and the
    # remaining problem is scale-free (rewards are first divided by their largest magnitude,
    # so no intermediate overflows even for rewards near the float64 limit).
    magnitude = rewards.abs().max().to(torch.float64)
    unit = rewards.to(torch.float64) / magnitude.clamp_min(torch.finfo(torch.float64).tiny)
    unit_spread = float(unit.max() - unit.min())
    if unit_spread == 0.0:
        weights = rewards.new_full((n,), 1.0 / n)
        return weights, rewards.new_zeros(()), rewards.new_zeros(F)
    spread = unit_spread * float(magnitude)  # max R - min R, the dual's natural scale
    features64 = features.to(torch.float64)
    centred = features64 - features64.mean(0)
    col_scale = centred.std(0) if n > 1 else torch.ones_like(centred[0])
    active = col_scale > 1e-12 * col_scale.max().clamp_min(1e-300)
    X = centred[:, active] / col_scale[active]
    r = (unit - unit.max()) / unit_spread
    k = X.shape[1]
    log_n = math.log(n)

    def evaluate(params):
        eta, v = params[0], params[1:]
        a = (r - X @ v) / eta
        lse = torch.logsumexp(a, 0)
        value = eta * (epsilon + lse - log_n)
        w = torch.exp(a - lse)
        return value, a, w

    params = torch.zeros(k + 1, dtype=torch.float64, device=X.device)
    params[0] = 1.0
    value, a, w = evaluate(params)
    damping = 1e-6

    def gradient():
        kl = w @ a - torch.logsumexp(a, 0) + log_n
        return torch.cat([(epsilon - kl).reshape(1), -(w @ X)])

    converged = False
    for _ in range(max_iter):
        eta = params[0]
        a_mean = w @ a
        grad = gradient()
        residual = float(grad.abs().max())
        if residual <= tol:
            converged = True
            break
        Z = torch.cat([(a - a_mean).unsqueeze(1), X - w @ X], 1)  # centred [a, Φ]
        hessian = (Z.T * w) @ Z / eta
        scale = hessian.diagonal().clamp_min(1e-12)
        accepted = False
        for _ in range(30):
            system = hessian + damping * torch.diag(scale)
            step = -_lstsq(system, grad.unsqueeze(1)).squeeze(1)
            if params[0] + step[0] <= 0:  # keep η > 0: shrink at most tenfold per step
                step = step * (0.9 * float(params[0]) / float(-step[0]))
            trial = params + step
            trial_value, trial_a, trial_w = evaluate(trial)
            if trial_value <= value + 1e-15 * abs(float(value)):
                params, value, a, w = trial, trial_value, trial_a, trial_w
                damping = max(damping / 3.0, 1e-12)
                accepted = True
                break
            damping *= 4.0
        if not accepted:
            break
    if not converged:
        residual = float(gradient().abs().max())
        # Rounding leaves ~1e-9 in the gradient where no step can lower the dual further;
        # only a larger residual means the weights are off their bound.
        if residual > max(tol, _CREPS_STALL):
            reason = "no step lowered the dual" if not accepted else f"max_iter={max_iter}"
            warnings.warn(
                f"creps_weights did not converge ({reason}): the dual's gradient residual "
                f"(KL - epsilon and the feature match) is {residual:.3g} > tol = {tol:g}",
                RuntimeWarning, stacklevel=2)
    eta = float(params[0]) * spread
    v = torch.zeros(F, dtype=torch.float64, device=X.device)
    v[active] = params[1:] * spread / col_scale[active]
    # The weights of the scaled problem are the weights: softmax ignores the shift.
    return w.to(rewards.dtype), rewards.new_tensor(eta), v.to(rewards.dtype)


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
    theta = check_finite(as_tensor(theta, "theta"), "theta")
    if theta.dim() != 2:
        raise ValueError(f"theta must have shape (N, P), got {tuple(theta.shape)}")
    n = theta.shape[0]
    w = _check_weights(weights, n).to(theta)
    check_positive(ridge, "ridge", allow_zero=True)
    check_positive(min_variance, "min_variance", allow_zero=True)
    if not 0.0 <= float(shrinkage) <= 1.0:
        raise ValueError(f"shrinkage must be in [0, 1], got {shrinkage}")
    check_positive(prior_episodes, "prior_episodes", allow_zero=True)
    if context is None:
        mean = w @ theta
        mean_matrix = mean.unsqueeze(-1)
        residual = theta - mean
        leverage = (w**2).sum()
    else:
        context = check_finite(as_tensor(context, "context", dtype=theta.dtype), "context")
        if context.dim() != 2 or context.shape[0] != n:
            raise ValueError(f"context must have shape ({n}, F), got {tuple(context.shape)}")
        F = context.shape[1]
        if prior_episodes > 0:
            if prior_mean_matrix is None:
                raise ValueError("prior_episodes > 0 needs prior_mean_matrix (P, F)")
            prior_mean_matrix = check_finite(
                as_tensor(prior_mean_matrix, "prior_mean_matrix", dtype=theta.dtype),
                "prior_mean_matrix")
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
        solution = _lstsq(gram, cross)  # minimum norm if Φ is collinear
        mean_matrix = solution.T
        residual = theta - context @ solution
        if unbiased:  # E[Σ d_i r_i r_iᵀ] = (1 - tr(G⁻¹ Φᵀ D² Φ)) Σ for r = (I - H) ε
            leverage = torch.trace(_lstsq(gram, (context.T * w**2) @ context))
    covariance = (residual.T * w) @ residual
    if unbiased:
        covariance = covariance / (1.0 - leverage).clamp_min(1e-12)
    covariance = 0.5 * (covariance + covariance.T)
    if shrinkage > 0:
        covariance = (1 - shrinkage) * covariance + shrinkage * torch.diag(covariance.diagonal())
    if min_variance > 0:
        covariance = covariance + min_variance * torch.eye(
            covariance.shape[0], dtype=covariance.dtype, device=covariance.device)
    return mean_matrix, covariance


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
        mean_matrix = check_finite(as_tensor(mean_matrix, "mean_matrix", dtype=old_A.dtype),
                                   "mean_matrix")
        covariance_matrix = check_finite(
            as_tensor(covariance_matrix, "covariance_matrix", dtype=old_A.dtype),
            "covariance_matrix")
        if mean_matrix.shape != old_A.shape or covariance_matrix.shape != (P, P):
            raise ValueError(f"mean_matrix must have shape {tuple(old_A.shape)} and "
                             f"covariance_matrix ({P}, {P}), got {tuple(mean_matrix.shape)} and "
                             f"{tuple(covariance_matrix.shape)}")
        old_L = old._unbroadcasted_scale_tril
        if old_L.dim() > 2:
            old_L = old_L.reshape(-1, *old_L.shape[-2:])[0]
        self.old_A, self.old_S = old_A, old_L @ old_L.mT
        self.mean_matrix, self.covariance_matrix = mean_matrix, covariance_matrix
        step = mean_matrix - old_A
        shift = step if context is None else step @ context.T  # Δμ at α = 1, (P, N)
        whitened = torch.linalg.solve_triangular(old_L, shift, upper=False)
        self.mean_at_one = 0.5 * float(whitened.pow(2).sum(0).mean())
        half = torch.linalg.solve_triangular(old_L, covariance_matrix, upper=False)
        lam = torch.linalg.eigvalsh(torch.linalg.solve_triangular(old_L, half.mT, upper=False))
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
