r"""A Gaussian policy over DMP parameters that knows its DMP and start state.

π(θ | Φ) = N(θ; A Φ, Σ) over θ of a :class:`~vptorch.DMP`, started at (y0, ẏ0). Because
y(t) = M_t θ + c_t is affine, the trajectory is Gaussian too, and via-points condition the
policy exactly (see :mod:`vptorch.viapoints`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch.distributions.utils import lazy_property

from ._checks import (
    as_finite_tensor,
    as_list,
    check_constant_feature,
    check_count,
    check_positive,
    check_shape,
    check_state,
    check_times,
)
from .corrections import check_exploration, deform_for, widen_for
from .distributions import LinearGaussian
from .dmp import DMP
from .timing import DEFAULT_NODES, require_evidence, uncertain_time_mixture
from .viapoints import (
    ViaPoint,
    condition_dmp,
    dofs_independent,
    idle_at_start,
    is_via_point,
    split_by_timing,
    start_warnings_silenced,
    warn_idle_at_start,
)

__all__ = ["DMPPolicy"]


class DMPPolicy(LinearGaussian):
    r"""N(θ; A Φ, Σ) over the parameters of ``dmp``, with its start state.

    Parameters
    ----------
    dmp : DMP
    mean_matrix : tensor (…, P, F)
    covariance_matrix : tensor (…, P, P), optional
    y0 : tensor (D,)
        Start position (keyword-only); ``yd0`` the start velocity (default rest).
    scale_tril : tensor (…, P, P), optional
    context : tensor (…, F), optional

    Examples
    --------
    >>> dmp = DMP(2, 10)
    >>> prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1e3, y0=torch.zeros(2))
    >>> posterior = prior.condition([ViaPoint(0.5, [1.0, 2.0], 1e-4)])
    >>> mean, cov = posterior.trajectory_moments(torch.tensor([0.5]))
    """

    def __init__(self, dmp, mean_matrix, covariance_matrix=None, *, y0, yd0=None,
                 scale_tril=None, context=None, validate_args=None) -> None:
        _check_dmp(dmp)
        super().__init__(mean_matrix, covariance_matrix, scale_tril=scale_tril, context=context,
                         validate_args=validate_args)
        if self.event_shape[0] != dmp.num_params:
            raise ValueError(
                f"mean_matrix must have P = {dmp.num_params} rows for {dmp!r}, "
                f"got {self.event_shape[0]}"
            )
        self.dmp = dmp
        like = self.mean_matrix
        self.y0 = as_finite_tensor(y0, "y0", dtype=like.dtype, device=like.device)
        check_shape(self.y0, "y0", [dmp.num_dofs])
        if yd0 is None:
            yd0 = torch.zeros_like(self.y0)
        self.yd0 = as_finite_tensor(yd0, "yd0", dtype=like.dtype, device=like.device)
        check_shape(self.yd0, "yd0", [dmp.num_dofs])

    @classmethod
    def from_prior(cls, dmp, *, goal_variance: float, weight_variance: float, y0, yd0=None,
                   goal_mean=None, num_features: int = 1, context=None, dtype=torch.float64,
                   device=None):
        """The zero-mean (or goal-centred) diagonal prior the paper conditions on via-points.

        Σ = diag(goal_variance for each g_j, weight_variance for each w_ji); the mean is 0 but
        for the goals, which are ``goal_mean`` (D,) if given. The mean matrix has F columns,
        all zero but the last (the constant feature); ``context`` (…, F) is needed if F > 1.
        """
        _check_dmp(dmp)
        check_positive(goal_variance, "goal_variance")
        check_positive(weight_variance, "weight_variance")
        K1 = dmp.num_basis + 1
        variances = torch.full((dmp.num_dofs, K1), float(weight_variance), dtype=dtype,
                               device=device)
        variances[:, 0] = float(goal_variance)
        mean = torch.zeros(dmp.num_dofs, K1, dtype=dtype, device=device)
        if goal_mean is not None:
            goal_mean = as_finite_tensor(goal_mean, "goal_mean", dtype=dtype, device=device)
            if goal_mean.shape != (dmp.num_dofs,):
                raise ValueError(f"goal_mean must have shape ({dmp.num_dofs},), got "
                                 f"{tuple(goal_mean.shape)}")
            mean[:, 0] = goal_mean
        check_count(num_features, "num_features")
        if num_features > 1 and context is None:
            raise ValueError(f"from_prior with num_features={num_features} needs context: "
                             f"features Φ of shape (..., {num_features}) at which the policy "
                             f"stands (the last one 1; with_context moves it)")
        mean_matrix = torch.zeros(dmp.num_params, num_features, dtype=dtype, device=device)
        mean_matrix[:, -1] = mean.reshape(-1)
        return cls(dmp, mean_matrix, scale_tril=torch.diag(variances.reshape(-1).sqrt()),
                   y0=y0, yd0=yd0, context=context)

    def _shared_state(self) -> dict:
        return {"dmp": self.dmp, "y0": self.y0, "yd0": self.yd0}

    def state_dict(self) -> dict:
        """A, L, Φ, the start state and the DMP's hyper-parameters (:meth:`from_state_dict`).

        Tensors, numbers and strings only: ``torch.save(policy.state_dict(), path)`` writes
        what ``torch.load(path)`` (``weights_only=True``, its default) opens, in any process;
        the rebuilt policy has the same mean, factor, samples and paths to the last digit.
        """
        return {**super().state_dict(), "dmp": self.dmp.state_dict(),
                "y0": self.y0.detach(), "yd0": self.yd0.detach()}

    @classmethod
    def from_state_dict(cls, state: dict, *, dmp=None) -> DMPPolicy:
        """The policy that wrote ``state`` with :meth:`state_dict`.

        ``dmp``: a DMP to share (its cached maps), e.g. among a mixture's components; it must
        have the stored hyper-parameters. By default a new one is built from them.
        """
        state = check_state(state, "DMPPolicy", ("mean_matrix", "scale_tril", "context",
                                                 "dmp", "y0", "yd0"))
        stored = DMP.from_state_dict(state["dmp"])
        if dmp is None:
            dmp = stored
        else:
            _check_dmp(dmp)
            if differing := stored.differences(dmp):
                raise ValueError(f"dmp must have the stored hyper-parameters (stored vs "
                                 f"given: {'; '.join(differing)})")
        return cls(dmp, state["mean_matrix"], scale_tril=state["scale_tril"],
                   context=state["context"], y0=state["y0"], yd0=state["yd0"])

    # ------------------------------------------------------------------ conditioning
    def condition(self, via_points: ViaPoint | Sequence[ViaPoint], *,
                  widen: float | None = None, deform=None,
                  deform_exploration: str = "kept") -> DMPPolicy:
        r"""The posterior policy given via-points, Eqs. (18)–(21) and (26)–(28).

        All via-points are conditioned on jointly, which equals conditioning on them one by
        one. :class:`~vptorch.kinematics.CartesianViaPoint` items (the tool at a point) are
        conditioned on after the others, by iterated linearisation
        (:func:`~vptorch.kinematics.condition_cartesian`, which also reports the
        iterations). Contextual via-point models B (d, F) must have the policy's F columns.
        Returns a new policy at the same context; ``self`` is unchanged. An empty list (a
        teacher with nothing to say) returns ``self``.

        ``widen=ρ`` is the correction prior of :mod:`vptorch.corrections`: first widen the
        policy, only in the directions that move the trajectory at the via-points, until
        they lie within ρ predictive standard deviations, then condition. For corrections
        of a policy that has already narrowed.

        ``deform=`` (a policy, typically the search's initial one, or its (P, P) covariance
        Σ_δ) is the other correction prior there: first move the mean by the deformation
        the teacher most likely meant, keeping the learnt covariance, then condition.
        ``deform_exploration="posterior"`` gives the same mean with the model's exact
        posterior covariance, which keeps the deformation's uncertainty as exploration.
        """
        via_points = ([via_points] if is_via_point(via_points)  # type: ignore[list-item]
                      else as_list(via_points, "via_points", "ViaPoint"))
        if not via_points:
            return self
        idle = idle_at_start(via_points)
        if not idle:
            return self._condition(via_points, widen, deform, deform_exploration)
        # Said once, at the caller's line and with the caller's indices: the steps below
        # (fixed times first, Cartesian ones last, a correction prior) would each say it.
        warn_idle_at_start(idle, stacklevel=2)
        with start_warnings_silenced():
            return self._condition(via_points, widen, deform, deform_exploration)

    def _condition(self, via_points: list, widen, deform, deform_exploration) -> DMPPolicy:
        """:meth:`condition` for a non-empty list."""
        exact = set(map(type, via_points)) == {ViaPoint}  # a C-level pass over the list
        check_constant_feature(self.context)
        others = [] if exact else [v for v in via_points if not isinstance(v, ViaPoint)]
        if others:
            # Nonlinear via-points (vptorch.kinematics.CartesianViaPoint) condition through
            # their class's hook, after the linear ones: exact for those, then iterated.
            kind = type(others[0])
            if not hasattr(kind, "condition_policy") or any(type(v) is not kind
                                                             for v in others):
                raise TypeError("via_points must be ViaPoint or CartesianViaPoint items, got "
                                + ", ".join(sorted({type(v).__name__ for v in others})))
            linear = [v for v in via_points if isinstance(v, ViaPoint)]
            prior = self._correction_prior(via_points, widen, deform, deform_exploration)
            return kind.condition_policy(prior.condition(linear), others)
        if widen is not None or deform is not None:
            return self._correction_prior(via_points, widen, deform,
                                          deform_exploration).condition(via_points)
        check_exploration(deform_exploration, "deform_exploration", requires="deform=")
        fixed, uncertain = split_by_timing(via_points)  # all ViaPoint by now
        if uncertain:
            # Fixed-time via-points jointly (exact), then each uncertain one in turn: its
            # exact posterior is a mixture over times, replaced by its moments (see
            # vptorch.timing). Several uncertain ones in one call are thus each moment-matched.
            posterior = self.condition(fixed) if fixed else self
            for via in uncertain:
                mixture = require_evidence(uncertain_time_mixture(posterior, via), via)
                mean_matrix, covariance = mixture.moments(posterior.context)
                scale_tril = mixture.scale_tril_of(covariance, posterior, via, mean_matrix)
                posterior = posterior._new(mean_matrix, scale_tril, posterior.context)
            return posterior
        mean_matrix, scale_tril, block_diagonal = condition_dmp(
            self.dmp, self.mean_matrix, self.unbroadcasted_scale_tril, via_points, self.y0,
            self.yd0, dofs_independent=self._dofs_independent,
        )
        posterior = self._new(mean_matrix, scale_tril, self.context)
        if block_diagonal:
            posterior._dofs_independent = True
        return posterior

    def _correction_prior(self, via_points, widen, deform, deform_exploration) -> DMPPolicy:
        """What ``via_points`` condition: ``self``, or it widened or deformed for them
        (:mod:`vptorch.corrections`; Cartesian via-points enter linearised at the mean)."""
        if widen is not None and deform is not None:
            raise ValueError("give one correction prior: widen= or deform=, not both")
        check_exploration(deform_exploration, "deform_exploration",
                          requires=None if deform is not None else "deform=")
        if widen is not None:  # named as the caller wrote it, not as widen_for's radius
            return widen_for(self, via_points, check_positive(widen, "widen"))
        if deform is not None:
            return deform_for(self, via_points, deform, exploration=deform_exploration)
        return self

    def via_point_time_posterior(self, via: ViaPoint, nodes: int = DEFAULT_NODES):
        """The exact posterior of ``via`` at an uncertain time, as a mixture over its time.

        Returns a :class:`~vptorch.timing.TimeMixture`: the grid ``times``, the posterior
        ``density`` of the via-point's time there (what a teacher's page can draw), and the
        components (``log_weights``, ``mean_matrices``, ``covariances``) that
        :meth:`condition` moment-matches.
        """
        return require_evidence(uncertain_time_mixture(self, via, nodes), via)

    @lazy_property
    def _dofs_independent(self) -> bool:
        """Whether Σ has no correlation between DoFs (block diagonal), as the paper's priors."""
        return dofs_independent(self.unbroadcasted_scale_tril, self.dmp.num_dofs,
                                self.dmp.num_basis + 1)

    # ------------------------------------------------------------------ trajectories
    def mean_trajectory(self, times, derivative: int = 0) -> torch.Tensor:
        """The trajectory of the mean parameters A Φ, shape (…, T, D)."""
        return self.dmp.trajectory(self.loc, times, self.y0, self.yd0, derivative)

    def trajectory_moments(self, times, derivative: int = 0):
        r"""Mean (…, T, D) and covariance (…, T, D, D) of y(t) (or a derivative) under π.

        Exact: mean M_t A Φ + c_t and covariance M_t Σ M_tᵀ.
        """
        times = check_times(times, dtype=self.loc.dtype, device=self.loc.device)
        block = self.dmp.basis_map(times, derivative).to(self.loc.dtype)  # (T, K + 1)
        L = self.unbroadcasted_scale_tril.unflatten(-2, (self.dmp.num_dofs, -1))
        factor = torch.einsum("tk,...dkp->...tdp", block, L)  # M_t L, (…, T, D, P)
        covariance = factor @ factor.mT
        covariance = covariance.expand(self.batch_shape + covariance.shape[-3:])
        return self.mean_trajectory(times, derivative), covariance

    def sample_trajectories(self, times, sample_shape=torch.Size(), *, derivative: int = 0,
                            generator: torch.Generator | None = None):
        """Trajectories of sampled θ: shape ``sample_shape + batch + (T, D)``."""
        theta = self.sample(sample_shape, generator=generator)
        return self.dmp.trajectory(theta, times, self.y0, self.yd0, derivative)


def _check_dmp(dmp) -> None:
    """A ``TypeError`` unless ``dmp`` is a :class:`~vptorch.DMP` (an int gave "'int' object
    has no attribute 'num_params'")."""
    if not isinstance(dmp, DMP):
        raise TypeError(f"dmp must be a vptorch.DMP, got {type(dmp).__name__}")
