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

A second correction prior models how a teacher corrects: by deforming the movement as the
via-points they gave before allow, not by asking for a trajectory the learnt exploration
finds unlikely. The policy's parameters are θ = μ + δ + ε, with ε ~ N(0, Σ) the policy's
exploration and δ ~ N(0, Σ_δ) the teacher's deformation, Σ_δ the covariance of the policy
the earlier via-points defined (the search's initial policy, which knows where the word or
the hole is and how smooth a DMP moves). The deformation's posterior mean is

.. math::

    δ̂ = Σ_δ Hᵀ C^{-1} r, \qquad C = H (Σ + Σ_δ) Hᵀ + S

and :func:`deform_for` moves the policy's mean by it, keeping Σ; conditioning on the
corrections as the paper does (Eqs. 18–21) follows. The result has the exact posterior mean
of θ under the model, μ + (Σ + Σ_δ) Hᵀ C⁻¹ r (since r − H δ̂ = (H Σ Hᵀ + S) C⁻¹ r), and the
paper's posterior covariance of the current policy: the learnt, narrow exploration is kept
instead of being widened where it has to be learnt again.

- Σ_δ = 0, or corrections on the mean (r = 0), give the paper's conditioning exactly.
- The trajectory at t moves by H_t Σ_δ Hᵀ C⁻¹ r before the conditioning: where the initial
  policy pinned it (at the earlier via-points) it stays.

Keeping Σ keeps the exploration narrow, so a correction after many iterations leaves little
exploration for the iterations that remain. The model's exact posterior keeps the teacher's
uncertainty about the deformation in the exploration instead (``exploration="posterior"``):
θ ~ N(μ, Σ + Σ_δ) a priori, hence

.. math::

    θ \mid y^* \sim N\big(μ + (Σ + Σ_δ) Hᵀ C^{-1} r,\;
                     (Σ + Σ_δ) - (Σ + Σ_δ) Hᵀ C^{-1} H (Σ + Σ_δ)\big)

with the same mean as above; :func:`deform_for` then returns N(μ, Σ + Σ_δ) and the
conditioning (Eqs. 18–21 on that prior) gives this posterior. Where the initial policy had
pinned the trajectory (Σ_δ small there) the exploration hardly grows; elsewhere it regains
what the initial policy allowed, less what the corrections pin.

Nonlinear via-points (the arm's Cartesian ones, y = f(θ)) enter both priors through their
linearisation at the mean, f(μ + δ) ≈ f(μ) + H δ with H = ∂f/∂θ (μ): λ and δ̂ are those of
the linearised model, and the conditioning that follows is the iterated one of
:func:`~vptorch.kinematics.condition_cartesian`.
"""

from __future__ import annotations

import math

import torch

from ._checks import check_finite, check_positive
from .viapoints import ViaPoint, observation_model

__all__ = ["EXPLORATIONS", "PRIORS", "PRIOR_LABELS", "check_exploration", "deform_for",
           "prior_options", "widen_for", "widening_factor"]

EXPLORATIONS = ("kept", "posterior")  # the deformation prior's covariance: Σ, or the posterior's
# The correction priors by name: the paper's conditioning of the current policy, and this
# module's three.
PRIORS = ("policy", "widened", "deformed", "deformed-posterior")
# How the studios' menus name them (the letters page and the arm's viser panel).
PRIOR_LABELS = {"policy": "condition it as it is (the paper's)",
                "widened": "widen it first where needed (ρ = 1)",
                "deformed": "deform its mean first",
                "deformed-posterior": "deform, and explore again"}


def prior_options(name: str, radius: float | None = None) -> dict:
    """The options of :class:`~vptorch.PolicySearch` (and of the teaching session) that give
    the correction prior ``name`` of :data:`PRIORS`; ``radius`` goes with ``"widened"``."""
    if name not in PRIORS:
        raise ValueError(f"the correction prior must be one of {list(PRIORS)}, got {name!r}")
    return {"correction_radius": radius if name == "widened" else None,
            "correction_deformation": name.startswith("deformed"),
            "correction_exploration": "posterior" if name == "deformed-posterior" else "kept"}


def check_exploration(exploration, name: str = "exploration", *,
                      requires: str | None = None) -> str:
    """``exploration`` if it is one of :data:`EXPLORATIONS`; ``requires``: the option that
    must be set for anything but ``"kept"`` (``None``: it is set)."""
    if not isinstance(exploration, str) or exploration not in EXPLORATIONS:
        raise ValueError(f"{name} must be 'kept' or 'posterior', got {exploration!r}")
    if exploration != "kept" and requires is not None:
        raise ValueError(f"{name} applies with {requires} only")
    return exploration


def widening_factor(residual: torch.Tensor, V: torch.Tensor, noise: torch.Tensor,
                    radius: float, iterations: int = 200) -> float:
    """λ of the module docstring: the least λ ≥ 0 with rᵀ((1+λ)V + S)⁻¹ r ≤ ρ² R (R rows).

    The left side falls monotonically in λ (V positive semi-definite), so the root is found
    by bisection on log(1 + λ) after bracketing.
    """

    def distance2(lam: float) -> float:
        return float(residual @ torch.linalg.solve((1 + lam) * V + torch.diag(noise),
                                                   residual))

    try:
        target = radius**2 * residual.shape[0]
    except OverflowError:  # ρ = 1e300: every distance is within it (no widening)
        target = math.inf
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


def _innovation(policy, via_points, what: str):
    """(H (R, P), r = y* − (H μ + c) (R,), S (R,)) of fixed-time via-points at the policy's
    context, for a policy of batch shape ().

    :class:`~vptorch.ViaPoint` rows are exact; another kind of via-point (the arm's
    :class:`~vptorch.kinematics.CartesianViaPoint`) gives its rows linearised at the mean
    through its class's ``innovation`` hook, after the linear ones.
    """
    if policy.batch_shape != torch.Size():
        raise NotImplementedError(f"{what} one policy at a time (batch shape ())")
    linear = [v for v in via_points if isinstance(v, ViaPoint)]
    others = [v for v in via_points if not isinstance(v, ViaPoint)]
    if any(v.has_uncertain_time for v in linear):
        raise NotImplementedError("the correction priors take via-points at fixed times")
    parts = []
    if linear:
        like = policy.mean_matrix
        H, offset, targets, noise = observation_model(
            policy.dmp, linear, policy.y0, policy.yd0, num_features=policy.num_features,
            dtype=like.dtype, device=like.device)
        parts.append((H, targets @ policy.context - (H @ policy.loc + offset), noise))
    if others:
        hook = getattr(type(others[0]), "innovation", None)
        if hook is None or any(type(v) is not type(others[0]) for v in others):
            raise TypeError("via_points must be ViaPoint or CartesianViaPoint items, got "
                            + ", ".join(sorted({type(v).__name__ for v in others})))
        parts.append(hook(policy, others))
    if not parts:  # no via-points: no rows (nothing to widen for, no deformation seen)
        like = policy.loc
        return like.new_zeros(0, like.shape[-1]), like.new_zeros(0), like.new_zeros(0)
    H, residual, noise = (torch.cat(column) for column in zip(*parts, strict=True))
    return H, residual, noise


def widen_for(policy, via_points, radius: float):
    """``policy`` widened (module docstring) so that ``via_points`` lie within ``radius``
    predictive standard deviations; the same policy if they already do.

    Parameters
    ----------
    policy : DMPPolicy
        Batch shape () (one context).
    via_points : sequence of ViaPoint or CartesianViaPoint
        Fixed-time via-points (fixed or contextual models, evaluated at the policy's context).
        Cartesian ones enter linearised at the policy's mean
        (:func:`~vptorch.kinematics.cartesian_innovation`).
    radius : float
        ρ > 0, in predictive standard deviations per observed row (d² ≤ ρ² R).
    """
    radius = check_positive(radius, "radius")
    H, residual, noise = _innovation(policy, via_points, "widen")
    L = policy.unbroadcasted_scale_tril
    HL = H @ L
    V = HL @ HL.mT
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


def deform_for(policy, via_points, deformation, *, exploration: str = "kept"):
    """The deformation prior (module docstring) to condition on ``via_points`` next.

    Parameters
    ----------
    policy, via_points
        As for :func:`widen_for`.
    deformation : DMPPolicy or tensor of shape (P, P)
        Σ_δ, or a policy whose covariance it is (the search's initial policy).
    exploration : {"kept", "posterior"}
        ``"kept"``: keep the learnt covariance Σ. ``"posterior"``: the model's exact
        posterior, whose covariance keeps the deformation's uncertainty.

    Returns
    -------
    DMPPolicy
        ``"kept"``: mean μ + δ̂ (in A's constant column), covariance Σ. ``"posterior"``:
        mean μ, covariance Σ + Σ_δ. Condition it on ``via_points`` next
        (``policy.condition(via_points, deform=..., deform_exploration=...)`` does both);
        the two give the same posterior mean.
    """
    check_exploration(exploration)
    like = policy.mean_matrix
    P = like.shape[-2]
    if isinstance(deformation, torch.Tensor):
        check_finite(deformation, "deformation")
        if deformation.shape != (P, P):
            raise ValueError(f"deformation must be a covariance of shape ({P}, {P}) or a "
                             f"policy, got shape {tuple(deformation.shape)}")
        sigma_d = deformation.to(like)
    elif hasattr(deformation, "covariance_matrix"):
        sigma_d = deformation.covariance_matrix
        if sigma_d.shape != (P, P):
            raise ValueError(f"deformation's policy has P = {sigma_d.shape[-1]}, this one "
                             f"{P}")
        sigma_d = sigma_d.to(like)
    else:
        raise TypeError("deformation must be a DMPPolicy or a (P, P) covariance tensor, got "
                        f"{type(deformation).__name__}")
    H, residual, noise = _innovation(policy, via_points, "deform")  # also checks the points
    if exploration == "posterior":  # the conditioning that follows does the rest
        widened = policy.covariance_matrix + sigma_d
        chol, info = torch.linalg.cholesky_ex(0.5 * (widened + widened.mT))
        if bool(info != 0):
            raise ValueError("deformation must be a positive semi-definite covariance: "
                             "Σ + Σ_δ is not positive definite")
        return policy.with_parameters(policy.mean_matrix, chol)  # θ ~ N(μ, Σ + Σ_δ)
    phi = policy.context
    if float(phi[-1]) == 0.0:
        raise ValueError("the policy's last context feature is 0: the shift has no constant "
                         "column to go into")
    H_d = H @ sigma_d  # H Σ_δ
    C = H @ policy.covariance_matrix @ H.mT + H_d @ H.mT + torch.diag(noise)
    chol, info = torch.linalg.cholesky_ex(0.5 * (C + C.mT))
    if bool(info != 0):
        raise ValueError("deformation must be a positive semi-definite covariance: "
                         "H (Σ + Σ_δ) Hᵀ + S is not positive definite")
    shift = H_d.mT @ torch.cholesky_solve(residual.unsqueeze(-1), chol).squeeze(-1)  # δ̂
    mean_matrix = like.clone()
    mean_matrix[:, -1] += shift / phi[-1]
    return policy.with_parameters(mean_matrix, policy.unbroadcasted_scale_tril)
