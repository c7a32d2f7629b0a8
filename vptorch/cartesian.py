r"""Cartesian via-points: the tool passes a point (and optionally an orientation) at a time.

Notation as in :mod:`vptorch.kinematics` and :mod:`vptorch.viapoints`: the policy
N(θ; μ, L Lᵀ) over the parameters of joint-space DMPs, q(t) = M_t θ + c_t ∈ R⁷, the forward
kinematics p(q), R(q) of the tool and J(q) = ∂(p, ω)/∂q. A Cartesian via-point
(t*, p*, σ²[, R*, σ_ω²]) is the likelihood

.. math::

    p^* = p(M_{t^*} θ + c_{t^*}) + N(0, σ^2 I_3), \qquad
    0 = \log(R^* R(q)^T) + N(0, σ_ω^2 I_3)

(the orientation error as a rotation vector, the log map, as the IK uses). It is nonlinear
in θ, so the posterior is found as the iterated Kalman update: linearise at θ_k,
p(q) ≈ p(q_k) + J_p(q_k) (q − q_k), which is a linear observation
H_k θ = H_k θ_k + r(θ_k) with H_k = J(q_k) M_{t*} and residual r; condition the prior on it
exactly (:func:`~vptorch.viapoints.condition_gaussian`) to get the Gauss–Newton point
θ_GN on the posterior objective

.. math::

    f(θ) = ½ ‖L^{-1} (θ − μ)‖^2 + ½ Σ_i ‖r_i(θ)‖^2 / σ_i^2 .

Plain Gauss–Newton from the prior's mean overshoots for targets ~1 m away (the miss
oscillates), so three safeguards make it converge:

- a homotopy in the noise: step k conditions with σ_k² = max(σ², s₀ λ_k), s₀ the squared
  initial miss; λ starts at 1, shrinks tenfold after each full step and grows tenfold after
  a short one, so the mean first moves as a wide via-point would move it and is then
  tightened to σ² along a path of modes;
- a second-order correction (the residual left at the full step, removed with the same
  linearisation), against the Maratos effect of the curved kinematics;
- a backtracking line search on f (σ_k's) over the corrected step and α = 1, ½, …, 1/32:
  all candidates in one batched FK call.

Iteration stops when σ_k = σ, the residual changes by less than ``tolerance`` (1e-6 m,
or rad) in a step and the next step is below 1e-3 prior standard deviations. The returned
posterior is the exact conditioning on the linearisation at that point (one rank-3, or
rank-6 with orientation, update per via-point), so in the directions J does not see the
posterior keeps the prior. For one via-point 1.2 m from the prior's path at σ² = 1e-8 m²
that takes ~11 linearisations and ~40 ms. Several via-points that each pull far from the
prior's path can leave Gauss–Newton in a curved valley of f; if it has not converged
within ``max_iterations``, MINPACK's Levenberg–Marquardt (``scipy.optimize.least_squares``)
finds the mode and Gauss–Newton polishes it at σ² from the start (~0.2–0.6 s for two such
points; ~2 s out of reach, where it stops after 30 P evaluations). The homotopy there would
loosen σ first and leave the mode, as an earlier version did (a 5 cm correction of a narrow
learnt policy at σ = 1 mm stopped at f = 137, 1.6 cm from the point, against the mode's
f = 45 and 3.4 mm). Narrow learnt policies are where
this happens: there σ² is stiff against Σ and plain Gauss–Newton stalls. A target
missed by more than 3 σ is checked with the IK: out of reach, it warns. Orientation errors
are principal, log(R* Rᵀ) of angle ≤ π (:func:`~vptorch.rotations.rotation_log`); where the
position-only mode is within ``TIE`` of π from a pose, the tightening is run both ways round
(the second from the tool turned past π) and the mode of lower f kept.

All via-points are handled jointly: one FK and one Jacobian call per iteration for all of
them. Gradients flow to the targets (and the prior) through the iterations.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import torch

from ._checks import (
    as_finite_tensor,
    as_list,
    check_constant_feature,
    check_count,
    check_positive,
)
from .rotations import as_rotation, right_jacobian_inverse, rotation_log
from .viapoints import condition_gaussian, idle_at_start, warn_idle_at_start

__all__ = ["CartesianFit", "CartesianViaPoint", "cartesian_innovation", "condition_cartesian"]

STEPS = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125)  # the line search's candidates
# Converged also needs the next step to be this small in prior standard deviations: along
# the constraint the residual no longer changes while the mean may still slide (Gauss–Newton
# is linear there, since r/σ², the multiplier, is not small).
STEP_TOLERANCE = 1e-3  # at tolerance = 1e-6, and in proportion
# An orientation error within this of π (rad) could as well be closed the other way round
# (at most twice this longer): both continuations run, the better mode is kept.
TIE = 0.25


class CartesianViaPoint:
    r"""The tool should pass ``position`` (and optionally ``orientation``) at ``time``.

    Parameters
    ----------
    time : float
        t* in seconds, within the movement.
    position : array_like (3,)
        p* in the base frame, metres. May require grad.
    variance : float or array_like (3,)
        σ² in m², per axis if a vector.
    kinematics : ArmKinematics
        The arm's kinematics (its ``forward`` and ``jacobian``).
    orientation : array_like (3, 3) or (4,), optional
        R* as a rotation matrix, or a unit quaternion (w, x, y, z). Position only if omitted:
        the orientation stays as free as the prior leaves it.
    orientation_variance : float or array_like (3,), optional
        σ_ω² in rad² (default 1e-4, i.e. 0.01 rad) when ``orientation`` is given.
    link : str, optional
        A link other than the kinematics' tool frame (``kinematics.for_link(link)``).
    """

    def __init__(self, time, position, variance, kinematics, *, orientation=None,
                 orientation_variance=None, link: str | None = None) -> None:
        self.time = check_positive(time, "time", allow_zero=True)
        if link is not None:
            kinematics = kinematics.for_link(link)
        if not (callable(getattr(kinematics, "forward", None))
                and callable(getattr(kinematics, "jacobian", None))):
            raise TypeError("kinematics must be an ArmKinematics (with forward and jacobian), "
                            f"got {type(kinematics).__name__}")
        self.kinematics, self.link = kinematics, link
        dtype = kinematics.dtype
        position = as_finite_tensor(position, "position", dtype=dtype)
        if position.shape != (3,):
            raise ValueError(f"position must have shape (3,) (metres), got "
                             f"{tuple(position.shape)}")
        self.position = position
        self.variance = _variance(variance, "variance", dtype)
        self.orientation: torch.Tensor | None
        self.orientation_variance: torch.Tensor | None
        if orientation is None:
            if orientation_variance is not None:
                raise ValueError("orientation_variance needs an orientation")
            self.orientation = self.orientation_variance = None
        else:
            self.orientation = as_rotation(orientation, dtype)
            self.orientation_variance = _variance(
                1e-4 if orientation_variance is None else orientation_variance,
                "orientation_variance", dtype)

    @property
    def rows(self) -> int:
        """Observed rows: 3 (position) or 6 (position and orientation)."""
        return 3 if self.orientation is None else 6

    @property
    def noise(self) -> torch.Tensor:
        """σ² of each observed row, (rows,)."""
        if self.orientation_variance is None:  # no orientation given
            return self.variance
        return torch.cat([self.variance, self.orientation_variance])

    def __repr__(self) -> str:
        pose = "" if self.orientation is None else ", orientation=R*"
        return (f"CartesianViaPoint(time={self.time}, position={self.position.tolist()}, "
                f"variance={self.variance.tolist()}{pose})")

    @classmethod
    def condition_policy(cls, policy, via_points: Sequence[CartesianViaPoint]):
        """Hook of :meth:`DMPPolicy.condition`: the posterior (warns if it did not converge)."""
        return condition_cartesian(policy, via_points)[0]

    @classmethod
    def innovation(cls, policy, via_points: Sequence[CartesianViaPoint]):
        """Hook of :mod:`vptorch.corrections`: see :func:`cartesian_innovation`."""
        return cartesian_innovation(policy, via_points)


class CartesianFit(NamedTuple):
    """How the iterated conditioning went (all per via-point but the first two).

    ``iterations``: linearisations used; ``converged``: at σ, the residual changed by less
    than ``tolerance`` in the last step and the next step was small; ``position_error``
    (n,) m and ``orientation_error`` (n,) rad (NaN if not given) of the posterior mean;
    ``configuration`` (n, 7) and ``jacobian`` (n, 6, 7): the joint angles and Jacobian of
    the final linearisation.
    """

    iterations: int
    converged: bool
    position_error: torch.Tensor
    orientation_error: torch.Tensor
    configuration: torch.Tensor
    jacobian: torch.Tensor


def condition_cartesian(policy, via_points, *, max_iterations: int = 20,
                        tolerance: float = 1e-6, warn: bool = True, start=None):
    r"""The posterior of ``policy`` (a :class:`~vptorch.DMPPolicy`) given Cartesian via-points.

    Returns ``(posterior, fit)`` with a :class:`CartesianFit`. Linearised at the policy's
    mean at its context (a contextual policy is conditioned as a fixed
    :class:`~vptorch.ViaPoint` is: the target holds at every context, the linearisation is
    the current context's). Warns (``RuntimeWarning``, with the residual) when the
    iteration does not converge, or when the mean tool misses a target by more than 3 σ
    and the IK cannot reach it either: out of reach.

    ``max_iterations`` counts linearisations (one FK and one Jacobian call for all
    via-points, plus one FK call each for the correction and the line search).
    """
    via_points = _checked(policy, via_points, "condition_cartesian")
    check_count(max_iterations, "max_iterations")
    tolerance = check_positive(tolerance, "tolerance")
    model = _Model(policy, via_points)
    F = policy.mean_matrix.shape[-1]
    L = policy.unbroadcasted_scale_tril

    def conditioned(H, targets, noise):
        if targets is None:  # the gain K (P, R): the mean's change per unit of target
            zero = policy.mean_matrix.new_zeros(policy.mean_matrix.shape[-2], H.shape[0])
            eye = torch.eye(H.shape[0], dtype=H.dtype, device=H.device)
            return condition_gaussian(zero, L, H, torch.zeros_like(noise), eye, noise,
                                      validate=False)[0]
        targets = targets.unsqueeze(-1)
        if F > 1:  # a fixed target, as ViaPoint's B = (0 … 0 y*)
            targets = torch.nn.functional.pad(targets, (F - 1, 0))
        return condition_gaussian(policy.mean_matrix, L, H, torch.zeros_like(targets[:, 0]),
                                  targets, noise, validate=False)

    solve = _Solver(policy, model, conditioned, int(max_iterations), tolerance)
    if start is not None:
        start = as_finite_tensor(start, "start", dtype=policy.loc.dtype)
        if start.shape != policy.loc.shape:
            raise ValueError(f"start must be θ of shape {tuple(policy.loc.shape)}, got "
                             f"{tuple(start.shape)}")
    if start is None and any(v.orientation is not None for v in via_points):
        # A pose is reached through its position: the orientation is tightened from the
        # position-only mode (a continuation in σ_ω² from ∞), which keeps the arm in the
        # configuration that found the position. (For the insertion task's peg-down pose
        # the global mode is another branch, f lower by 0.5, with the wrist at its limit;
        # the position-only mode is ~π from the pose, so both ways round are followed.)
        positions = [CartesianViaPoint(v.time, v.position, v.variance, v.kinematics)
                     for v in via_points]
        first, first_fit = condition_cartesian(policy, positions, max_iterations=max_iterations,
                                               tolerance=tolerance, warn=False)
        starts, before = [first.loc, *model.other_way_round(first.loc)], first_fit.iterations
    else:
        starts, before = [policy.loc if start is None else start], 0
    # Where an orientation is about π away, both ways round are about as short: each is
    # followed, and the mode of lower f kept (converged ones first).
    results = [solve(theta) for theta in starts]
    result = min(results, key=lambda r: (not r.converged, r.objective))
    result = result._replace(iterations=sum(r.iterations for r in results) + before)
    if not result.converged:
        # Several far via-points can leave Gauss–Newton in a curved valley of f; MINPACK's
        # Levenberg–Marquardt (scipy) gets out, and Gauss–Newton polishes its mode (and
        # gives the linearisation to condition on).
        other = solve(model.least_squares(result.theta), homotopy=False)
        used = result.iterations + other.iterations
        result = min(result, other, key=lambda r: r.objective)._replace(iterations=used)
    reach = None
    if bool((result.errors[0] > 3 * model.sigma).any()):  # out of reach, or the prior wins
        reach = model.reach_errors(result.configuration)
    posterior = policy.with_parameters(result.mean_matrix, result.scale_tril)
    position_error, orientation_error = model.errors(posterior.loc.detach())
    fit = CartesianFit(result.iterations, result.converged, position_error, orientation_error,
                       result.configuration, result.jacobian)
    if warn:
        _warn(fit, via_points, max_iterations, reach)
    return posterior, fit


def cartesian_innovation(policy, via_points):
    r"""The via-points linearised at the policy's mean.

    This is what the correction priors of :mod:`vptorch.corrections` need of a nonlinear
    via-point: their widening and deformation are those of the linearisation at the mean
    (exact for :class:`~vptorch.ViaPoint`).

    Parameters
    ----------
    policy : DMPPolicy
        Batch shape (); a contextual one is linearised at its context's mean.
    via_points : CartesianViaPoint or sequence of them

    Returns
    -------
    H : tensor of shape (R, P)
        ∂f/∂θ at μ, so that r(μ + δ) ≈ r − H δ (the rows the iterated conditioning starts
        from); 3 rows per via-point, 6 with an orientation.
    r : tensor of shape (R,)
        y* − f(μ): per via-point the position miss p* − p(μ), then log(R* R(μ)ᵀ).
    S : tensor of shape (R,)
        The rows' noise σ².
    """
    model = _Model(policy, _checked(policy, via_points, "cartesian_innovation"))
    _, residual, J = model.linearise(policy.loc)
    return model.rows(J), residual, model.noise


def _checked(policy, via_points, what: str) -> list[CartesianViaPoint]:
    """``via_points`` as a list, checked against ``policy`` (unbatched, the arm's D, in time)."""
    via_points = ([via_points] if isinstance(via_points, CartesianViaPoint)
                  else as_list(via_points, "via_points", "CartesianViaPoint"))
    if not via_points or not all(isinstance(v, CartesianViaPoint) for v in via_points):
        raise TypeError("via_points must be a non-empty sequence of CartesianViaPoint")
    if policy.batch_shape != torch.Size():
        raise ValueError(f"{what} needs an unbatched policy (batch_shape ()), got "
                         f"{tuple(policy.batch_shape)}")
    check_constant_feature(policy.context)  # fixed targets go into A's constant column
    dmp = policy.dmp
    kinematics = via_points[0].kinematics
    if any(v.kinematics is not kinematics for v in via_points):
        raise ValueError("all Cartesian via-points of one call must share one kinematics")
    if kinematics.num_joints != dmp.num_dofs:
        raise ValueError(f"the kinematics has {kinematics.num_joints} joints, the policy's DMP "
                         f"D = {dmp.num_dofs}")
    limit = dmp.duration * (1 + 1e-12)
    for i, via in enumerate(via_points):
        if via.time > limit:
            raise ValueError(f"via_points[{i}].time = {via.time} is outside the movement "
                             f"[0, {dmp.duration}]")
    idle = idle_at_start(via_points)  # q(0) = y0: the tool starts where the start state puts it
    if idle:
        warn_idle_at_start(idle, stacklevel=3)  # at condition_cartesian's caller
    return via_points


class _Result(NamedTuple):
    theta: torch.Tensor  # the last accepted point
    mean_matrix: torch.Tensor  # its posterior's, centred at theta unless converged
    scale_tril: torch.Tensor
    iterations: int
    converged: bool
    objective: float
    errors: tuple
    configuration: torch.Tensor
    jacobian: torch.Tensor


class _Solver:
    """Damped, corrected Gauss–Newton with the noise homotopy, from a start θ₀."""

    def __init__(self, policy, model, conditioned, max_iterations: int, tolerance: float):
        self.policy, self.model, self.conditioned = policy, model, conditioned
        self.max_iterations, self.tolerance = max_iterations, tolerance

    def __call__(self, theta, *, homotopy: bool = True) -> _Result:
        """Iterate from θ; without the ``homotopy``, at the via-points' σ from the start
        (to polish a mode found otherwise: loosening σ first would leave it)."""
        model, policy, conditioned = self.model, self.policy, self.conditioned
        scale = None if homotopy else model.noise
        level, previous, converged = 1.0, None, False
        for iterations in range(1, self.max_iterations + 1):  # noqa: B007 (reported)
            q, residual, J = model.linearise(theta)
            if scale is None:
                scale = model.initial_scale(residual.detach())
            noise = torch.maximum(scale * level, model.noise)  # the homotopy's σ_k²
            final = bool((noise == model.noise).all())
            H = model.rows(J)
            # The Gauss–Newton point: the prior conditioned on H θ = H θ_k + r(θ_k).
            mean_matrix, scale_tril = conditioned(H, H @ theta + residual, noise)
            step = _at_context(mean_matrix, policy) - theta
            if final and previous is not None and \
                    float((residual - previous).detach().abs().max()) < self.tolerance and \
                    float(model.whitened(step).detach().norm()) < STEP_TOLERANCE * \
                    self.tolerance / 1e-6:
                converged = True
                break
            if iterations == self.max_iterations:
                break
            # Second-order corrections (against the Maratos effect of a curved FK): at each
            # trial point θ + α step, the residual left is removed by the same
            # linearisation, θ + α step + K r_left (K the gain, linear in the target).
            gain = conditioned(H, None, noise)
            trials = torch.tensor(STEPS).to(step)[:, None] * step
            with torch.no_grad():
                left, _ = model.residuals(model.configurations(theta + trials))
            candidates = torch.cat([trials + left @ gain.mT, trials])
            k = model.best(theta, candidates, noise)
            if k is not None:
                theta = theta + candidates[k]
            # A full step (or its correction) was good: tighten σ_k²; a short one or none:
            # loosen.
            alpha = 0.0 if k is None else STEPS[k % len(STEPS)]
            if alpha == 1.0:
                level = level / 10
            elif alpha < 0.25:
                level = min(level * 10, 1.0)
            previous = residual if final else None
        loc = _at_context(mean_matrix, policy)
        if not converged:
            # The last linearisation's Gauss–Newton point was never tried by a line search:
            # its posterior is centred at the last accepted point instead, and runs are
            # compared there (comparing at the one and returning the other kept the worse
            # run: out of reach, f 2.6 times the mode's).
            mean_matrix = mean_matrix + torch.nn.functional.pad(
                (theta - loc).unsqueeze(-1), (mean_matrix.shape[-1] - 1, 0))
            loc = theta
        with torch.no_grad():
            objective = float(model.objective(loc, model.noise))
            errors = model.errors(loc)
        return _Result(theta, mean_matrix, scale_tril, iterations, converged, objective,
                       errors, q.detach(), J.detach())


class _Model:
    """The via-points stacked: residuals r(θ) (…, R) (3 or 6 rows each), rows H, noise.

    Row order: for each via-point, position (p* − p) and then, if given, the orientation
    error log(R* Rᵀ).
    """

    def __init__(self, policy, via_points) -> None:
        dmp, like = policy.dmp, policy.loc
        self.kinematics = via_points[0].kinematics
        self.D, self.W = dmp.num_dofs, dmp.num_basis + 1
        times = torch.tensor([v.time for v in via_points], dtype=torch.float64)
        unique, where = torch.unique(times, return_inverse=True)
        affine = dmp.affine_rows(unique)[where].to(like)  # (n, W + 2): [m_t, e_t]
        self.m = affine[:, : self.W]
        starts = dmp.start_columns(policy.y0, policy.yd0, like)  # (D, 2)
        self.c = affine[:, self.W :] @ starts.mT  # (n, D): c_t
        self.position = torch.stack([v.position.to(like) for v in via_points])  # (n, 3)
        self.orientation = [None if v.orientation is None else v.orientation.to(like)
                            for v in via_points]
        self.noise = torch.cat([v.noise.to(like) for v in via_points])
        self.is_rotation = torch.tensor([flag for v in via_points
                                         for flag in [False] * 3 + [True] * (v.rows - 3)])
        self.mean = policy.loc
        self.scale_tril = policy.unbroadcasted_scale_tril
        self.via_points = list(via_points)

    def configurations(self, theta: torch.Tensor) -> torch.Tensor:
        """q(t*) (…, n, D) of θ (…, P)."""
        blocks = theta.unflatten(-1, (self.D, self.W))  # (…, D, W)
        return (blocks @ self.m.mT).mT + self.c

    def residuals(self, q: torch.Tensor):
        """r (…, R) at configurations q (…, n, D), and the orientation errors e (…, n, 3)."""
        p, R = self.kinematics.forward(q)
        parts, errors = [], []
        for i, target in enumerate(self.orientation):
            parts.append(self.position[i] - p[..., i, :])
            if target is None:
                errors.append(torch.zeros_like(p[..., i, :]))
            else:  # log(R* Rᵀ): the rotation that takes the tool's frame to the target's
                errors.append(rotation_log(target @ R[..., i, :, :].mT, validate=False))
                parts.append(errors[-1])
        return torch.cat(parts, -1), torch.stack(errors, -2)

    def linearise(self, theta):
        """q (n, D), r (R,) and J (n, 6, D) at θ; J's angular rows those of r."""
        q = self.configurations(theta)
        residual, errors = self.residuals(q)
        J = self.kinematics.jacobian(q)
        if any(o is not None for o in self.orientation):
            # R(q + dq) = exp([J_ω dq]) R(q), so e = log(R* Rᵀ) moves by −J_r⁻¹(e) J_ω dq
            # (J_r the right Jacobian of SO(3)): the exact derivative keeps Gauss–Newton
            # quadratic; J_ω alone (as the IK uses) converges only linearly.
            J = torch.cat([J[..., :3, :], right_jacobian_inverse(errors) @ J[..., 3:, :]], -2)
        return q, residual, J

    def rows(self, J: torch.Tensor) -> torch.Tensor:
        """H (R, P): J_i(q_i) M_{t_i} for every via-point (3 or 6 rows each)."""
        blocks = []
        for i, target in enumerate(self.orientation):
            Ji = J[i, :3] if target is None else J[i]  # (rows, D)
            blocks.append((Ji[:, :, None] * self.m[i]).flatten(-2))  # (rows, D W)
        return torch.cat(blocks)

    def initial_scale(self, residual: torch.Tensor) -> torch.Tensor:
        """s₀ (R,): the squared initial miss, of the positions and of the orientations."""
        scale = torch.empty_like(residual)
        for rows in (self.is_rotation, ~self.is_rotation):
            if bool(rows.any()):
                scale[rows] = residual[rows].square().sum() / max(1, int(rows.sum()) // 3)
        return torch.maximum(scale, self.noise)

    def objective(self, theta: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """f(θ) (…,) for candidates θ (…, P): the posterior's negative log density + const."""
        white = torch.linalg.solve_triangular(
            self.scale_tril, (theta - self.mean).unsqueeze(-1), upper=False).squeeze(-1)
        residual, _ = self.residuals(self.configurations(theta))
        return 0.5 * (white.square().sum(-1) + (residual.square() / noise).sum(-1))

    @property
    def sigma(self) -> torch.Tensor:
        """The largest position σ of each via-point (n,), metres."""
        return torch.stack([v.variance.max().sqrt() for v in self.via_points])

    def whitened(self, step: torch.Tensor) -> torch.Tensor:
        """L⁻¹ step: a step in units of the prior's standard deviations."""
        return torch.linalg.solve_triangular(self.scale_tril, step.unsqueeze(-1),
                                             upper=False).squeeze(-1)

    def reach_errors(self, seeds: torch.Tensor) -> torch.Tensor:
        """(n,) how near (metres) the IK, from ``seeds`` (n, D), gets the tool to each point
        (the nearest of its iterates, so never farther than the seeds' own tools)."""
        with torch.no_grad():
            errors = torch.zeros(len(self.via_points), dtype=torch.float64)
            for pose in (False, True):  # the IK takes all orientations or none
                index = [i for i, o in enumerate(self.orientation) if (o is not None) == pose]
                if index:
                    rotation = torch.stack([o for o in self.orientation if o is not None]) \
                        if pose else None
                    _, _, error = self.kinematics.inverse(self.position[index], rotation,
                                                          seeds[index], tolerance=1e-3)
                    errors[index] = error.to(errors)
        return errors

    def other_way_round(self, theta: torch.Tensor) -> list[torch.Tensor]:
        """[θ'] turning the tool the other way round, if an orientation error is near π.

        log(R* Rᵀ) = φ ê with φ > π − ``TIE``: the way round through −ê is at most 2 TIE
        longer. θ' turns the tool by −``TIE`` ê (prior-metric least change of θ that keeps
        every position and the other orientations), past π: from there the principal error
        points the other way. [] if no error is that close to π.
        """
        q = self.configurations(theta)
        _, errors = self.residuals(q)
        angle = errors.norm(dim=-1)
        tie = [i for i, o in enumerate(self.orientation)
               if o is not None and float(angle[i]) > math.pi - TIE]
        if not tie:
            return []
        H = self.rows(self.kinematics.jacobian(q))  # the tool's own rates: R' = exp([J_ω dq]) R
        change = torch.zeros(H.shape[0], dtype=H.dtype, device=H.device)
        row = 0
        for i, target in enumerate(self.orientation):
            if target is not None and i in tie:
                change[row + 3:row + 6] = -TIE * errors[i] / angle[i]
            row += 3 if target is None else 6
        # The least whitened change u with H L u = change (L u = the step); two via-points
        # at one time give dependent rows, which the pseudo-inverse takes.
        HL = H @ self.scale_tril
        u, info = torch.linalg.solve_ex(HL @ HL.mT, change)
        u = HL.mT @ u if int(info) == 0 else torch.linalg.pinv(HL) @ change
        return [theta + self.scale_tril @ u]

    def least_squares(self, theta: torch.Tensor) -> torch.Tensor:
        """The mode of f from θ by MINPACK's Levenberg–Marquardt, in whitened coordinates.

        At most 30 P evaluations: the hard reachable cases measured take 180–940, while for a
        point out of reach LM crawls along the stretched arm's valley to any limit (f lower
        by 2e-5 relative after 4,900 evaluations, 7 s, than after 1,000, 1.5 s).
        """
        from scipy.optimize import least_squares

        L, mean = self.scale_tril.detach(), self.mean.detach()
        inv_sigma = self.noise.detach().rsqrt()
        size = L.shape[-1]

        def point(u):
            return mean + L @ torch.as_tensor(u, dtype=L.dtype, device=L.device)

        def residuals(u):
            theta = point(u)
            if not bool(torch.isfinite(theta).all()):
                raise _Diverged
            with torch.no_grad():
                r, _ = self.residuals(self.configurations(theta))
            return torch.cat([torch.as_tensor(u, dtype=L.dtype), r * inv_sigma]).cpu().numpy()

        def jacobian(u):
            with torch.no_grad():
                _, _, J = self.linearise(point(u))
                rows = -(self.rows(J) @ L) * inv_sigma[:, None]
            eye = torch.eye(size, dtype=L.dtype, device=L.device)
            return torch.cat([eye, rows]).cpu().numpy()

        start = self.whitened(theta.detach() - mean).cpu().numpy()
        try:
            solution = least_squares(residuals, start, jac=jacobian, method="lm", xtol=1e-12,
                                     ftol=1e-12, gtol=1e-12, max_nfev=30 * size)
        except _Diverged:
            # Weights far apart (σ² of 1e-300 and 1e-6 m²) can send a step past float range:
            # the fallback has found nothing better than θ, which stays the best compromise.
            return theta
        return point(solution.x)

    def best(self, theta: torch.Tensor, steps: torch.Tensor, noise) -> int | None:
        """The first of ``steps`` (S, P) that lowers f below f(θ), or None (one FK call)."""
        with torch.no_grad():
            points = torch.cat([theta.detach()[None], theta.detach() + steps.detach()])
            values = self.objective(points, noise)
        better = torch.isfinite(values[1:]) & (values[1:] < values[0])
        return int(better.nonzero()[0]) if bool(better.any()) else None

    def errors(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Position (n,) and orientation (n,) errors of θ (NaN where none is given)."""
        residual, errors = self.residuals(self.configurations(theta))
        p = residual[~self.is_rotation].unflatten(0, (-1, 3)).norm(dim=-1)
        angle = errors.norm(dim=-1)
        given = torch.tensor([o is not None for o in self.orientation])
        return p, torch.where(given, angle, torch.full_like(angle, math.nan))


class _Diverged(Exception):
    """A Levenberg–Marquardt step left float range (raised through scipy, caught above)."""


def _at_context(mean_matrix: torch.Tensor, policy) -> torch.Tensor:
    """A Φ (P,) at the policy's context."""
    return (mean_matrix @ policy.context.unsqueeze(-1)).squeeze(-1)


def _warn(fit: CartesianFit, via_points, max_iterations: int, reach) -> None:
    """Warn of non-convergence, and of each point the IK brings the tool no nearer than
    1 mm to (``reach`` (n,) its distances in metres, if measured)."""
    if not fit.converged:
        worst = int(fit.position_error.argmax())
        warnings.warn(f"Cartesian via-points: not converged after {max_iterations} "
                      f"linearisations; the mean tool misses via_points[{worst}] by "
                      f"{float(fit.position_error[worst]):.3g} m", RuntimeWarning, stacklevel=3)
    if reach is None:
        return
    for i, distance in enumerate(reach.tolist()):
        if not distance < 1e-3:
            warnings.warn(f"Cartesian via-point {i} at {via_points[i].position.tolist()} is "
                          f"out of the arm's reach (the IK from the posterior's pose brings the "
                          f"tool no nearer than {distance:.3g} m to it); the mean tool misses "
                          f"it by {float(fit.position_error[i]):.3g} m", RuntimeWarning,
                          stacklevel=3)


def _variance(value, name: str, dtype) -> torch.Tensor:
    value = as_finite_tensor(value, name, dtype=dtype)
    if value.dim() == 0:
        value = value.expand(3)
    if value.shape != (3,):
        raise ValueError(f"{name} must be a scalar or of shape (3,), got {tuple(value.shape)}")
    if bool((value <= 0).any()):
        raise ValueError(f"{name} must be > 0, got {value.tolist()}")
    return value
