r"""Mixtures of DMP policies, and exact conditioning of them on via-points.

The paper's future work, part 2: a single Gaussian can hold only one of two good solutions
(around an obstacle on the left or on the right); a mixture keeps both, a via-point says which
one the teacher means, and :class:`~vptorch.methods.MixtureREPS` learns it. Notation:
components π_k = N(θ; A_k Φ, Σ_k) of one DMP and start state, weights w_k = softmax(logits)_k:

.. math::

    p(θ | Φ) = \sum_k w_k\, N(θ; A_k Φ, Σ_k)

Via-points y* = B Φ with rows H, offsets c and noise S (Eqs. 17, 24) condition it exactly:

.. math::

    p(θ | y*) = \sum_k w'_k\, N(θ; A_k^H Φ, Σ_k^H), \qquad
    \log w'_k = \log w_k + \log N(y*; H A_k Φ + c,\; H Σ_k Hᵀ + S) - \log Z

with (A_k^H, Σ_k^H) each component's posterior (Eqs. 18–21, 26–28). The weights are computed
in log space (log-sum-exp), so a via-point far from every component does not underflow them.
Conditioning on several via-points jointly equals conditioning on them one by one.

A via-point at an uncertain time t ~ p(t) (:mod:`vptorch.timing`) has, under component k, the
exact posterior Σ_g w_{g|k} N(θ; A_{k,g} Φ, Σ_{k,g}) over the time grid t_g, and the
evidence p(y* | k) = ∫ p(t) N(y*; H_t μ_k + c_t, H_t Σ_k H_tᵀ + S) dt, so the posterior is
again a mixture, of K · G components:

.. math::

    \log w'_{k,g} = \log w_k + \log p(y^* | k) + \log w_{g|k} - \log Z

which :meth:`MixturePolicy.condition` can merge (moment matching of consecutive times) to a
chosen count. A single :class:`~vptorch.DMPPolicy` is the case K = 1:
``MixturePolicy(torch.zeros(1), [policy]).condition([via])`` keeps the mixture over times
that ``policy.condition([via])`` moment-matches into one Gaussian.

A via-point on a solution that no component has (every component has narrowed on the other
side of an obstacle) can only re-weigh the components it is far from. A model of a teacher who
may mean a new solution is a fallback component π₀ (typically the search's prior) of small
weight λ, added before conditioning:

.. math::

    p'(θ) = (1 - λ) \sum_k w_k N(θ; A_k Φ, Σ_k) + λ\, π_0(θ), \qquad
    w'_0 ∝ λ\, N(y*; H A_0 Φ + c,\; H Σ_0 Hᵀ + S)

conditioned exactly like any mixture (``condition(..., fallback=π₀, fallback_weight=λ)``). The
wide prior's evidence is modest everywhere, a narrow component's is large near its mean and
vanishes away from it, so the fallback takes the weight only when the via-point is far from
every component, and then it is the prior conditioned on the via-point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch.distributions import Distribution, constraints

from ._checks import (
    as_finite_tensor,
    as_list,
    as_size,
    as_tensor,
    check_constant_feature,
    check_count,
    check_fraction,
    check_generator,
    check_state,
)
from .distributions import EmptyBatchValidation
from .policy import DMPPolicy
from .timing import DEFAULT_NODES, TimePosterior, check_nodes, uncertain_time_mixture
from .viapoints import (
    ViaPoint,
    idle_at_start,
    observation_model,
    split_by_timing,
    start_warnings_silenced,
    warn_idle_at_start,
)

__all__ = ["MixturePolicy"]


class MixturePolicy(EmptyBatchValidation, Distribution):
    """A mixture of :class:`~vptorch.DMPPolicy` components over θ.

    Parameters
    ----------
    logits : tensor of shape (K,)
        Unnormalised log weights of the components.
    components : sequence of K DMPPolicy
        Same DMP, start state, P and F; each of batch shape ().

    ``sample`` draws a component, then θ from it; there is no ``rsample`` (the choice of
    component is discrete). ``mean`` and ``covariance_matrix`` are the mixture's exact moments.

    ``expand(batch_shape)`` gives the same mixture for every member of a batch, as torch's
    ``expand`` does for unbatched parameters: ``sample``, ``log_prob``, the moments,
    ``trajectory_moments`` and ``condition`` follow the batch shape, while the per-component
    ``logits``, ``weights``, ``components`` and ``marginal_log_likelihoods`` stay shared (K,).

    Examples
    --------
    >>> left, right = prior.condition([via_left]), prior.condition([via_right])
    >>> both = MixturePolicy(torch.zeros(2), [left, right])
    >>> chosen = both.condition([ViaPoint(0.3, [-1.0, 0.5], 1e-3)])   # the left one, mostly
    """

    arg_constraints = {"logits": constraints.real_vector}
    support = constraints.real_vector
    has_rsample = False

    def __init__(self, logits, components: Sequence[DMPPolicy], validate_args=None) -> None:
        components = as_list(components, "components", "DMPPolicy")
        if not components or not all(isinstance(c, DMPPolicy) for c in components):
            raise TypeError("components must be a non-empty sequence of DMPPolicy")
        logits = as_finite_tensor(logits, "logits", dtype=components[0].mean_matrix.dtype)
        if logits.shape != (len(components),):
            raise ValueError(f"logits must have shape ({len(components)},) for "
                             f"{len(components)} components, got {tuple(logits.shape)}")
        first = components[0]
        for i, c in enumerate(components):
            if c.batch_shape != torch.Size():
                raise ValueError(f"components[{i}] has batch shape {tuple(c.batch_shape)}; "
                                 "each component must be a single policy (batch shape ())")
            if c.dmp is not first.dmp and (differing := first.dmp.differences(c.dmp)):
                raise ValueError(f"components[{i}] has another DMP than components[0] "
                                 f"({'; '.join(differing)})")
            if c.mean_matrix.shape != first.mean_matrix.shape:
                raise ValueError(f"components[{i}] has mean_matrix of shape "
                                 f"{tuple(c.mean_matrix.shape)}, not "
                                 f"{tuple(first.mean_matrix.shape)}")
            if not (torch.equal(c.y0, first.y0) and torch.equal(c.yd0, first.yd0)):
                raise ValueError(f"components[{i}] starts elsewhere: every component "
                                 "shares the start state")
            if not torch.equal(c.context, first.context):
                raise ValueError(f"components[{i}] is at another context")
        self.logits = logits - torch.logsumexp(logits, 0)
        self.components = components
        super().__init__(torch.Size(), first.event_shape, validate_args=validate_args)

    def state_dict(self) -> dict:
        """The logits and every component's :meth:`DMPPolicy.state_dict`
        (:meth:`from_state_dict`; ``torch.load``'s ``weights_only=True`` opens it)."""
        mixture = self._unexpanded()
        return {"kind": "MixturePolicy", "logits": mixture.logits.detach(),
                "components": [c.state_dict() for c in mixture.components],
                "batch_shape": list(self.batch_shape)}

    @classmethod
    def from_state_dict(cls, state: dict) -> MixturePolicy:
        """The mixture that wrote ``state`` with :meth:`state_dict`, to the last digit.

        Its components share one DMP, rebuilt from the first's hyper-parameters.
        """
        state = check_state(state, "MixturePolicy", ("logits", "components", "batch_shape"))
        components = as_list(state["components"], "state['components']", "DMPPolicy state")
        if not components:
            raise ValueError("state['components'] is empty: a mixture has components")
        first = DMPPolicy.from_state_dict(components[0])
        rest = [DMPPolicy.from_state_dict(c, dmp=first.dmp) for c in components[1:]]
        mixture = cls(state["logits"], [first, *rest])
        # The stored logits are normalised already; normalising again could move their
        # last digit (as a resumed PolicySearch keeps them).
        mixture.logits = as_tensor(state["logits"], "state['logits']",
                                   dtype=mixture.logits.dtype)
        batch = as_size(state["batch_shape"], "state['batch_shape']")
        return mixture.expand(batch) if batch else mixture

    @classmethod
    def around_samples(cls, prior: DMPPolicy, num_components: int, *,
                       generator: torch.Generator | None = None) -> MixturePolicy:
        """K equally weighted components centred at K samples of ``prior``, each with the
        prior's covariance: a mixture search's start (``train/multimodal.py``, the obstacle
        studio). ``prior`` is a single-context :class:`~vptorch.DMPPolicy`."""
        if not isinstance(prior, DMPPolicy) or prior.num_features != 1 or prior.batch_shape:
            raise TypeError("prior must be one single-context DMPPolicy (F = 1, batch shape ())")
        num_components = check_count(num_components, "num_components")
        means = prior.sample((num_components,), generator=generator)
        return cls(torch.zeros(num_components), [
            DMPPolicy(prior.dmp, m[:, None], scale_tril=prior.scale_tril, y0=prior.y0,
                      yd0=prior.yd0) for m in means])

    # ------------------------------------------------------------------ basics
    @property
    def weights(self) -> torch.Tensor:
        """w (K,), summing to one."""
        return self.logits.exp()

    @property
    def heaviest(self) -> int:
        """k of the heaviest component (the first of equal ones): the movement a mixture
        executes when one is chosen, what its search rewards and its teacher watches."""
        return int(self.logits.argmax())

    @property
    def num_components(self) -> int:
        """K, the number of components."""
        return len(self.components)

    @property
    def dmp(self):
        """The :class:`~vptorch.DMP` every component shares."""
        return self.components[0].dmp

    def _stacked(self):
        means = torch.stack([c.loc for c in self.components])  # (K, P)
        covariances = torch.stack([c.covariance_matrix for c in self.components])
        return means, covariances

    @property
    def mean(self) -> torch.Tensor:
        """Σ_k w_k μ_k, (…, P)."""
        means, _ = self._stacked()
        return self._batched(self.weights @ means, 1)

    @property
    def covariance_matrix(self) -> torch.Tensor:
        """Σ̄ = Σ_k w_k (Σ_k + (μ_k − μ̄)(μ_k − μ̄)ᵀ), the mixture's exact covariance."""
        means, covariances = self._stacked()
        w = self.weights
        spread = means - w @ means
        return self._batched(torch.einsum("k,kpq->pq", w, covariances) + torch.einsum(
            "k,kp,kq->pq", w, spread, spread), 2)

    @property
    def variance(self) -> torch.Tensor:
        """The diagonal of :attr:`covariance_matrix` (within plus between components), (…, P)."""
        return self.covariance_matrix.diagonal(dim1=-2, dim2=-1)

    def expand(self, batch_shape, _instance=None):
        """This mixture for every member of ``batch_shape`` (its parameters are shared)."""
        batch_shape = as_size(batch_shape, "batch_shape")
        new = self._get_checked_instance(MixturePolicy, _instance)
        new.logits, new.components = self.logits, self.components
        Distribution.__init__(new, batch_shape, self.event_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    def _unexpanded(self) -> MixturePolicy:
        """The mixture of batch shape (), whose parameters an expanded one shares."""
        return self if not self.batch_shape else self.expand(torch.Size())

    def _batched(self, value: torch.Tensor, event_dims: int) -> torch.Tensor:
        """``value`` of one mixture (its last ``event_dims`` dims) broadcast to the batch."""
        if not self.batch_shape:
            return value
        return value.expand(self.batch_shape + value.shape[value.dim() - event_dims:])

    def sample(self, sample_shape=torch.Size(), generator: torch.Generator | None = None):
        """θ of shape ``sample_shape + batch_shape + (P,)``: a component per draw, then θ
        from it (the members of an expanded mixture draw independently)."""
        shape = as_size(sample_shape, "sample_shape") + self.batch_shape
        n = shape.numel()
        with torch.no_grad():
            choice = torch.multinomial(self.weights, max(n, 1), replacement=True,
                                       generator=check_generator(generator))[:n]
            draws = torch.stack([c.sample((n,), generator=generator)
                                 for c in self.components])  # (K, n, P)
            theta = draws[choice, torch.arange(n, device=choice.device)]
        return theta.reshape(shape + self.event_shape)

    def log_prob(self, value) -> torch.Tensor:
        """log Σ_k w_k N(θ; μ_k, Σ_k), of shape ``value.shape[:-1]`` broadcast with the
        batch shape. ``value`` is validated as ``validate_args`` says (torch's convention)."""
        if self._validate_args:
            self._validate_sample(value)
        per = torch.stack([c.log_prob(value) for c in self.components], -1)
        out = torch.logsumexp(per + self.logits, -1)
        if self.batch_shape:  # checked whatever validate_args says: a wrong shape is no density
            try:
                shape = torch.broadcast_shapes(out.shape, self.batch_shape)
            except RuntimeError:
                raise ValueError(f"value of shape {tuple(value.shape)} does not broadcast with "
                                 f"batch_shape + event_shape = "
                                 f"{tuple(self.batch_shape + self.event_shape)}") from None
            out = out.expand(shape)
        return out

    def rsample(self, sample_shape=torch.Size()):
        raise NotImplementedError("MixturePolicy has no rsample: the choice of a component is "
                                  "discrete, so a draw is not a differentiable function of "
                                  "the parameters (use sample, or log_prob for a score)")

    def entropy(self):
        raise NotImplementedError("a Gaussian mixture's entropy has no closed form")

    @property
    def mode(self):
        raise NotImplementedError(
            "a Gaussian mixture's mode has no closed form (the heaviest component's mean is "
            "components[heaviest].mean)")

    # ------------------------------------------------------------------ trajectories
    def component_trajectory_moments(self, times, derivative: int = 0):
        """Per component: means (K, T, D) and covariances (K, T, D, D) of y(t)."""
        moments = [c.trajectory_moments(times, derivative) for c in self.components]
        return torch.stack([m for m, _ in moments]), torch.stack([s for _, s in moments])

    def trajectory_moments(self, times, derivative: int = 0):
        """The mixture's mean (…, T, D) and covariance (…, T, D, D) of y(t), exact."""
        means, covariances = self.component_trajectory_moments(times, derivative)
        w = self.weights
        mean = torch.einsum("k,ktd->td", w, means)
        spread = means - mean
        covariance = torch.einsum("k,ktde->tde", w, covariances) + torch.einsum(
            "k,ktd,kte->tde", w, spread, spread)
        return self._batched(mean, 2), self._batched(covariance, 3)

    # ------------------------------------------------------------------ conditioning
    def marginal_log_likelihoods(self, via_points: Sequence[ViaPoint]) -> torch.Tensor:
        """log N(y*; H μ_k + c, H Σ_k Hᵀ + S) of the via-points under each component, (K,)."""
        first = self.components[0]
        check_constant_feature(first.context)
        like = first.mean_matrix
        H, offset, targets, noise = observation_model(
            self.dmp, via_points, first.y0, first.yd0, num_features=first.num_features,
            dtype=like.dtype, device=like.device)
        y = targets @ first.context  # (R,)
        out = []
        for c in self.components:
            HL = H @ c.unbroadcasted_scale_tril
            chol = torch.linalg.cholesky(HL @ HL.mT + torch.diag(noise))
            r = y - (H @ c.loc + offset)
            white = torch.linalg.solve_triangular(chol, r.unsqueeze(-1), upper=False)
            out.append(-0.5 * white.pow(2).sum() - chol.diagonal().log().sum()
                       - 0.5 * len(r) * math.log(2 * math.pi))
        return torch.stack(out)

    def with_component(self, component: DMPPolicy, weight: float) -> MixturePolicy:
        """This mixture and one more component of mixing weight ``weight`` in (0, 1).

        The others keep their proportions, scaled by 1 − ``weight``; ``component`` is last.
        """
        weight = check_fraction(weight, "weight")
        logits = torch.cat([self.logits + math.log1p(-weight),
                            self.logits.new_tensor([math.log(weight)])])
        return MixturePolicy(logits, [*self.components, component]).expand(self.batch_shape)

    def condition(self, via_points: ViaPoint | Sequence[ViaPoint], *,
                  max_components: int | None = None,
                  nodes: int = DEFAULT_NODES, fallback: DMPPolicy | None = None,
                  fallback_weight: float = 0.01,
                  drop_fallback_below: float | None = None) -> MixturePolicy:
        """The exact posterior mixture given via-points (module docstring).

        Via-points at fixed times are conditioned on jointly. Each one at an uncertain time
        (``time_std`` or ``time_window``) then turns every component into the mixture over
        the via-point's time of :mod:`vptorch.timing` (``nodes`` quadrature nodes, weighted
        by the component's weight times the via-point's time-integrated marginal likelihood
        under it). ``max_components`` caps the count: each component keeps at most
        max(1, ``max_components`` // K) groups of consecutive times, each merged by moment
        matching, so the mixture's mean and covariance stay exact. Without a cap every node
        is kept (K · ``nodes`` components per uncertain via-point).

        ``fallback`` (a :class:`~vptorch.DMPPolicy`, typically the prior the components
        started from) models a teacher who may mean a solution no component has: it joins
        as one more component of weight ``fallback_weight`` before conditioning (module
        docstring), and is the last component of the result (several for an uncertain
        time). With ``drop_fallback_below`` = τ, a fallback whose posterior weight is below τ
        is dropped: the posterior without it is returned (the two differ by less than τ in
        total variation), so via-points that a component explains add no component.
        """
        via_points = ([via_points] if isinstance(via_points, ViaPoint)
                      else as_list(via_points, "via_points", "ViaPoint"))
        nodes = check_nodes(nodes)
        if max_components is not None:
            max_components = check_count(max_components, "max_components")
        if fallback is not None:
            if not isinstance(fallback, DMPPolicy):
                raise TypeError(f"fallback must be a DMPPolicy, got {type(fallback).__name__}")
            fallback_weight = check_fraction(fallback_weight, "fallback_weight")
        if drop_fallback_below is not None:
            if fallback is None:
                raise ValueError("drop_fallback_below goes with fallback=")
            drop_fallback_below = check_fraction(drop_fallback_below, "drop_fallback_below")
        if not via_points:
            return self
        idle = idle_at_start(via_points)
        if not idle:
            return self._condition(via_points, max_components, nodes, fallback, fallback_weight,
                                   drop_fallback_below)
        # Said once, at the caller's line: each component's conditioning (and the evidence's)
        # would say it again, from inside this module.
        warn_idle_at_start(idle, stacklevel=2)
        with start_warnings_silenced():
            return self._condition(via_points, max_components, nodes, fallback, fallback_weight,
                                   drop_fallback_below)

    def _condition(self, via_points: list[ViaPoint], max_components: int | None, nodes: int,
                   fallback: DMPPolicy | None, fallback_weight: float,
                   drop_fallback_below: float | None) -> MixturePolicy:
        """:meth:`condition` for checked options."""
        if self.batch_shape:  # one posterior, shared by the whole batch again
            return self._unexpanded()._condition(
                via_points, max_components, nodes, fallback, fallback_weight,
                drop_fallback_below).expand(self.batch_shape)
        if fallback is not None:
            widened = self.with_component(fallback, fallback_weight)._condition(
                via_points, max_components, nodes, None, fallback_weight, None)
            if drop_fallback_below is None:
                return widened
            # Both are conditioned: the one without the fallback is not the other minus its
            # last components, as max_components splits each component by the count K
            # (K + 1 with the fallback). The fallback's posterior components come last.
            posterior = self._condition(via_points, max_components, nodes, None,
                                        fallback_weight, None)
            added = widened.num_components - posterior.num_components
            kept = float(widened.weights[-added:].sum()) >= drop_fallback_below
            return widened if kept else posterior
        fixed, uncertain = split_by_timing(via_points)
        posterior = self
        if fixed:
            log_w = self.logits + self.marginal_log_likelihoods(fixed)
            posterior = MixturePolicy(_normalised(log_w, fixed)[0],
                                      [c.condition(fixed) for c in self.components])
        for via in uncertain:
            posterior = posterior._condition_at_uncertain_time(via, max_components, nodes)
        return posterior

    def via_point_time_posterior(self, via: ViaPoint, nodes: int = DEFAULT_NODES) -> TimePosterior:
        """When the mixture passes ``via`` (at an uncertain time): p(t | y*) on the nodes.

        Each component's posterior over the time (:meth:`DMPPolicy.via_point_time_posterior`)
        weighted by the component's posterior weight r_k ∝ w_k p(y* | k), in log space.
        """
        parts = [uncertain_time_mixture(c, via, nodes) for c in self._unexpanded().components]
        joint = self._unexpanded().logits + torch.stack([p.log_evidence for p in parts])
        log_r, log_evidence = _normalised(joint, via)  # a component it cannot reach: weight 0
        log_r = log_r[:, None]  # (K, 1)
        log_weights = torch.logsumexp(log_r + torch.stack([p.log_weights for p in parts]), 0)
        density = (log_r.exp() * torch.stack([p.density for p in parts])).sum(0)
        return TimePosterior(parts[0].times, log_weights, density, log_evidence)

    def _condition_at_uncertain_time(self, via: ViaPoint, max_components, nodes: int):
        # w'_{k,g} ∝ w_k p(y* | k) w_{g|k}: the component's evidence integrates over the
        # via-point's time; w_{g|k} are its nodes' posterior weights (vptorch.timing).
        per = nodes if max_components is None else max(1, max_components // self.num_components)
        parts: list[torch.Tensor] = []
        components = []
        for log_w, component in zip(self.logits, self.components, strict=True):
            times = uncertain_time_mixture(component, via, nodes)
            if not bool(torch.isfinite(times.log_evidence)):
                continue  # the via-point's likelihood is 0 under it: its posterior weight is 0
            log_nodes, means, covariances = times.merged(per, component.context)
            parts.append(log_w + times.log_evidence + log_nodes)
            for j, (m, s) in enumerate(zip(means, covariances, strict=True)):
                factor = times.scale_tril_of(s, component, via, m, count=per, index=j)
                components.append(component.with_parameters(m, factor))
        # No component left (the via-point reaches none): −inf, which _normalised names.
        logits = torch.cat(parts) if parts else self.logits.new_full((1,), -math.inf)
        return MixturePolicy(_normalised(logits, via)[0], components)

    def __repr__(self) -> str:
        w = [round(float(x), 4) for x in self.weights]
        shown = w if len(w) <= 8 else f"[{', '.join(map(str, w[:3]))}, …, " \
            f"{', '.join(map(str, w[-2:]))}]"
        batch = f", batch_shape={tuple(self.batch_shape)}" if self.batch_shape else ""
        return f"MixturePolicy(weights={shown}, components={self.num_components}, " \
            f"P={self.event_shape[0]}{batch})"


def _normalised(log_weights: torch.Tensor, via_points):
    """(``log_weights`` − logsumexp, logsumexp): the posterior's logits and log-evidence.

    Below about −1.8e308 a log-likelihood is −inf in float64 (a via-point some 1e154
    predictive standard deviations from a component): when that holds for every component,
    the weights are 0 / 0 and no component can be told apart, a ``ValueError`` naming
    ``via_points`` (a ViaPoint or a list of them).
    """
    total = torch.logsumexp(log_weights, 0)
    if not bool(torch.isfinite(total)):
        vias = [via_points] if isinstance(via_points, ViaPoint) else list(via_points)
        where = "; ".join(f"t = {v.time}, position {v.position.tolist()}" for v in vias)
        raise ValueError(f"the via-points ({where}) lie so far from every component that "
                         f"their likelihood is 0 in float64 under each: check their "
                         f"positions and variances")
    return log_weights - total, total
