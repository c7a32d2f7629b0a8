r"""REPS and contextual REPS as torchrl loss modules.

Both losses read a batch of N episodes (θ_i, R_i[, Φ_i]), solve the REPS dual for the sample
weights d_i (:func:`~vptorch.objectives.reps_weights`, :func:`~vptorch.objectives.creps_weights`)
and return the weighted negative log-likelihood of the trainable policy

.. math::

    \mathcal L(A, L) = -\sum_i d_i \log N(θ_i; A Φ_i, L Lᵀ)

with d detached: minimising it is the weighted maximum-likelihood M-step, whose closed form is
:func:`~vptorch.objectives.weighted_fit`. References: Peters, Mülling & Altun (2010), Relative
Entropy Policy Search; Kupcsik et al. (2013), contextual REPS.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch.distributions import kl_divergence

from .._checks import check_finite, check_positive
from .._torchrl import keeping_validate_args
from ..distributions import LinearGaussian
from ..modules import LinearGaussianModule
from . import functional as fn

with keeping_validate_args():
    from torchrl.objectives import LossModule

__all__ = ["ContextualREPSLoss", "REPSLoss"]


class REPSLoss(LossModule):
    r"""Episodic REPS: KL-bounded reweighting of episodes, then weighted maximum likelihood.

    Parameters
    ----------
    policy : LinearGaussianModule
        The trainable policy N(θ; A, Σ) (F = 1).
    epsilon : float
        Keyword-only: the KL bound ε > 0 between the reweighted and the sampling
        distribution of episodes.

    ``forward`` returns ``loss_policy`` and the detached metrics ``eta`` (the dual's
    minimiser), ``kl`` (the weights' KL to uniform: ε when the bound is active), ``ess`` (the
    weights' effective sample size) and ``policy_kl``: KL(π_current ‖ π_sampling), where
    π_sampling is the policy as it was when this batch was first seen — so over the
    optimiser steps of one M-step it tracks how far the fit has moved. Weights are computed
    once per batch.

    Examples
    --------
    >>> policy = LinearGaussianModule(49)
    >>> loss = REPSLoss(policy, epsilon=0.5)
    >>> td = TensorDict({"action": policy().sample((150,)), "reward": torch.randn(150)}, [150])
    >>> out = loss(td)
    >>> out["loss_policy"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys the loss reads; rename them with :meth:`set_keys`.

        Attributes
        ----------
        action : NestedKey
            The sampled DMP parameters θ, shape (N, P).
        reward : NestedKey
            The episodes' returns R, shape (N,) or (N, 1).
        """

        action: NestedKey = "action"
        reward: NestedKey = "reward"

    default_keys = _AcceptedKeys

    def __init__(self, policy: LinearGaussianModule, *, epsilon: float) -> None:
        if not isinstance(policy, LinearGaussianModule):
            raise TypeError(
                f"policy must be a vptorch.LinearGaussianModule, got {type(policy).__name__}"
            )
        super().__init__()
        self.policy = policy
        self.epsilon = check_positive(epsilon, "epsilon")
        self._batch = None  # (θ, R[, Φ]) of the last batch, its weights and metrics
        # The policy's (A, L) when that batch was first seen.
        self._reference: tuple[torch.Tensor, torch.Tensor] | None = None

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys :meth:`forward` reads (as :meth:`set_keys` renamed them)."""
        return [getattr(self.tensor_keys, name) for name in self._AcceptedKeys.__dataclass_fields__]

    @property
    def out_keys(self) -> list[str]:
        """The keys :meth:`forward` writes."""
        return ["loss_policy", "eta", "kl", "ess", "policy_kl"]

    def _read(self, tensordict: TensorDictBase, name: str) -> torch.Tensor:
        key = getattr(self.tensor_keys, name)
        value = tensordict.get(key, None)
        if value is None and name == "reward" and isinstance(key, str):
            value = tensordict.get(("next", key), None)  # where a Collector puts it
        if value is None:
            where = f"{key!r} or {('next', key)!r}" if name == "reward" and isinstance(
                key, str) else repr(key)
            raise KeyError(f"{type(self).__name__} needs the key {where} (its {name} key) in "
                           f"its input; rename keys with set_keys({name}=...)")
        return value.detach()

    def _episodes(self, tensordict: TensorDictBase):
        """(θ (N, P), R (N,), Φ (N, F) or None) of a batch of any shape (…,): a Collector's
        (N, 1) batch of one-step episodes reads as N episodes."""
        theta = self._read(tensordict, "action")
        rewards = self._read(tensordict, "reward")
        P = self.policy.num_params
        if theta.shape[-1:] != (P,):
            raise ValueError(f"{self.tensor_keys.action!r} must have shape (..., {P}), got "
                             f"{tuple(theta.shape)}")
        batch = theta.shape[:-1]
        if rewards.shape == batch + (1,):
            rewards = rewards.squeeze(-1)
        if rewards.shape != batch:
            raise ValueError(
                f"{self.tensor_keys.action!r} must have shape (N, P) and "
                f"{self.tensor_keys.reward!r} shape (N,), got {tuple(theta.shape)} and "
                f"{tuple(rewards.shape)}"
            )
        context = self._context(tensordict, batch)
        return theta.reshape(-1, P), rewards.reshape(-1), context

    # ------------------------------------------------------------------ hooks
    def _context(self, tensordict: TensorDictBase, batch: torch.Size) -> torch.Tensor | None:
        return None

    def _solve(self, rewards: torch.Tensor, context: torch.Tensor | None):
        weights, eta = fn.reps_weights(rewards, self.epsilon)
        return weights, {"eta": eta}

    # ------------------------------------------------------------------ forward
    def _weights(self, theta, rewards, context):
        inputs = (theta, rewards) if context is None else (theta, rewards, context)
        cached = self._batch
        if cached is not None and len(cached[0]) == len(inputs) and all(
            a.shape == b.shape and torch.equal(a, b) for a, b in zip(cached[0], inputs,
                                                                    strict=True)
        ):
            return cached[1], cached[2]
        # Once per batch (a NaN never equals the cached one): forward's loss would be NaN.
        check_finite(theta, repr(self.tensor_keys.action))
        weights, metrics = self._solve(rewards, context)
        self._batch = (tuple(t.clone() for t in inputs), weights, metrics)
        self._reference = (self.policy.mean_matrix.detach().clone(),
                           self.policy.scale_tril.detach().clone())
        return weights, metrics

    def _sampling_policy(self, context) -> LinearGaussian:
        """The policy as it was when this batch was first weighted: the one that sampled it."""
        if self._reference is None:
            raise RuntimeError("no batch has been weighted yet")  # _weights sets it first
        mean_matrix, scale_tril = self._reference
        return LinearGaussian(mean_matrix, scale_tril=scale_tril, context=context)

    def fit_(self, tensordict: TensorDictBase, *, kl_bound: float | None = None,
             covariance_kl_bound: float | None = None, **fit_options) -> TensorDictBase:
        """The M-step in closed form, in place: the policy becomes the weighted fit.

        What minimising ``loss_policy`` converges to (:func:`~vptorch.objectives.weighted_fit`
        with ``fit_options``), optionally moved only as far as a KL trust region allows
        (``kl_bound``: :func:`~vptorch.objectives.kl_bounded_update`; with
        ``covariance_kl_bound`` too: :func:`~vptorch.objectives.decoupled_kl_update`).
        Returns the batch's metrics and ``policy_kl`` of the fitted policy to the sampling one.
        """
        theta, rewards, context = self._episodes(tensordict)
        weights, metrics = self._weights(theta, rewards, context)
        mean_matrix, covariance = fn.weighted_fit(theta, weights, context, **fit_options)
        sampler = self._sampling_policy(context)
        alpha = beta = 1.0
        if covariance_kl_bound is not None:
            mean_matrix, covariance, alpha, beta = fn.decoupled_kl_update(
                sampler, mean_matrix, covariance, kl_bound, covariance_kl_bound,
                context=context)
        elif kl_bound is not None:
            mean_matrix, covariance, alpha = fn.kl_bounded_update(sampler, mean_matrix, covariance,
                                                               kl_bound, context=context)
            beta = alpha
        try:
            self.policy.set(mean_matrix=mean_matrix, covariance_matrix=covariance)
        except ValueError as err:  # the policy is left as it was
            raise ValueError(
                f"the fitted covariance is not positive definite ({theta.shape[-1]} "
                f"parameters, {theta.shape[0]} episodes, effective sample size "
                f"{float(fn.effective_sample_size(weights, validate=False)):.1f}); "
                "pass min_variance=... or shrinkage=... to fit_, or more episodes") from err
        with torch.no_grad():
            fitted = self.policy(context)
            reference = self._sampling_policy(context)
            policy_kl = kl_divergence(fitted, reference).mean()
        out = {"kl": fn.kl_to_uniform(weights, validate=False),
               "ess": fn.effective_sample_size(weights, validate=False),
               "policy_kl": policy_kl, "alpha": torch.tensor(alpha, dtype=torch.float64),
               "alpha_covariance": torch.tensor(beta, dtype=torch.float64), **metrics}
        return TensorDict({k: torch.as_tensor(v).detach() for k, v in out.items()},
                          batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The C-REPS loss of a batch of episodes: ``loss_policy`` and the metrics of
        :attr:`out_keys`, with the baseline's parameters ``v``."""
        theta, rewards, context = self._episodes(tensordict)
        weights, metrics = self._weights(theta, rewards, context)
        pi = self.policy(context)
        log_prob = pi.log_prob(theta.to(pi.loc.dtype))
        loss = -(weights.detach().to(log_prob.dtype) * log_prob).sum()
        reference = self._sampling_policy(context)
        with torch.no_grad():
            policy_kl = kl_divergence(pi, reference).mean()
        out = {
            "loss_policy": loss,
            "kl": fn.kl_to_uniform(weights, validate=False),
            "ess": fn.effective_sample_size(weights, validate=False),
            "policy_kl": policy_kl,
            **metrics,
        }
        return TensorDict({k: v.detach() if k != "loss_policy" else v for k, v in out.items()},
                          batch_size=[])


class ContextualREPSLoss(REPSLoss):
    r"""Contextual REPS: episodes reweighted against a context baseline vᵀΦ, then weighted
    linear regression of θ on Φ (the mean A Φ) and the weighted residual covariance.

    Parameters
    ----------
    policy : LinearGaussianModule
        The trainable policy N(θ; A Φ, Σ) with F features.
    epsilon : float
        Keyword-only: the KL bound ε > 0.

    Besides :class:`REPSLoss`'s metrics, the output has ``v`` (F,), the baseline's
    coefficients; ``policy_kl`` is averaged over the batch's contexts.
    """

    @property
    def out_keys(self) -> list[str]:
        """REPS's keys and ``v``, the value baseline's parameters."""
        return [*super().out_keys, "v"]

    @dataclass
    class _AcceptedKeys(REPSLoss._AcceptedKeys):
        """:class:`REPSLoss`'s keys and one more; rename them with :meth:`set_keys`.

        Attributes
        ----------
        context : NestedKey
            The episodes' context features Φ, shape (N, F).
        """

        context: NestedKey = "context"

    default_keys = _AcceptedKeys

    def _context(self, tensordict: TensorDictBase, batch: torch.Size) -> torch.Tensor:
        context = self._read(tensordict, "context")
        F = self.policy.num_features
        if context.shape != batch + (F,):
            raise ValueError(
                f"{self.tensor_keys.context!r} must have shape (N, {F}), got "
                f"{tuple(context.shape)}"
            )
        return context.reshape(-1, F)

    def _solve(self, rewards, context):
        weights, eta, v = fn.creps_weights(rewards, context, self.epsilon)
        return weights, {"eta": eta, "v": v}
