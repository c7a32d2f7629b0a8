r"""A correction prior: widen a converged policy just enough for a teacher's correction.

The paper's Sec. 4.2.2 and future work: via-points added after the policy has narrowed make it
worse, because the conditioned prior is the current, narrow policy, and reaching the
via-point needs trajectories that policy finds very unlikely. This module widens the policy
only where, and only as much as, the via-points need before they condition it.

Notation: the policy N(θ; μ, Σ) at its context, the corrections stacked as rows H (R, P),
offsets c and targets y* (R,), noise S = diag(σ_y). The predictive of the corrections is
N(m, V + S) with m = H μ + c and V = H Σ Hᵀ, and the corrections lie at the Mahalanobis
distance d, d² = rᵀ (V + S)⁻¹ r with r = y* − m. Were the policy right about them, d² would
be χ²-distributed with R degrees of freedom, of mean R. For a radius ρ:

.. math::

    Σ' = Σ + λ\, Σ Hᵀ V^{-1} H Σ, \qquad
    λ = \min \{ λ ≥ 0 : rᵀ ((1 + λ) V + S)^{-1} r ≤ ρ² R \}

- H Σ' Hᵀ = (1 + λ) V: the predictive covariance at the corrections grows by (1 + λ), so
  they end up exactly at d² = ρ² R, ρ predictive standard deviations per row (or nothing
  changes, λ = 0, if they already are within: a via-point on the mean changes nothing, and
  ρ = 1 widens only corrections less likely than the policy expects).
- The inflation is rank R, in the directions Σ Hᵀ of θ that move y(t*): any output u θ with
  Cov(uθ, Hθ) = u Σ Hᵀ = 0 keeps its variance, and the trajectory at a time t changes by
  λ C_t V⁻¹ C_tᵀ with C_t = Cov(y(t), y(t*)); where the policy does not correlate y(t) with
  y(t*) (away from t*), it is unchanged.
- The mean is unchanged; conditioning on the corrections follows (Eqs. 18–21).
"""

from __future__ import annotations

import torch

from ._checks import check_positive
from .viapoints import observation_model

__all__ = ["widen_for", "widening_factor"]


def widening_factor(residual: torch.Tensor, V: torch.Tensor, noise: torch.Tensor,
                    radius: float, iterations: int = 200) -> float:
    """λ of the module docstring: the least λ ≥ 0 with rᵀ((1+λ)V + S)⁻¹ r ≤ ρ² R (R rows).

    The left side falls monotonically in λ (V positive semi-definite), so the root is found
    by bisection on log(1 + λ) after bracketing.
    """

    def distance2(lam: float) -> float:
        return float(residual @ torch.linalg.solve((1 + lam) * V + torch.diag(noise),
                                                   residual))

    target = radius**2 * residual.shape[0]
    if distance2(0.0) <= target:
        return 0.0
    hi = 1.0
    while distance2(hi) > target:
        hi *= 4.0
        if hi > 1e300:
            raise ValueError("the corrections cannot be brought within the radius: they ask "
                             "for an output the policy's parameters do not move")
    lo = 0.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if distance2(mid) > target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    return hi


def widen_for(policy, via_points, radius: float):
    """``policy`` widened (module docstring) so that ``via_points`` lie within ``radius``
    predictive standard deviations; the same policy if they already do.

    Parameters
    ----------
    policy : DMPPolicy
        Batch shape () (one context).
    via_points : sequence of ViaPoint
        Fixed-time via-points (fixed or contextual models, evaluated at the policy's context).
    radius : float
        ρ > 0, in predictive standard deviations per observed row (d² ≤ ρ² R).
    """
    radius = check_positive(radius, "radius")
    if policy.batch_shape != torch.Size():
        raise NotImplementedError("widen one policy at a time (batch shape ())")
    if any(v.has_uncertain_time for v in via_points):
        raise NotImplementedError("the correction prior takes via-points at fixed times")
    like = policy.mean_matrix
    H, offset, targets, noise = observation_model(
        policy.dmp, via_points, policy.y0, policy.yd0, num_features=policy.num_features,
        dtype=like.dtype, device=like.device)
    phi = policy.context
    L = policy._unbroadcasted_scale_tril
    HL = H @ L
    V = HL @ HL.mT
    residual = targets @ phi - (H @ policy.loc + offset)
    lam = widening_factor(residual, V, noise, radius)
    if lam == 0.0:
        return policy
    # Square-root form, so that a huge λ on a nearly singular Σ stays positive definite:
    # Σ Hᵀ V⁺ H Σ = L Q Qᵀ Lᵀ with Q an orthonormal basis of the row space of H L, hence
    # Σ' = L (I + λ Q Qᵀ) Lᵀ = L' L'ᵀ with L' = L (I + (√(1+λ) − 1) Q Qᵀ), made lower
    # triangular by one QR (dependent rows, e.g. two corrections at one time, drop out).
    U, singular, _ = torch.linalg.svd(HL.mT, full_matrices=False)
    Q = U[:, singular > singular.max() * torch.finfo(singular.dtype).eps * max(HL.shape)]
    factor = L + (torch.sqrt(torch.tensor(1.0 + lam, dtype=L.dtype)) - 1) * (L @ Q) @ Q.mT
    R = torch.linalg.qr(factor.mT, mode="r").R  # factor = Rᵀ Qᵀ: Σ' = Rᵀ R
    scale_tril = R.mT * R.diagonal().sign()  # a positive diagonal
    return type(policy)(policy.dmp, policy.mean_matrix, scale_tril=scale_tril.contiguous(),
                        y0=policy.y0, yd0=policy.yd0,
                        context=policy.context if policy.num_features > 1 else None)
