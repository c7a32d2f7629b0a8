r"""A torchrl ``EnvBase`` around any vptorch task: one step is one whole episode.

Episodic policy search draws θ once per episode; in torchrl terms the environment takes θ as
its action, runs the episode (a batch of MuJoCo roll-outs, or a batch of pen paths) and
returns the reward with ``done = True``. The observation is the episode's context Φ (a
constant ``1`` for non-contextual tasks), drawn at reset. A torchrl user can then drive the
task with its own collectors and feed the batches to :class:`~vptorch.objectives.REPSLoss`.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from .._checks import (
    as_size,
    as_task_rewards,
    call_unmodifying,
    check_count,
    check_finite,
    check_sampled_contexts,
)
from .._torchrl import keeping_validate_args

with keeping_validate_args():
    from torchrl.data import Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase

__all__ = ["EpisodicEnv"]


class EpisodicEnv(EnvBase):
    """torchrl environment of one-step episodes: ``action`` θ (P,) → ``reward`` (1,).

    Parameters
    ----------
    task : callable
        ``task(theta (N, P)) -> rewards (N,)``, or ``task(theta, context)`` if ``contexts``.
    num_params : int
        P.
    contexts : callable, optional
        ``contexts(n, generator) -> Φ (n, F)``: drawn at every reset, observed as
        ``"context"``.
    batch_size : tuple
        Parallel episodes per step (the task evaluates them in one batch).
    dtype, device
        Of every tensor the environment makes (the task's, e.g. a GPU task's device).
    """

    def __init__(self, task: Callable, num_params: int, *, contexts: Callable | None = None,
                 num_features: int = 1, batch_size=(), dtype=torch.float64,
                 device=None) -> None:
        num_params = check_count(num_params, "num_params")
        num_features = check_count(num_features, "num_features")
        if num_features > 1 and contexts is None:
            raise ValueError(f"num_features = {num_features} needs contexts=: "
                             "contexts(n, generator) -> Φ (n, F), drawn at every reset")
        batch_size = as_size(batch_size, "batch_size")
        if 0 in batch_size:
            raise ValueError(f"batch_size must have sizes >= 1 (episodes per step), got "
                             f"{tuple(batch_size)}")
        device = torch.device("cpu" if device is None else device)
        super().__init__(batch_size=batch_size, device=device)
        self.task, self.contexts = task, contexts
        self.num_params, self.num_features, self._dtype = num_params, num_features, dtype
        self._generator = torch.Generator(device=device)
        shape = self.batch_size
        flag = {"shape": (*shape, 1), "dtype": torch.bool, "device": device}
        # is_init (True at reset): what torchrl's InitTracker would add; declaring it lets a
        # Collector run a policy module on this env without asking for that transform.
        self.observation_spec = Composite(
            context=Unbounded(shape=(*shape, self.num_features), dtype=dtype, device=device),
            is_init=Categorical(2, **flag), shape=shape, device=device)
        self.action_spec = Unbounded(shape=(*shape, self.num_params), dtype=dtype, device=device)
        self.reward_spec = Unbounded(shape=(*shape, 1), dtype=dtype, device=device)
        self.done_spec = Composite(done=Categorical(2, **flag), terminated=Categorical(2, **flag),
                                   truncated=Categorical(2, **flag), shape=shape, device=device)

    def _draw_context(self) -> torch.Tensor:
        n = max(1, self.batch_size.numel())
        like = {"dtype": self._dtype, "device": self.device}
        if self.contexts is None:
            phi = torch.ones(n, self.num_features, **like)
        else:
            phi = check_sampled_contexts(
                torch.as_tensor(self.contexts(n, self._generator), **like), n, self.num_features)
        return phi.reshape(*self.batch_size, self.num_features)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._context = self._draw_context()
        done = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return TensorDict({"context": self._context, "is_init": ~done, "done": done,
                           "terminated": done.clone(), "truncated": done.clone()},
                          batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        theta = tensordict.get("action")
        expected = (*self.batch_size, self.num_params)
        if not isinstance(theta, torch.Tensor):  # 'NoneType' object has no attribute 'shape'
            raise KeyError(f"step needs the episodes' parameters θ under 'action', of shape "
                           f"{expected}; the tensordict has {list(tensordict.keys())}")
        if tuple(theta.shape) != expected:
            raise ValueError(f"action must have shape {expected} (batch_size + (num_params,)), "
                             f"got {tuple(theta.shape)}")
        # A NaN θ would come back as the task's NaN reward, blamed on the task.
        theta = check_finite(theta.to(self._dtype).reshape(-1, self.num_params), "action")
        inputs = (theta,) if self.contexts is None else (
            theta, self._context.reshape(-1, self.num_features))
        raw = call_unmodifying(self.task, *inputs, call="the task")
        rewards = as_task_rewards(raw, theta, "the task").to(self.device)
        rewards = rewards.reshape(*self.batch_size, 1)
        done = torch.ones(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return TensorDict({"context": self._context, "is_init": ~done, "reward": rewards,
                           "done": done, "terminated": done.clone(),
                           "truncated": torch.zeros_like(done)}, batch_size=self.batch_size)

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(0 if seed is None else int(seed))
