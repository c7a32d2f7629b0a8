r"""Policy search with interactive via-point demonstrations: the paper's Algorithm 1.

.. code-block:: text

    π⁽⁰⁾ ← prior;  π⁽⁰⁾ ← p(θ | initial via-points)                     (lines 1–5, Eqs. 18–21)
    for k = 1 … K:
        θ_i ~ π⁽ᵏ⁾(· | Φ_i), R_i = task(θ_i, Φ_i)                             (line 7: REPS)
        d ← REPS / C-REPS weights;  (A, Σ) ← weighted fit
        π⁽ᵏ⁾ ← p(θ | teacher's corrections)                                (lines 8–13)

Everything random comes from one ``torch.Generator`` seeded by ``seed``, so the same seed
gives identical numbers, and a checkpoint (tensors and JSON only, loadable with
``torch.load(weights_only=True)``) resumes to the numbers of an uninterrupted run.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import torch
from tqdm.auto import tqdm

from ._checks import check_positive
from .objectives.functional import (
    creps_weights,
    decoupled_kl_update,
    effective_sample_size,
    kl_bounded_update,
    kl_to_uniform,
    reps_weights,
    weighted_fit,
)
from .policy import DMPPolicy
from .viapoints import ViaPoint

__all__ = ["PolicySearch"]

_CHECKPOINT_VERSION = 1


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
        REPS's KL bound.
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
    """

    def __init__(self, policy: DMPPolicy, task: Callable, *, samples: int, epsilon: float,
                 via_points: Sequence[ViaPoint] | None = None, teacher=None,
                 contexts: Callable | None = None, evaluation_contexts: int = 16,
                 baseline_features: Callable | None = None,
                 kl_bound: float | None = None, covariance_kl_bound: float | None = None,
                 fit_options: dict | None = None, seed: int = 0) -> None:
        if not isinstance(policy, DMPPolicy):
            raise TypeError(f"policy must be a DMPPolicy, got {type(policy).__name__}")
        if int(samples) < 2:
            raise ValueError(f"samples must be >= 2 per iteration, got {samples}")
        if contexts is None and policy.num_features != 1:
            raise ValueError("a policy with F > 1 features needs a contexts sampler")
        if teacher is not None and not callable(getattr(teacher, "correct", None)):
            raise TypeError("teacher must have a correct(policy, iteration) method")
        self.task = task
        self.samples = int(samples)
        self.epsilon = check_positive(epsilon, "epsilon")
        self.teacher = teacher
        self.contexts = contexts
        self.evaluation_contexts = int(evaluation_contexts)
        self.baseline_features = baseline_features
        self.kl_bound = None if kl_bound is None else check_positive(kl_bound, "kl_bound")
        self.covariance_kl_bound = None if covariance_kl_bound is None else check_positive(
            covariance_kl_bound, "covariance_kl_bound")
        self.fit_options = dict(fit_options or {})
        self.seed = int(seed)
        self.generator = torch.Generator(device=policy.loc.device).manual_seed(self.seed)
        if via_points:
            policy = policy.condition(list(via_points))
        self.policy = policy
        self.iteration = 0
        self.history: list[dict] = []

    # ------------------------------------------------------------------ one iteration
    def _sample_contexts(self, n: int):
        if self.contexts is None:
            return None
        phi = self.contexts(n, self.generator)
        return torch.as_tensor(phi, dtype=self.policy.loc.dtype, device=self.policy.loc.device)

    def _evaluate(self, theta, context):
        rewards = self.task(theta) if context is None else self.task(theta, context)
        rewards = torch.as_tensor(rewards, dtype=theta.dtype, device=theta.device).reshape(-1)
        if rewards.shape != theta.shape[:1]:
            raise ValueError(f"task must return rewards of shape ({theta.shape[0]},), got "
                             f"{tuple(rewards.shape)}")
        if not bool(torch.isfinite(rewards).all()):
            raise ValueError("task returned non-finite rewards; penalise failed episodes "
                             "with a finite reward instead")
        return rewards

    def mean_reward(self) -> float:
        """Reward of the mean policy (averaged over fresh contexts for a contextual search)."""
        if self.contexts is None:
            theta = self.policy.mean_matrix[..., 0].reshape(1, -1)
            return float(self._evaluate(theta, None)[0])
        context = self._sample_contexts(self.evaluation_contexts)
        theta = context @ self.policy.mean_matrix.mT
        return float(self._evaluate(theta, context).mean())

    def step(self) -> dict:
        """One policy-search iteration and the teacher's corrections; returns its log entry."""
        old = self.policy
        context = self._sample_contexts(self.samples)
        sampler = old if context is None else old.with_context(context)
        theta = sampler.sample(() if context is not None else (self.samples,),
                               generator=self.generator)
        rewards = self._evaluate(theta, context)
        if context is None:
            weights, eta = reps_weights(rewards, self.epsilon)
        else:
            features = context if self.baseline_features is None else self.baseline_features(
                context)
            weights, eta, _ = creps_weights(rewards, features, self.epsilon)
        options = self.fit_options
        if options.get("prior_episodes") and options.get("prior_mean_matrix") is None:
            options = options | {"prior_mean_matrix": old.mean_matrix}
        mean_matrix, covariance = weighted_fit(theta, weights, context, **options)
        alpha = beta = 1.0
        if self.covariance_kl_bound is not None:
            mean_matrix, covariance, alpha, beta = decoupled_kl_update(
                old, mean_matrix, covariance, self.kl_bound, self.covariance_kl_bound,
                context=context)
        elif self.kl_bound is not None:
            mean_matrix, covariance, alpha = kl_bounded_update(
                old, mean_matrix, covariance, self.kl_bound, context=context)
            beta = alpha
        try:
            new = _refit(old, mean_matrix, covariance_matrix=covariance)
        except ValueError as err:
            raise ValueError(
                f"iteration {self.iteration + 1}: the weighted fit's covariance is not positive "
                f"definite ({self.samples} samples, effective sample size "
                f"{float(effective_sample_size(weights)):.1f}, {theta.shape[-1]} parameters); "
                "pass fit_options={'min_variance': ...} or {'shrinkage': ...}, or more samples"
            ) from err
        moved = new if context is None else new.with_context(context)
        policy_kl = float(torch.distributions.kl_divergence(moved, sampler).mean())
        self.iteration += 1
        corrections = []
        if self.teacher is not None:
            corrections = list(self.teacher.correct(new, self.iteration))
            if corrections:
                new = new.condition(corrections)
        self.policy = new
        entry = {
            "iteration": self.iteration,
            "samples": self.iteration * self.samples,
            "reward": self.mean_reward(),
            "sample_reward_mean": float(rewards.mean()),
            "sample_reward_max": float(rewards.max()),
            "eta": float(eta),
            "kl": float(kl_to_uniform(weights)),
            "policy_kl": policy_kl,
            "ess": float(effective_sample_size(weights)),
            "entropy": float(new.entropy().reshape(-1)[0]),
            "alpha": alpha,
            "alpha_covariance": beta,
            "corrections": len(corrections),
        }
        self.history.append(entry)
        return entry

    # ------------------------------------------------------------------ runs
    def run(self, iterations: int, *, checkpoint: str | os.PathLike | None = None,
            progress: bool = True, desc: str = "REPS") -> list[dict]:
        """Run until ``iterations`` iterations in total; resume from ``checkpoint`` if it exists.

        The checkpoint is rewritten after every iteration, so an interrupted run (Ctrl-C, a
        killed job) continues where it stopped with the same numbers.
        """
        if checkpoint is not None and Path(checkpoint).exists():
            self.load_state_dict(torch.load(checkpoint, weights_only=True))
        if not self.history:  # iteration 0: the initial (conditioned) policy
            self.history.append({"iteration": 0, "samples": 0, "reward": self.mean_reward(),
                                 "corrections": 0})
        bar = tqdm(total=int(iterations), initial=self.iteration, desc=desc, disable=not progress,
                   leave=False)
        try:
            while self.iteration < iterations:
                entry = self.step()
                bar.update(1)
                bar.set_postfix(reward=f"{entry['reward']:.4g}", ess=f"{entry['ess']:.0f}")
                if checkpoint is not None:
                    self.save(checkpoint)
        finally:
            bar.close()
        return self.history

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """Tensors and JSON only, so ``torch.load(..., weights_only=True)`` can open it."""
        return {
            "version": _CHECKPOINT_VERSION,
            "iteration": self.iteration,
            "mean_matrix": self.policy.mean_matrix.detach().cpu(),
            "scale_tril": self.policy._unbroadcasted_scale_tril.detach().cpu(),
            "generator": self.generator.get_state(),
            "history": json.dumps(self.history),
        }

    def load_state_dict(self, state: dict) -> None:
        if state.get("version") != _CHECKPOINT_VERSION:
            raise ValueError(f"unsupported checkpoint version {state.get('version')!r}")
        old = self.policy
        like = old.mean_matrix
        mean_matrix = state["mean_matrix"].to(like)
        if mean_matrix.shape != like.shape:
            raise ValueError(f"checkpoint's mean_matrix has shape {tuple(mean_matrix.shape)}, "
                             f"the policy {tuple(like.shape)}")
        self.policy = _refit(old, mean_matrix, scale_tril=state["scale_tril"].to(like))
        self.generator.set_state(state["generator"])
        self.iteration = int(state["iteration"])
        self.history = json.loads(state["history"])

    def save(self, path: str | os.PathLike) -> None:
        """Write the checkpoint atomically (a crash mid-write leaves the previous one)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(self.state_dict(), tmp)
        os.replace(tmp, path)

    @property
    def rewards(self) -> list[float]:
        """Reward of the mean policy before the first and after each iteration so far."""
        return [entry["reward"] for entry in self.history]

    @property
    def cumulative_samples(self) -> list[int]:
        """Episodes sampled up to each entry of :attr:`rewards`."""
        return [entry["samples"] for entry in self.history]


def _refit(old: DMPPolicy, mean_matrix, *, covariance_matrix=None, scale_tril=None) -> DMPPolicy:
    """A validated policy with new (A, Σ) and ``old``'s DMP, start state and context."""
    return DMPPolicy(old.dmp, mean_matrix, covariance_matrix, scale_tril=scale_tril, y0=old.y0,
                     yd0=old.yd0, context=old.context if old.num_features > 1 else None)
