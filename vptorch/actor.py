r"""A :class:`~vptorch.LinearGaussianModule` as a torchrl actor (a ``TensorDictModule``).

Reads ``"context"`` Φ (…, F), writes ``"action"`` θ ~ N(A Φ, Σ) (…, P) and, if asked,
``"sample_log_prob"``. It samples from the module's own distribution, so updating the module
(an M-step, :meth:`~vptorch.objectives.REPSLoss.fit_`) updates the actor a ``Collector``
runs. Its optional generator makes the samples reproducible without the global RNG: with
the same seed it draws exactly what :class:`~vptorch.PolicySearch` draws.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ._checks import check_generator
from ._torchrl import keeping_validate_args

__all__ = ["LinearGaussianActor"]


class LinearGaussianActor(TensorDictModuleBase):
    """θ ~ π(· | Φ) for every entry of a tensordict batch.

    Parameters
    ----------
    policy : LinearGaussianModule
    generator : torch.Generator, optional
        Source of the samples (default: torch's global RNG).
    context_key, action_key : NestedKey
        Where Φ is read and θ written.
    log_prob_key : NestedKey, optional
        Also write log π(θ | Φ) there (e.g. ``"sample_log_prob"``).
    """

    def __init__(self, policy, *, generator: torch.Generator | None = None,
                 context_key="context", action_key="action", log_prob_key=None) -> None:
        super().__init__()
        self.policy = policy
        self.generator = check_generator(generator)
        self.context_key, self.action_key, self.log_prob_key = context_key, action_key, \
            log_prob_key
        self.in_keys = [context_key]
        self.out_keys = [action_key] + ([log_prob_key] if log_prob_key is not None else [])

    @property
    def spec(self):
        """What the actor writes: a Collector reads it instead of calling the actor once to
        find out, which would draw a sample and shift the random stream."""
        with keeping_validate_args():
            from torchrl.data import Composite, Unbounded

        like = {"dtype": self.policy.mean_matrix.dtype,
                "device": self.policy.mean_matrix.device}
        specs = {self.action_key: Unbounded(shape=(self.policy.num_params,), **like)}
        if self.log_prob_key is not None:
            specs[self.log_prob_key] = Unbounded(shape=(), **like)
        return Composite(specs)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Draw θ ~ π(· | Φ) for the context features in ``tensordict`` and write it (and its
        log-density, if asked for) under the out keys."""
        context = tensordict.get(self.context_key, None)
        if context is None:
            raise KeyError(f"the actor reads {self.context_key!r} (context features Φ, shape "
                           f"(..., {self.policy.num_features})); the env observes it")
        mean_matrix = self.policy.mean_matrix
        pi = self.policy(context.to(mean_matrix))
        theta = pi.sample(generator=self.generator)
        tensordict.set(self.action_key, theta)
        if self.log_prob_key is not None:
            tensordict.set(self.log_prob_key, pi.log_prob(theta))
        return tensordict
