r"""Policy search with interactive via-point demonstrations: the paper's Algorithm 1.

.. code-block:: text

    π⁽⁰⁾ ← prior;  π⁽⁰⁾ ← p(θ | initial via-points)                     (lines 1–5, Eqs. 18–21)
    for k = 1 … K:
        θ_i ~ π⁽ᵏ⁾(· | Φ_i), R_i = task(θ_i, Φ_i)                             (line 7: REPS)
        d ← REPS / C-REPS weights;  (A, Σ) ← weighted fit
        π⁽ᵏ⁾ ← p(θ | teacher's corrections)                                (lines 8–13)

Everything random comes from two ``torch.Generator``\ s seeded by ``seed``: one for learning
(contexts and samples) and one for evaluating the mean policy, so how the mean is evaluated
never changes what is learned. The same seed gives identical numbers, and a checkpoint
(tensors and JSON only, loadable with ``torch.load(weights_only=True)``) resumes to the numbers
of an uninterrupted run. A checkpoint carries a fingerprint of the run that wrote it (method
options, seed, initial policy, the teacher's schedule, the caller's ``run_config``, library
version) and a checksum;
resuming another run's checkpoint or a damaged one raises :class:`CheckpointError`.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import cast

import torch

from ._checks import (
    as_list,
    as_options,
    as_task_rewards,
    call_unmodifying,
    check_count,
    check_fraction,
    check_positive,
    check_sampled_contexts,
)
from ._fingerprint import digest, json_options, name_of
from .checkpoint import (
    HINT,
    CheckpointError,
    CheckpointMismatchError,
    check_fingerprint,
    check_intact,
    checksum,
    fingerprint_of,
    read_checkpoint,
    write_checkpoint,
)
from .corrections import check_exploration
from .methods import CREPS, FIT_OPTIONS, REPS, MixtureREPS
from .mixture import MixturePolicy
from .policy import DMPPolicy
from .viapoints import ViaPoint

__all__ = ["PolicySearch", "refit_policy"]

_CHECKPOINT_VERSION = 2  # of the state dict (vptorch.checkpoint checks it)
_EVALUATION_STREAM = 0x5DEECE66D  # mixed into the seed of the evaluation generator
#: A correction's fallback component is kept only with at least this posterior weight.
FALLBACK_KEPT_ABOVE = 1e-6


class PolicySearch:
    r"""Episodic (contextual) REPS over a :class:`DMPPolicy`, directed by via-points.

    Parameters
    ----------
    policy : DMPPolicy
        The initial policy π⁽⁰⁾ (e.g. :meth:`DMPPolicy.from_prior`).
    task : callable
        ``task(theta) -> rewards`` for θ (N, P), or ``task(theta, context)`` with contexts
        Φ (N, F) when ``contexts`` is given; rewards (N,), finite (a task penalises failed
        episodes itself).
    samples : int
        Episodes per iteration.
    epsilon : float
        REPS's KL bound (for the default method; not with ``method``).
    method : SearchMethod, optional
        How the search distribution is updated (:mod:`vptorch.methods`: ``REPS``, ``CREPS``,
        ``CMAES``, ``PIBB``; ``MixtureREPS`` for a :class:`~vptorch.MixturePolicy`). Default:
        ``REPS(epsilon, kl_bound=…, covariance_kl_bound=…, fit_options=…)``, ``CREPS`` with
        ``contexts`` — today's Algorithm 1 exactly — or ``MixtureREPS(…, update=mixture_update)``
        for a mixture.
    via_points : sequence of ViaPoint, optional
        The teacher's initial demonstration (Algorithm 1, lines 2–5).
    teacher : Teacher, optional
        Corrections after each iteration (lines 8–13).
    contexts : callable, optional
        ``contexts(n, generator) -> Φ (n, F)``: the context distribution. Makes the search
        contextual (C-REPS, features = Φ).
    evaluation_contexts : int
        Fresh contexts over which the mean policy's reward is averaged each iteration.
    baseline_features : callable, optional
        ``baseline_features(Φ) -> ψ (N, F')``: the features of C-REPS's value baseline vᵀψ,
        which need not be the policy's (default ψ = Φ). Richer features (e.g. quadratic)
        remove context effects on the reward that are not linear in Φ.
    kl_bound : float, optional
        If given, the M-step moves only as far as KL(π_new ‖ π_old) ≤ kl_bound (see
        :func:`~vptorch.objectives.kl_bounded_update`). Off by default: the paper's REPS.
    covariance_kl_bound : float, optional
        If given, the mean and the covariance get separate bounds
        (:func:`~vptorch.objectives.decoupled_kl_update`): ``kl_bound`` then bounds the
        mean's part of the KL (``None``: unbounded) and ``covariance_kl_bound`` the
        covariance's, so Σ shrinks at its own pace however far the mean moves.
    fit_options : dict, optional
        Passed to :func:`~vptorch.objectives.weighted_fit` (``ridge``, ``shrinkage``,
        ``min_variance``, ``unbiased``, ``prior_episodes``). ``prior_episodes`` centres
        its prior on the sampling policy's A: C-REPS's context columns then move only as far
        as that many pseudo-episodes let them.
    seed : int
    correction_radius : float, optional
        The teacher's corrections use the correction prior of :mod:`vptorch.corrections`:
        the policy is first widened, only where the corrections need it, until they lie
        within this many predictive standard deviations (``condition(..., widen=ρ)``).
        Off by default: the paper's Algorithm 1 conditions the current policy as it is.
    correction_deformation : bool
        The teacher's corrections use the deformation prior of :mod:`vptorch.corrections`:
        the mean first moves by the deformation the search's initial policy (the prior
        conditioned on ``via_points``) makes most likely, the learnt covariance is kept,
        then the corrections condition it (``condition(..., deform=initial)``). Not with
        ``correction_radius``.
    correction_exploration : {"kept", "posterior"}
        With ``correction_deformation``: ``"kept"`` keeps the learnt covariance;
        ``"posterior"`` gives the same mean with the deformation model's exact posterior
        covariance, which keeps the teacher's uncertainty about the deformation as
        exploration (for corrections late in learning, when few iterations remain).
    mixture_update : {"per_component", "em"}
        How a :class:`~vptorch.MixturePolicy` learns by the default method
        (:class:`~vptorch.methods.MixtureREPS`'s ``update``).
    correction_fallback : DMPPolicy, optional
        For a :class:`~vptorch.MixturePolicy`: the teacher may mean a solution that no
        component has. Each correction then conditions the mixture with this policy
        (typically the prior the components started from) added as one more component of
        weight ``correction_fallback_weight`` (``MixturePolicy.condition(fallback=)``): it
        takes the weight when the corrections are far from every component. It is kept
        only if it takes at least 1e-6 of the weight; otherwise the posterior without it is
        used (they differ by less than that in total variation), so corrections that a
        component explains add no component.
    correction_fallback_weight : float
        λ in (0, 1), the prior weight of that fallback (default 0.01).
    max_components : int, optional
        For a :class:`~vptorch.MixturePolicy`: a teacher's via-point at an uncertain time
        splits every component into one per time node; this caps the count (consecutive
        times merged by moment matching, ``MixturePolicy.condition(max_components=)``).
        Without it a 2-component search becomes 66 components, and as every component
        draws at least 2 episodes per iteration, an iteration then takes at least 132.
    run_config : dict, optional
        JSON-serialisable description of what else defines the run (the task's settings, a
        script's options). It joins the checkpoint's fingerprint, so a checkpoint of a run
        with other settings is refused instead of resumed.

    Attributes
    ----------
    history : list of dict
        One log entry per iteration. The first, the initial policy's, has ``iteration`` (0),
        ``samples`` (episodes so far), ``reward`` (:meth:`mean_reward`) and ``corrections``
        (how many the teacher gave); each later one also ``sample_reward_mean`` and
        ``sample_reward_max`` (the iteration's episodes), the method's ``info`` (REPS:
        ``eta``, ``kl``, ``ess``), and ``reward_before_corrections`` when the teacher gave
        some. A single Gaussian's adds ``policy_kl`` (KL(new ‖ old) at the iteration's
        contexts) and ``entropy``; a mixture's ``component_rewards``, ``weights`` and
        ``lost_support`` (the components left without episodes).
    """

    component_rewards: list[float]  # a mixture's: every component's mean reward, when known

    def __init__(self, policy: DMPPolicy, task: Callable, *, samples: int,
                 epsilon: float | None = None, method=None,
                 via_points: Sequence[ViaPoint] | None = None, teacher=None,
                 contexts: Callable | None = None, evaluation_contexts: int = 16,
                 baseline_features: Callable | None = None,
                 kl_bound: float | None = None, covariance_kl_bound: float | None = None,
                 fit_options: dict | None = None, seed: int = 0,
                 run_config: dict | None = None,
                 correction_radius: float | None = None,
                 correction_deformation: bool = False,
                 correction_exploration: str = "kept",
                 mixture_update: str = "per_component",
                 max_components: int | None = None,
                 correction_fallback: DMPPolicy | None = None,
                 correction_fallback_weight: float = 0.01) -> None:
        if not isinstance(policy, DMPPolicy | MixturePolicy):
            raise TypeError(f"policy must be a DMPPolicy or a MixturePolicy, got "
                            f"{type(policy).__name__}")
        if policy.batch_shape != torch.Size():
            raise ValueError(f"policy must be one policy (batch shape ()), got batch shape "
                             f"{tuple(policy.batch_shape)}; the search samples its own "
                             "episodes (samples=) and contexts (contexts=)")
        if isinstance(policy, MixturePolicy) and contexts is not None:
            raise NotImplementedError("a MixturePolicy searches one context (no contexts=)")
        if not callable(task):
            raise TypeError(f"task must be callable as task(theta[, context]), got "
                            f"{type(task).__name__}")
        check_count(samples, "samples", minimum=2)
        features = policy.components[0].num_features if isinstance(policy, MixturePolicy) \
            else policy.num_features
        if contexts is None and features != 1:
            raise ValueError(
                f"the policy has F = {features} context features: pass "
                "contexts=lambda n, generator: phi (n, F) to sample them"
            )
        if contexts is not None:
            check_count(evaluation_contexts, "evaluation_contexts")
        if teacher is not None and not callable(getattr(teacher, "correct", None)):
            raise TypeError("teacher must have a correct(policy, iteration) method")
        if callable(getattr(teacher, "check", None)):
            teacher.check(policy)  # a schedule's bad via-point: now, not at its iteration
        self.task = task
        self.samples = int(samples)
        if method is None:
            if epsilon is None:
                raise TypeError("PolicySearch needs epsilon= (REPS's KL bound) or method=")
            self.epsilon: float | None = check_positive(epsilon, "epsilon")
        else:
            needed = ("update", "options", "state_dict", "load_state_dict")
            if not all(callable(getattr(method, name, None)) for name in needed):
                raise TypeError(f"method must be a SearchMethod (REPS, CREPS, PIBB, CMAES or "
                                f"a subclass: update, options, state_dict, load_state_dict), "
                                f"got {type(method).__name__}")
            if epsilon is not None or kl_bound is not None or covariance_kl_bound is not None:
                raise ValueError("epsilon, kl_bound and covariance_kl_bound belong to the "
                                 "method: give them to REPS(...) or CREPS(...)")
            if isinstance(policy, MixturePolicy) != bool(getattr(method, "mixture", False)):
                raise TypeError(
                    f"a MixturePolicy is updated by MixtureREPS, got {type(method).__name__}"
                    if isinstance(policy, MixturePolicy) else
                    f"{type(method).__name__} updates a MixturePolicy, got a DMPPolicy")
            if mixture_update != "per_component":
                raise ValueError("mixture_update belongs to the method: give it to "
                                 "MixtureREPS(update=...)")
            self.epsilon = getattr(method, "epsilon", None)
        self.teacher = teacher
        self.contexts = contexts
        self.evaluation_contexts = int(evaluation_contexts)
        self.baseline_features = baseline_features
        self.kl_bound = None if kl_bound is None else check_positive(kl_bound, "kl_bound")
        self.covariance_kl_bound = None if covariance_kl_bound is None else check_positive(
            covariance_kl_bound, "covariance_kl_bound")
        self.fit_options = as_options(fit_options, "fit_options", FIT_OPTIONS)
        self.custom_method = method is not None
        if mixture_update not in ("per_component", "em"):
            raise ValueError(f"mixture_update must be 'per_component' or 'em', got "
                             f"{mixture_update!r}")
        self.mixture_update = mixture_update
        if method is None:
            kind = REPS if contexts is None else CREPS
            extra = {} if contexts is None else {"baseline_features": baseline_features}
            if isinstance(policy, MixturePolicy):
                kind, extra = MixtureREPS, {"update": mixture_update}
            method = kind(cast(float, self.epsilon), kl_bound=self.kl_bound,  # set above
                          covariance_kl_bound=self.covariance_kl_bound,
                          fit_options=self.fit_options, **extra)
        elif contexts is not None and not getattr(method, "contextual", False):
            raise ValueError(f"{type(method).__name__} is not contextual: with contexts= use "
                             "CREPS (or leave method= out)")
        elif contexts is None and getattr(method, "contextual", False):
            raise ValueError(f"{type(method).__name__} needs contexts=")
        self.method = method
        if max_components is not None and not isinstance(policy, MixturePolicy):
            raise ValueError("max_components applies to a MixturePolicy search only")
        if max_components is not None:
            max_components = check_count(max_components, "max_components")
        if isinstance(policy, MixturePolicy) and (correction_radius is not None
                                                  or correction_deformation):
            raise ValueError("correction_radius and correction_deformation apply to a single "
                             "Gaussian's search; a MixturePolicy's corrections re-weigh its "
                             "components")
        self.max_components = max_components
        if correction_fallback is not None:
            if not isinstance(policy, MixturePolicy):
                raise ValueError("correction_fallback applies to a MixturePolicy search only; "
                                 "a single Gaussian's corrections take correction_radius or "
                                 "correction_deformation")
            if not isinstance(correction_fallback, DMPPolicy):
                raise TypeError(f"correction_fallback must be a DMPPolicy, got "
                                f"{type(correction_fallback).__name__}")
            correction_fallback_weight = check_fraction(correction_fallback_weight,
                                                        "correction_fallback_weight")
            # Checks that the fallback fits the components (DMP, start state, shapes).
            policy.with_component(correction_fallback, correction_fallback_weight)
        self.correction_fallback = correction_fallback
        self.correction_fallback_weight = float(correction_fallback_weight)
        self.correction_radius = None if correction_radius is None else check_positive(
            correction_radius, "correction_radius")
        if correction_deformation and correction_radius is not None:
            raise ValueError("give one correction prior: correction_radius or "
                             "correction_deformation, not both")
        self.correction_deformation = bool(correction_deformation)
        check_exploration(correction_exploration, "correction_exploration",
                          requires=None if correction_deformation
                          else "correction_deformation=True")
        self.correction_exploration = correction_exploration
        self.seed = check_count(seed, "seed", minimum=0)
        if self.seed >= 2**64:  # torch's generators take 64 bits
            raise ValueError(f"seed must be an integer in [0, 2**64), got {seed!r}")
        device = (policy.components[0] if isinstance(policy, MixturePolicy) else policy).loc.device
        self.generator = torch.Generator(device=device).manual_seed(self.seed)
        self.evaluation_generator = torch.Generator(device=device).manual_seed(
            (self.seed ^ _EVALUATION_STREAM) % 2**63)
        if via_points is not None:  # one, or a sequence (condition names a bad one)
            policy = policy.condition(via_points)
        self.policy = policy
        self.initial_policy = policy  # what correction_deformation deforms by
        self.iteration = 0
        self.history: list[dict] = []
        self.fingerprint = self._fingerprint(run_config)

    def _fingerprint(self, run_config) -> dict:
        """Everything that defines this run's numbers, as JSON-comparable values."""
        from . import __version__

        options = json_options(self.fit_options)
        fingerprint = {
            "vptorch": __version__, "samples": self.samples, "epsilon": self.epsilon,
            "kl_bound": self.kl_bound, "covariance_kl_bound": self.covariance_kl_bound,
            "correction_radius": self.correction_radius,
            "fit_options": options, "seed": self.seed, "contextual": self.contexts is not None,
            "evaluation_contexts": self.evaluation_contexts if self.contexts else None,
            "teacher": None if self.teacher is None else type(self.teacher).__name__,
            "initial_policy": digest(*_parameters(self.policy)),
            "run_config": run_config,
        }
        # What θ means: the DMP that maps it and the start state (and the context) it starts
        # from. A and L alone let a run with another start or τ resume this one's checkpoint.
        first = self.policy.components[0] if isinstance(self.policy, MixturePolicy) \
            else self.policy
        fingerprint["dmp"] = json_options(first.dmp.state_dict())
        fingerprint["start"] = digest(first.y0, first.yd0, first.context)
        fingerprint["task"] = name_of(self.task)  # its settings are run_config's to say
        if self.correction_deformation:  # only when set: older fingerprints stay valid
            fingerprint["correction_deformation"] = True
        if self.correction_exploration != "kept":  # as above
            fingerprint["correction_exploration"] = self.correction_exploration
        if isinstance(self.policy, MixturePolicy) and self.mixture_update != "per_component" \
                and not self.custom_method:  # only when not the default, as above
            fingerprint["mixture_update"] = self.mixture_update
        describe = getattr(self.teacher, "options", None)
        if callable(describe):  # what it will say (a schedule), where the teacher can tell
            fingerprint["teacher_options"] = describe()
        for key in ("contexts", "baseline_features"):  # callables: by name (only when set)
            if getattr(self, key) is not None:
                fingerprint[key] = name_of(getattr(self, key))
        if self.max_components is not None:  # only when set: older fingerprints stay valid
            fingerprint["max_components"] = self.max_components
        if self.correction_fallback is not None:  # only when set, as above
            fingerprint["correction_fallback"] = {
                "weight": self.correction_fallback_weight,
                "policy": digest(*_parameters(self.correction_fallback))}
        if self.custom_method:  # the default (REPS) keeps the fingerprint it always had
            fingerprint["method"] = {"name": getattr(self.method, "name",
                                                     type(self.method).__name__),
                                     **self.method.options()}
        try:  # normalised through JSON, as it is stored
            return json.loads(json.dumps(fingerprint))
        except TypeError as err:
            raise TypeError(f"run_config must be JSON-serialisable: {err}") from err

    # ------------------------------------------------------------------ one iteration
    def _sample_contexts(self, n: int, generator: torch.Generator):
        if self.contexts is None:
            return None
        phi = self.contexts(n, generator)
        F = self.policy.num_features
        try:
            phi = torch.as_tensor(phi, dtype=self.policy.loc.dtype,
                                  device=self.policy.loc.device)
        except (TypeError, ValueError, RuntimeError) as err:
            raise TypeError(f"contexts({n}, generator) must return features of shape ({n}, "
                            f"{F}), got {type(phi).__name__}") from err
        return check_sampled_contexts(phi, n, F)

    def _evaluate(self, theta, context, what: str):
        call = "task(theta)" if context is None else "task(theta, context)"
        inputs = (theta,) if context is None else (theta, context)
        raw = call_unmodifying(self.task, *inputs, call=f"{call} for {what}")
        return as_task_rewards(raw, theta, f"{call} for {what}")

    def corrected(self, policy, corrections):
        """``policy`` conditioned on a teacher's ``corrections`` as :meth:`step` does: through
        the search's correction prior (``correction_radius``, ``correction_deformation``)."""
        deform = self.initial_policy if self.correction_deformation else None
        return policy.condition(corrections, widen=self.correction_radius, deform=deform,
                                deform_exploration=self.correction_exploration)

    def mean_reward(self) -> float:
        """Reward of the mean policy (averaged over fresh contexts for a contextual search).

        Contexts come from the evaluation generator, never from the learning one. For a
        :class:`~vptorch.MixturePolicy`: the reward of its heaviest component's mean (every
        component's is in :attr:`component_rewards`).
        """
        if isinstance(self.policy, MixturePolicy):
            means = torch.stack([c.loc for c in self.policy.components])
            rewards = self._evaluate(means, None, "the components' means")
            self.component_rewards = rewards.tolist()
            return float(rewards[self.policy.heaviest])
        if self.contexts is None:
            theta = self.policy.mean_matrix[..., 0].reshape(1, -1)
            return float(self._evaluate(theta, None, "the mean policy")[0])
        context = self._sample_contexts(self.evaluation_contexts, self.evaluation_generator)
        theta = context @ self.policy.mean_matrix.mT
        return float(self._evaluate(theta, context, "the mean policy at evaluation "
                                    "contexts").mean())

    def step(self) -> dict:
        """One policy-search iteration and the teacher's corrections; returns its log entry."""
        if isinstance(self.policy, MixturePolicy):
            return self._mixture_step()
        old = self.policy
        context = self._sample_contexts(self.samples, self.generator)
        sampler = old if context is None else old.with_context(context)
        theta = sampler.sample(() if context is not None else (self.samples,),
                               generator=self.generator)
        rewards = self._evaluate(theta, context, f"{self.samples} sampled episodes")
        try:
            new = self.method.update(old, theta, rewards, context)
        except ValueError as err:
            raise ValueError(f"iteration {self.iteration + 1}: {err}") from err
        info = dict(getattr(self.method, "info", {}))
        moved = new if context is None else new.with_context(context)
        policy_kl = float(torch.distributions.kl_divergence(moved, sampler).mean())
        self.iteration += 1
        new, corrections, before_corrections = self._taught(new, self.corrected)
        entry = {
            "iteration": self.iteration,
            "samples": self.iteration * self.samples,
            "reward": self.mean_reward(),
            "sample_reward_mean": float(rewards.mean()),
            "sample_reward_max": float(rewards.max()),
            **{k: info[k] for k in ("eta", "kl") if k in info},
            "policy_kl": policy_kl,
            **{k: info[k] for k in ("ess",) if k in info},
            "entropy": float(new.entropy().reshape(-1)[0]),
            **{k: v for k, v in info.items() if k not in ("eta", "kl", "ess")},
            "corrections": len(corrections),
        }
        if before_corrections is not None:
            entry["reward_before_corrections"] = before_corrections
        self.history.append(entry)
        return entry

    def _taught(self, new, condition):
        """The updated policy ``new`` after the teacher's corrections (``condition(new,
        corrections)``), made the search's policy: ``(policy, corrections, reward before
        them or None)``."""
        corrections = [] if self.teacher is None else as_list(  # None: "not iterable"
            self.teacher.correct(new, self.iteration),
            f"the result of {type(self.teacher).__name__}.correct(policy, {self.iteration})",
            "ViaPoint (an empty one for no correction)")
        before_corrections = None
        if corrections:
            self.policy = new
            before_corrections = self.mean_reward()
            new = condition(new, corrections)
        self.policy = new
        return new, corrections, before_corrections

    def _mixture_step(self) -> dict:
        """One iteration for a mixture: the method (:class:`~vptorch.methods.MixtureREPS`)
        draws the episodes and updates every component; then the teacher's corrections."""
        old = self.policy
        theta = self.method.sample(old, self.samples, self.generator)
        rewards = self._evaluate(theta, None, f"{theta.shape[0]} sampled episodes")
        new = self.method.update(old, theta, rewards)
        info = dict(self.method.info)
        self.iteration += 1
        new, corrections, before_corrections = self._taught(new, self._condition_mixture)
        entry = {
            "iteration": self.iteration,
            "samples": (self.history[-1]["samples"] if self.history else 0) + theta.shape[0],
            "reward": self.mean_reward(),
            "component_rewards": self.component_rewards,
            "weights": new.weights.tolist(),
            "lost_support": info.pop("lost_support", []),
            "sample_reward_mean": float(rewards.mean()),
            "sample_reward_max": float(rewards.max()),
            **info,
            "corrections": len(corrections),
        }
        if before_corrections is not None:
            entry["reward_before_corrections"] = before_corrections
        self.history.append(entry)
        return entry

    def correction_options(self) -> dict:
        """The options with which a teacher's corrections condition a mixture policy.

        ``max_components``, and the fallback (``fallback``, ``fallback_weight``,
        ``drop_fallback_below``) when one is set: keyword arguments of
        :meth:`MixturePolicy.condition`, for a loop or a studio that conditions the search's
        mixture itself (the teaching session does). Empty for a single Gaussian's search.
        """
        options: dict = {}
        if self.max_components is not None:
            options["max_components"] = self.max_components
        if self.correction_fallback is not None:
            options.update(fallback=self.correction_fallback,
                           fallback_weight=self.correction_fallback_weight,
                           drop_fallback_below=FALLBACK_KEPT_ABOVE)
        return options

    def _condition_mixture(self, mixture: MixturePolicy, corrections) -> MixturePolicy:
        """The teacher's corrections on a mixture, with the fallback component if one is set."""
        return mixture.condition(corrections, **self.correction_options())

    # ------------------------------------------------------------------ runs
    def run(self, iterations: int, *, checkpoint: str | os.PathLike | None = None,
            progress: bool = True, desc: str | None = None) -> list[dict]:
        """Run until ``iterations`` iterations in total; resume from ``checkpoint`` if it exists.

        The checkpoint is written before the first iteration (a path that cannot be written
        raises ``OSError`` at once) and after every iteration, so an interrupted run (Ctrl-C,
        a killed job) continues where it stopped with the same numbers. ``progress`` shows a
        bar labelled ``desc`` (default: the method's class name, e.g. ``CMAES``).
        """
        iterations = check_count(iterations, "iterations", minimum=0)
        # tqdm reads any truthy value as "show": progress="no" showed a bar.
        if not isinstance(progress, bool):
            raise TypeError(f"progress must be True or False, got {type(progress).__name__} "
                            f"{progress!r}")
        if desc is not None and not isinstance(desc, str):
            raise TypeError(f"desc must be a str (the bar's label) or None, got "
                            f"{type(desc).__name__}")
        if iterations > 2**53:  # beyond a float's integers: a unit mistake, not a budget
            raise ValueError(f"iterations must be at most 2**53, got {iterations}")
        resuming = checkpoint is not None and Path(checkpoint).exists()
        if resuming and checkpoint is not None:  # (the second test for the type checker)
            self.load(checkpoint)
            if self.iteration > iterations:
                warnings.warn(f"checkpoint {checkpoint} already holds {self.iteration} "
                              f"iterations, more than the {iterations} asked for; returning "
                              "all of them", stacklevel=2)
        if not self.history:  # iteration 0: the initial (conditioned) policy
            self.history.append({"iteration": 0, "samples": 0, "reward": self.mean_reward(),
                                 "corrections": 0})
        if checkpoint is not None and not resuming and self.iteration < iterations:
            self.save(checkpoint)  # a path that cannot be written fails now, not a trial later
        from tqdm.auto import tqdm  # only for runs: it costs a tenth of a second to import

        bar = tqdm(total=int(iterations), initial=self.iteration,
                   desc=type(self.method).__name__ if desc is None else desc,
                   disable=not progress, leave=False)
        try:
            while self.iteration < iterations:
                entry = self.step()
                bar.update(1)
                shown = {"reward": f"{entry['reward']:.4g}"}
                if "ess" in entry:  # the weighting methods' effective sample size
                    shown["ess"] = f"{entry['ess']:.0f}"
                bar.set_postfix(shown)
                if checkpoint is not None:
                    self.save(checkpoint)
        finally:
            bar.close()
        return self.history

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Tensors and JSON only, so ``torch.load(..., weights_only=True)`` can open it."""
        state: dict = {"version": _CHECKPOINT_VERSION, "iteration": self.iteration}
        if isinstance(self.policy, MixturePolicy):
            # K may have grown since the start (a via-point at an uncertain time splits
            # every component), so the components are stored stacked, whatever their count.
            components = self.policy.components
            state["logits"] = self.policy.logits.detach().cpu()
            state["mean_matrix"] = torch.stack([c.mean_matrix for c in components]).detach().cpu()
            state["scale_tril"] = torch.stack(
                [c.unbroadcasted_scale_tril for c in components]).detach().cpu()
            state["component_rewards"] = json.dumps(getattr(self, "component_rewards", None))
        else:
            state["mean_matrix"] = self.policy.mean_matrix.detach().cpu()
            state["scale_tril"] = self.policy.unbroadcasted_scale_tril.detach().cpu()
        state |= {
            "generator": self.generator.get_state(),
            "evaluation_generator": self.evaluation_generator.get_state(),
            "history": json.dumps(self.history),
            "fingerprint": json.dumps(self.fingerprint, sort_keys=True),
        }
        for key, value in self.method.state_dict().items():  # e.g. pycma's state
            state[f"method.{key}"] = value
        state["checksum"] = checksum(state)
        return state

    def load_state_dict(self, state: dict) -> None:
        """Resume from :meth:`state_dict`; :class:`CheckpointError` if it is damaged or
        was written by a run with another fingerprint (the differing fields are named)."""
        check_intact(state, _CHECKPOINT_VERSION)
        check_fingerprint(fingerprint_of(state), self.fingerprint)
        self.policy = self._policy_from_state(state)
        self.generator.set_state(state["generator"])
        self.evaluation_generator.set_state(state["evaluation_generator"])
        self.iteration = int(state["iteration"])
        self.history = json.loads(state["history"])
        self.method.load_state_dict({k[len("method."):]: v for k, v in state.items()
                                     if k.startswith("method.")})
        if callable(getattr(self.method, "resumed", None)):
            self.method.resumed(self.policy)

    def _policy_from_state(self, state: dict):
        old = self.policy
        mixture = isinstance(old, MixturePolicy)
        template = old.components[0] if isinstance(old, MixturePolicy) else old
        like = template.mean_matrix
        mean_matrix = state["mean_matrix"].to(like)
        scale_tril = state["scale_tril"].to(like)
        if mixture != ("logits" in state):
            raise ValueError("checkpoint holds a " + ("mixture" if "logits" in state else
                             "single Gaussian") + ", the policy is not one")
        shape = mean_matrix.shape[1:] if mixture else mean_matrix.shape
        if shape != like.shape:
            raise ValueError(f"checkpoint's mean_matrix has shape {tuple(shape)}, "
                             f"the policy {tuple(like.shape)}")
        if not mixture:
            return refit_policy(old, mean_matrix, scale_tril=scale_tril)
        self.component_rewards = json.loads(state["component_rewards"])
        logits = state["logits"].to(like)
        policy = MixturePolicy(logits, [refit_policy(template, m, scale_tril=L)
                                        for m, L in zip(mean_matrix, scale_tril, strict=True)])
        # The stored logits are normalised already; normalising them again could move the
        # last digit, and a resumed run must equal an uninterrupted one exactly.
        policy.logits = logits
        return policy

    def load(self, path: str | os.PathLike) -> None:
        """Resume from the checkpoint file ``path`` (see :meth:`load_state_dict`)."""
        state = read_checkpoint(path)
        try:
            self.load_state_dict(state)
        except CheckpointMismatchError as err:
            raise CheckpointMismatchError(f"checkpoint {path} does not fit this run: {err}; "
                                          f"{HINT}") from err
        except CheckpointError as err:
            raise CheckpointError(f"checkpoint {path} is damaged: {err}; {HINT}"
                                  ) from err

    def save(self, path: str | os.PathLike) -> None:
        """Write the checkpoint atomically (a crash mid-write leaves the previous one)."""
        write_checkpoint(self.state_dict(), path)

    @property
    def rewards(self) -> list[float]:
        """Reward of the mean policy before the first and after each iteration so far."""
        return [entry["reward"] for entry in self.history]

    @property
    def cumulative_samples(self) -> list[int]:
        """Episodes sampled up to each entry of :attr:`rewards`."""
        return [entry["samples"] for entry in self.history]


def _parameters(policy) -> list[torch.Tensor]:
    """The tensors that define a policy (every component's, for a mixture)."""
    if isinstance(policy, MixturePolicy):
        return [policy.logits] + [t for c in policy.components for t in _parameters(c)]
    return [policy.mean_matrix, policy.unbroadcasted_scale_tril]


def refit_policy(old: DMPPolicy, mean_matrix, *, covariance_matrix=None,
                 scale_tril=None) -> DMPPolicy:
    """A validated policy with new (A, Σ) and ``old``'s DMP, start state and context."""
    return DMPPolicy(old.dmp, mean_matrix, covariance_matrix, scale_tril=scale_tril, y0=old.y0,
                     yd0=old.yd0, context=old.context if old.num_features > 1 else None)
