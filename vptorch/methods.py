r"""How a policy-search method updates its Gaussian search distribution (pluggable).

:class:`~vptorch.PolicySearch` samples θ_i ~ π(· | Φ_i), evaluates R_i, lets the teacher
correct and checkpoints; a method says how π moves:
``method.update(policy, theta, rewards, context=None) -> policy``, with the statistics of the
update in ``method.info`` (logged) and its own state in ``state_dict`` /
``load_state_dict``. Every method starts from the policy it is given, so via-points work with
all of them: the initial distribution is the conditioned prior, and a teacher's correction
conditions the current search distribution before the next update.

- :class:`REPS` and :class:`CREPS`: the paper's (contextual) REPS, exactly today's update:
  weights d_i ∝ exp(R_i / η) (C-REPS: exp(A_i / η) with a context value baseline) and the
  weighted maximum-likelihood fit, optionally KL-bounded (``kl_bound``,
  ``covariance_kl_bound``).
- :class:`CMAES`: pycma's CMA-ES (the ``cma`` package), run in the whitened frame of the
  policy it starts from, θ = μ₀ + L₀ u: pycma sees u ~ N(m, σ² C) from u = 0, σ = 1, C = I,
  and the policy it returns is N(μ₀ + L₀ m, σ² L₀ C L₀ᵀ). When the loop hands it another
  policy than the one it returned (a teacher's correction conditioned it), it restarts pycma
  in that policy's frame: the conditioned mean and covariance, into which the old σ² C are
  folded, are kept; the evolution paths p_σ, p_c and pycma's internal counters restart at 0,
  because they live in the old frame (the same as pycma's own restart from a given mean and
  covariance).
- :class:`PIBB`: PI^BB (Stulp & Sigaud 2012): costs J_i = −R_i exponentiated and normalised
  with eliteness h, s_i = exp(−h (J_i − min J) / (max J − min J)), weights s_i / Σ s; the
  mean is their weighted average and the covariance Σ_w = Σ_i w_i (θ_i − μ_old)(θ_i − μ_old)ᵀ,
  blended with the old one, Σ ← (1 − λ) Σ_old + λ Σ_w (λ = 0.5 as dmpbbo's updater), with a
  floor on the variances.
- :class:`MixtureREPS`: reward-weighted EM for a :class:`~vptorch.MixturePolicy`
  (:mod:`vptorch.objectives.mixture_em`): every component refitted by REPS's M-step on its
  share of the episodes, each within the KL bounds of its old self. It draws the episodes
  itself (:meth:`MixtureREPS.sample`), as per-component REPS needs to know which component
  drew which.
"""

from __future__ import annotations

import inspect
import math
import pickle
from typing import Any

import torch

from ._checks import (
    as_finite_tensor,
    as_options,
    as_tensor,
    check_count,
    check_finite,
    check_positive,
)
from ._fingerprint import json_options, name_of
from .mixture import MixturePolicy
from .objectives import functional as fn

#: The keyword options of :func:`~vptorch.objectives.weighted_fit`: what ``fit_options`` hold.
FIT_OPTIONS = tuple(name for name, p in inspect.signature(fn.weighted_fit).parameters.items()
                    if p.kind is p.KEYWORD_ONLY)

__all__ = ["CMAES", "CREPS", "PIBB", "REPS", "MixtureREPS", "SearchMethod"]


class SearchMethod:
    """The interface :class:`~vptorch.PolicySearch` calls. Subclasses set ``name``."""

    name = "method"
    contextual = False  # whether it learns a context-dependent mean (C-REPS)
    mixture = False  # whether it updates a MixturePolicy (and draws its episodes: sample)

    def __init__(self) -> None:
        self.info: dict = {}

    def update(self, policy, theta, rewards, context=None):
        """The new policy from episodes θ (N, P) with rewards (N,) (and contexts (N, F))."""
        raise NotImplementedError

    def options(self) -> dict:
        """JSON-serialisable settings: they join a checkpoint's fingerprint."""
        return {}

    def state_dict(self) -> dict:
        """The method's own state between updates (tensors), for a checkpoint; none here."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        del state


class REPS(SearchMethod):
    """Episodic REPS (the paper's): ``epsilon`` the KL bound of the weights.

    ``kl_bound`` / ``covariance_kl_bound`` bound the M-step (see
    :func:`~vptorch.objectives.kl_bounded_update`, :func:`~vptorch.objectives.decoupled_kl_update`);
    ``fit_options`` go to :func:`~vptorch.objectives.weighted_fit`.
    """

    name = "reps"

    def __init__(self, epsilon: float = 1.0, *, kl_bound: float | None = None,
                 covariance_kl_bound: float | None = None,
                 fit_options: dict | None = None) -> None:
        super().__init__()
        self.epsilon = check_positive(epsilon, "epsilon")
        self.kl_bound = None if kl_bound is None else check_positive(kl_bound, "kl_bound")
        self.covariance_kl_bound = None if covariance_kl_bound is None else check_positive(
            covariance_kl_bound, "covariance_kl_bound")
        self.fit_options = fn.check_fit_options(as_options(fit_options, "fit_options",
                                                           FIT_OPTIONS))

    def options(self) -> dict:
        options: dict = {"epsilon": self.epsilon, "kl_bound": self.kl_bound,
                         "covariance_kl_bound": self.covariance_kl_bound}
        if self.fit_options:  # only when given: fingerprints without them stay as they were
            options["fit_options"] = json_options(self.fit_options)
        return options

    def weights(self, rewards, context):
        """The E-step: weights (N,) of the episodes and the temperature η."""
        weights, eta = fn.reps_weights(rewards, self.epsilon)
        return weights, eta

    def update(self, policy, theta, rewards, context=None):
        theta, rewards = _checked_episodes(type(self).__name__, policy, theta, rewards)
        weights, eta = self.weights(rewards, context)
        options = self.fit_options
        if options.get("prior_episodes") and options.get("prior_mean_matrix") is None:
            options = options | {"prior_mean_matrix": policy.mean_matrix}
        new, alpha, beta = self.fit(policy, theta, weights, context, options)
        self.info = {"eta": float(eta), **_weight_measures(weights), "alpha": alpha,
                     "alpha_covariance": beta}
        return new

    def fit(self, policy, theta, weights, context=None, fit_options=None):
        """The M-step: the weighted fit, within the KL bounds of ``policy``.

        Returns the new policy and the step fractions (α of the mean, β of the covariance;
        1 when unbounded). ``fit_options`` default to the method's.
        """
        options = self.fit_options if fit_options is None else fit_options
        mean_matrix, covariance = fn.weighted_fit(theta, weights, context, **options)
        alpha = beta = 1.0
        if self.covariance_kl_bound is not None:
            mean_matrix, covariance, alpha, beta = fn.decoupled_kl_update(
                policy, mean_matrix, covariance, self.kl_bound, self.covariance_kl_bound,
                context=context)
        elif self.kl_bound is not None:
            mean_matrix, covariance, alpha = fn.kl_bounded_update(
                policy, mean_matrix, covariance, self.kl_bound, context=context)
            beta = alpha
        return _refit(policy, mean_matrix, covariance, weights), alpha, beta


class CREPS(REPS):
    """Contextual REPS: weights from the advantage over a value baseline vᵀψ(Φ).

    ``baseline_features(Φ) -> ψ`` (default ψ = Φ).
    """

    name = "creps"
    contextual = True

    def __init__(self, epsilon: float = 1.0, *, baseline_features=None, **kwargs) -> None:
        super().__init__(epsilon, **kwargs)
        if baseline_features is not None and not callable(baseline_features):
            # It failed at the first update ("'int' object is not callable").
            raise TypeError(f"baseline_features must be a callable Φ (N, F) -> ψ (N, F'), "
                            f"or None for ψ = Φ; got {type(baseline_features).__name__}")
        self.baseline_features = baseline_features

    def options(self) -> dict:
        options = super().options()
        if self.baseline_features is not None:  # a callable: its name (only when given)
            options["baseline_features"] = name_of(self.baseline_features)
        return options

    def weights(self, rewards, context):
        """The E-step: weights (N,) from the contextual dual on the baseline features."""
        if context is None:
            raise ValueError("CREPS needs contexts: give PolicySearch(contexts=...), or use REPS")
        features = context if self.baseline_features is None else self.baseline_features(
            context)
        weights, eta, _ = fn.creps_weights(rewards, features, self.epsilon)
        return weights, eta


class PIBB(SearchMethod):
    """PI^BB: reward-weighted averaging with exponentiated, normalised costs.

    Parameters
    ----------
    eliteness : float
        h: larger means greedier weights (dmpbbo's default 10).
    learning_rate : float
        λ ∈ [0, 1]: the share of the new covariance (dmpbbo blends 50/50). λ = 0 holds the
        exploration: only the mean is updated (PI^BB without covariance adaptation, Stulp &
        Sigaud 2012).
    min_variance : float
        Floor on the covariance's diagonal.
    """

    name = "pibb"

    def __init__(self, eliteness: float = 10.0, *, learning_rate: float = 0.5,
                 min_variance: float = 1e-10) -> None:
        super().__init__()
        self.eliteness = check_positive(eliteness, "eliteness")
        self.learning_rate = check_positive(learning_rate, "learning_rate", allow_zero=True)
        if self.learning_rate > 1:
            raise ValueError(f"learning_rate must be in [0, 1], got {learning_rate}")
        self.min_variance = check_positive(min_variance, "min_variance", allow_zero=True)

    def options(self) -> dict:
        return {"eliteness": self.eliteness, "learning_rate": self.learning_rate,
                "min_variance": self.min_variance}

    def update(self, policy, theta, rewards, context=None):
        if context is not None:
            raise ValueError("PIBB is not contextual: use CREPS for contexts")
        theta, rewards = _checked_episodes("PIBB", policy, theta, rewards)
        costs = -rewards
        spread = float(costs.max() - costs.min())
        if not math.isfinite(spread):  # finite costs whose span overflows (1e308 and -1e308):
            costs = costs / costs.abs().max()  # the normalised costs below are scale-free
            spread = float(costs.max() - costs.min())
        scaled = (costs - costs.min()) / spread if spread > 0 else torch.zeros_like(costs)
        weights = torch.softmax(-self.eliteness * scaled, 0)  # s_i / Σ s, Stulp & Sigaud
        old_mean = policy.loc
        mean = weights @ theta
        centred = theta - old_mean  # the covariance around the *old* mean (PI^BB)
        sample_cov = (centred * weights[:, None]).mT @ centred
        if self.learning_rate:
            covariance = (1 - self.learning_rate) * policy.covariance_matrix + \
                self.learning_rate * sample_cov
        else:  # held: Σ itself (0 · S would still add a NaN of an overflowing scatter)
            covariance = policy.covariance_matrix
        covariance = 0.5 * (covariance + covariance.mT)
        diagonal = covariance.diagonal()
        covariance = covariance + torch.diag((self.min_variance - diagonal).clamp_min(0))
        self.info = _weight_measures(weights)
        return _refit(policy, mean.unsqueeze(-1), covariance, weights)


class CMAES(SearchMethod):
    """CMA-ES by pycma (``cma``), in the whitened frame of the policy it is handed.

    Parameters
    ----------
    sigma0 : float
        The initial step size in that frame (1: the policy's own covariance).
    seed : int
        pycma's seed (it draws nothing here, the loop samples; kept for its options).
    options : dict, optional
        More pycma options (``CMAOptions``), checked by pycma's names when given. The loop
        owns ``popsize`` (its samples; ``popsize_factor`` would rescale it) and this method
        ``seed``: neither may be given here.
    """

    name = "cmaes"

    def __init__(self, sigma0: float = 1.0, *, seed: int = 0,
                 options: dict | None = None) -> None:
        super().__init__()
        self.sigma0 = check_positive(sigma0, "sigma0")
        self.seed = check_count(seed, "seed", minimum=0)
        self.cma_options = _check_cma_options(as_options(options, "options"))
        self._es: Any = None  # pycma's CMAEvolutionStrategy, from the first update on
        self._frame: Any = None  # (μ₀, L₀) of the frame pycma runs in
        self._returned = None  # the policy this method returned last

    def options(self) -> dict:
        return {"sigma0": self.sigma0, "seed": self.seed,
                "options": {k: repr(v) for k, v in sorted(self.cma_options.items())}}

    def _restart(self, policy, popsize: int) -> None:
        import cma  # pycma: an optional dependency, needed by this method only

        P = policy.event_shape[0]
        options = {"popsize": popsize, "seed": self.seed + 1, "verbose": -9,
                   "CMA_diagonal": False, **self.cma_options}
        self._es = cma.CMAEvolutionStrategy([0.0] * P, self.sigma0, options)
        self._frame = (policy.loc.detach().clone(), policy.scale_tril.detach().clone())

    def update(self, policy, theta, rewards, context=None):
        if context is not None:
            raise ValueError("CMAES is not contextual: use CREPS for contexts")
        theta, rewards = _checked_episodes("CMAES", policy, theta, rewards, minimum=2)
        if self._returned is not policy or self._es.popsize != theta.shape[0]:
            self._restart(policy, theta.shape[0])  # the first update, or a correction
        mean0, L0 = self._frame
        u = torch.linalg.solve_triangular(L0, (theta - mean0).mT, upper=False).mT
        # pycma minimises; it takes the episodes the loop drew from N(μ, Σ), which is its
        # own N(m, σ² C) in this frame (its tell accepts given solutions, but only after an
        # ask, whose draws are discarded: the loop's generator is the one source of episodes).
        self._es.ask()
        self._es.tell(list(u.detach().cpu().double().numpy()),
                      (-rewards).detach().cpu().double().tolist())
        m = torch.as_tensor(self._es.mean, dtype=theta.dtype, device=theta.device)
        C = torch.as_tensor(self._es.sm.C, dtype=theta.dtype, device=theta.device)
        sigma = float(self._es.sigma)
        covariance = sigma**2 * (L0 @ C @ L0.mT)
        covariance = 0.5 * (covariance + covariance.mT)
        new = _refit(policy, (mean0 + L0 @ m).unsqueeze(-1), covariance, None)
        self.info = {"sigma": sigma}
        self._returned = new
        return new

    def state_dict(self) -> dict:
        """pycma's state (the evolution paths, step size, generation) and the frame θ is
        whitened in, or {} before the first update."""
        if self._es is None:
            return {}
        # pycma's state is a Python object: pickled into a byte tensor, so a checkpoint stays
        # loadable with weights_only=True; PolicySearch checks the checkpoint's checksum.
        blob = pickle.dumps(self._es)
        return {"es": torch.frombuffer(bytearray(blob), dtype=torch.uint8).clone(),
                "frame_mean": self._frame[0], "frame_tril": self._frame[1]}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` returned."""
        if not state:
            return
        self._es = pickle.loads(state["es"].numpy().tobytes())  # noqa: S301 (checksummed)
        self._frame = (state["frame_mean"], state["frame_tril"])

    def resumed(self, policy) -> None:
        """After a checkpoint is loaded: ``policy`` is the one this method returned."""
        self._returned = policy


#: pycma options the loop or :class:`CMAES` set: given in ``options``, a popsize other than
#: the loop's samples restarted pycma at every update (as after a correction), without a word.
_LOOP_OWNED_CMA_OPTIONS = {"popsize": "the loop's samples (PolicySearch(samples=...))",
                           "popsize_factor": "the loop's samples (PolicySearch(samples=...))",
                           "seed": "CMAES(seed=...)"}


def _check_cma_options(options: dict) -> dict:
    """``options`` if pycma knows every name (its own spelling: case-insensitive) and none
    is one the loop owns; else a ``ValueError`` naming them."""
    if not options:
        return options
    import cma  # pycma: an optional dependency, needed by this method only

    try:
        names = list(cma.CMAOptions(options))
    except ValueError as err:  # "popsizee is not a valid option. Similar valid options ..."
        raise ValueError(f"options: {str(err).splitlines()[0]}") from err
    for name in names:
        if name in _LOOP_OWNED_CMA_OPTIONS:
            raise ValueError(f"options may not set {name!r}: it is set by "
                             f"{_LOOP_OWNED_CMA_OPTIONS[name]}")
    return options


class MixtureREPS(SearchMethod):
    """Reward-weighted EM for a :class:`~vptorch.MixturePolicy` (the default for one).

    Parameters
    ----------
    epsilon : float
        REPS's KL bound on the episodes' weights (each component's, per component).
    update : {"per_component", "em"}
        ``"per_component"``: every component draws its share of the episodes
        (``samples`` × w_k, at least 2) and is updated by REPS on its own episodes; the
        weights stay, so a worse solution is refined rather than dropped (via-points change
        the weights, by their marginal likelihoods). ``"em"``: episodes from the mixture,
        REPS weights d_i over all of them times the responsibilities r_ik; components are
        refitted with d_i r_ik and weighted ∝ Σ_i d_i r_ik, so the better solution takes
        all (:mod:`vptorch.objectives.mixture_em`).
    kl_bound, covariance_kl_bound, fit_options
        Every component's M-step, as :class:`REPS`'s.

    A component left without support (effective sample size of its share below 2) keeps
    its old fit, and ``info["lost_support"]`` lists it: it is reported, never dropped.
    """

    name = "mixture_reps"
    mixture = True

    def __init__(self, epsilon: float = 1.0, *, update: str = "per_component",
                 kl_bound: float | None = None, covariance_kl_bound: float | None = None,
                 fit_options: dict | None = None) -> None:
        super().__init__()
        if update not in ("per_component", "em"):
            raise ValueError(f"update must be 'per_component' or 'em', got {update!r}")
        self.update_rule = update
        # Each component's M-step is REPS's, bounds included.
        self.component_method = REPS(epsilon, kl_bound=kl_bound,
                                     covariance_kl_bound=covariance_kl_bound,
                                     fit_options=fit_options)
        self.epsilon = self.component_method.epsilon
        self.owners: torch.Tensor | None = None

    def options(self) -> dict:
        return {**self.component_method.options(), "update": self.update_rule}

    def sample(self, policy, samples: int, generator: torch.Generator | None = None):
        """Episodes θ (N, P) for one update; per component, ``owners`` (N,) records who drew
        each (N = Σ_k max(2, round(w_k · samples)), else N = ``samples``)."""
        _check_mixture(policy)
        samples = check_count(samples, "samples", minimum=2)
        if self.update_rule == "em":
            self.owners = None
            return policy.sample((samples,), generator=generator)
        counts = (policy.weights * samples).round().long().clamp_min(2)
        theta = torch.cat([c.sample((int(n),), generator=generator)
                           for c, n in zip(policy.components, counts, strict=True)])
        self.owners = torch.arange(policy.num_components,
                                   device=theta.device).repeat_interleave(counts)
        return theta

    def update(self, policy, theta, rewards, context=None, *, owners=None):
        """The new mixture from episodes θ (N, P) with rewards (N,).

        ``owners`` (N,): the component that drew each episode (per component; default those
        of the last :meth:`sample`)."""
        _check_mixture(policy)
        if context is not None:
            raise ValueError("MixtureREPS is not contextual: a MixturePolicy searches one "
                             "context")
        theta, rewards = _checked_episodes("MixtureREPS", policy.components[0], theta, rewards)
        K = policy.num_components
        epsilon = self.epsilon
        if self.update_rule == "per_component":
            owners = self.owners if owners is None else owners
            if owners is None or len(owners) != theta.shape[0]:
                raise ValueError("MixtureREPS(update='per_component') needs owners (N,), the "
                                 "component that drew each episode: draw them with "
                                 "MixtureREPS.sample, or pass owners=")
            shares, etas = fn.per_component_shares(rewards, owners, K, epsilon)
            weights = shares.sum(-1) / K
            eta = etas.mean()
            mass = policy.weights
        else:
            log_joint = torch.stack([c.log_prob(theta) for c in policy.components], -1) + \
                policy.logits
            shares, eta = fn.em_shares(rewards, log_joint, epsilon)
            weights = shares.sum(-1)
            mass = shares.sum(0)
        self.owners = None  # one update per draw
        components, lost = [], []
        for k, component in enumerate(policy.components):
            w = shares[:, k]
            if float(w.sum()) <= 1e-12 or _ess(w) < 2:
                components.append(component)
                lost.append(k)
                continue
            components.append(self.component_method.fit(component, theta, w)[0])
        self.info = {"eta": float(eta), **_weight_measures(weights), "lost_support": lost}
        return MixturePolicy(mass.clamp_min(torch.finfo(mass.dtype).tiny).log(), components)


def _checked_episodes(method: str, policy, theta, rewards, *, minimum: int = 1):
    """``(theta, rewards)`` of an update, or a ``ValueError`` naming the method and the form.

    θ (N, P) with the policy's P and rewards (N,) (or (N, 1)), both finite, N ≥ ``minimum``:
    a loop of one's own (not :class:`~vptorch.PolicySearch`, which checks them) got
    pycma's or torch's errors for a wrong P or N, and NaN rewards passed CMA-ES and PI^BB
    unnoticed.
    """
    P = policy.event_shape[0]
    theta = as_finite_tensor(theta, "theta")
    rewards = as_tensor(rewards, "rewards")
    if rewards.dim() == 2 and rewards.shape[-1] == 1:
        rewards = rewards.squeeze(-1)
    if theta.dim() != 2 or theta.shape[1] != P or rewards.shape != theta.shape[:1] or \
            theta.shape[0] < minimum:
        raise ValueError(f"{method}.update needs theta (N, {P}) (this policy's P) and rewards "
                         f"(N,) with N >= {minimum}, got {tuple(theta.shape)} and "
                         f"{tuple(rewards.shape)}")
    return theta, check_finite(rewards, "rewards")


def _check_mixture(policy) -> None:
    if not isinstance(policy, MixturePolicy):
        raise TypeError(f"MixtureREPS updates a MixturePolicy, got {type(policy).__name__}; "
                        "a DMPPolicy takes REPS, CREPS, PIBB or CMAES")


def _ess(weights: torch.Tensor) -> float:
    """The effective sample size of non-negative ``weights`` (N,) of any total: a mixture
    component's share of the episodes is not normalised (its ESS was misreported by the
    square of its share)."""
    return float(fn.effective_sample_size(weights / weights.sum(), validate=False))


def _weight_measures(weights: torch.Tensor) -> dict:
    """The update's ``kl`` and ``ess`` of its normalised weights (N,), from its own solver."""
    return {"kl": float(fn.kl_to_uniform(weights, validate=False)),
            "ess": float(fn.effective_sample_size(weights, validate=False))}


def _refit(old, mean_matrix, covariance, weights):
    from .search import refit_policy

    try:
        return refit_policy(old, mean_matrix, covariance_matrix=covariance)
    except ValueError as err:
        ess = "" if weights is None else (
            f", effective sample size {_ess(weights):.1f}")
        raise ValueError(
            f"the updated covariance is not positive definite ({mean_matrix.shape[-2]} "
            f"parameters{ess}); pass fit_options={{'min_variance': ...}} or "
            "{'shrinkage': ...}, or more samples") from err
