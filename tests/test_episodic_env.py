"""The torchrl adapter, checked with torchrl's own check_env_specs on the real tasks."""

import numpy as np
import torch
from torchrl.envs.utils import check_env_specs

from vptorch import LinearGaussianModule
from vptorch.envs import LetterTask
from vptorch.envs.episodic import EpisodicEnv
from vptorch.envs.insertion import InsertionTask
from vptorch.objectives import REPSLoss


def test_insertion_env_specs_and_rewards():
    task = InsertionTask(duration=0.3)
    env = EpisodicEnv(task, task.num_params, batch_size=(4,))
    check_env_specs(env)
    theta = torch.zeros(4, task.num_params, dtype=torch.float64)
    theta.view(4, 7, -1)[:, :, 0] = task.y0
    env.reset()
    out = env.step(env.reset().set("action", theta))
    torch.testing.assert_close(out["next", "reward"][:, 0], task(theta))
    assert out["next", "done"].all()


def test_contextual_letters_env_feeds_the_reps_loss():
    task = LetterTask(contextual=True, num_steps=100)
    env = EpisodicEnv(task, task.dmp.num_params, contexts=task.sample_contexts, num_features=5,
                      batch_size=(6,))
    env.set_seed(0)
    check_env_specs(env)
    policy = LinearGaussianModule(task.dmp.num_params, covariance_matrix=torch.eye(
        task.dmp.num_params) * 100)
    td = env.reset()
    td["action"] = policy().sample((6,))
    out = env.step(td)
    assert out["next", "reward"].shape == (6, 1) and torch.isfinite(out["next", "reward"]).all()
    loss = REPSLoss(policy, epsilon=0.5)
    loss.set_keys(reward=("next", "reward"))
    assert torch.isfinite(loss(out)["loss_policy"])


def test_the_seed_sets_the_contexts_drawn():
    """set_seed(s) replays the contexts of s, and another seed draws others."""
    task = LetterTask(contextual=True, num_steps=50)
    env = EpisodicEnv(task, task.dmp.num_params, contexts=task.sample_contexts, num_features=5,
                      batch_size=(4,))

    def contexts(seed):
        env.set_seed(seed)
        return env.reset()["context"]

    first = contexts(1)
    assert torch.equal(contexts(1), first)
    assert not torch.equal(contexts(2), first)
    # The reference: the sampler itself, from a generator seeded alike.
    np.testing.assert_array_equal(
        first.numpy(), task.sample_contexts(4, torch.Generator().manual_seed(1)).numpy())


def test_bad_settings_tasks_and_context_samplers_are_named():
    """Each gave a raw reshape error or passed NaN rewards to torchrl without a word."""
    import pytest

    task = LetterTask(contextual=True, num_steps=50)
    P = task.dmp.num_params
    with pytest.raises(ValueError, match="num_params must be an integer >= 1"):
        EpisodicEnv(task, 0)
    with pytest.raises(ValueError, match="num_features = 5 needs contexts="):
        EpisodicEnv(task, P, num_features=5)
    for size in ((-1,), (0,), (2, 0)):  # a raw torch error at the first reset, or at once
        with pytest.raises(ValueError, match=r"batch_size must have (non-negative )?sizes"):
            EpisodicEnv(task, P, batch_size=size)
    with pytest.raises(TypeError, match=r"batch_size must be a sequence of ints"):
        EpisodicEnv(task, P, batch_size=5)
    theta = torch.zeros(3, P, dtype=torch.float64)
    clamping = EpisodicEnv(lambda th: th.clamp_(0, 1).sum(-1), P, batch_size=(3,))
    with pytest.raises(ValueError, match="the task modified its input in place"):
        clamping.step(clamping.reset().set("action", theta + 2))
    for contexts, match in ((lambda n, g: torch.ones(n, 4), r"shape \(3, 5\), got \(3, 4\)"),
                            (lambda n, g: torch.full((n, 5), float("nan")), "must be finite"),
                            (lambda n, g: 2 * torch.ones(n, 5), "last column is the constant 1")):
        env = EpisodicEnv(task, P, contexts=contexts, num_features=5, batch_size=(3,))
        with pytest.raises(ValueError, match=match):
            env.reset()
    for bad, match in ((lambda th: th[:, :2].sum(-1, keepdim=True).repeat(1, 2),
                        r"rewards of shape \(3,\) .* got \(3, 2\)"),
                       (lambda th: torch.full((th.shape[0],), float("nan")),
                        "the task's rewards must be finite")):
        env = EpisodicEnv(bad, P, batch_size=(3,))
        with pytest.raises(ValueError, match=match):
            env.step(env.reset().set("action", theta))
    # An action of the wrong shape was torch's "shape '[-1, 3]' is invalid"; a NaN one came
    # back as "the task's rewards must be finite", blaming the task.
    env = EpisodicEnv(lambda th: -(th**2).sum(-1), 3, batch_size=(2,))
    for action, match in ((torch.zeros(2, 4), r"action must have shape \(2, 3\) \(batch_size "
                                              r"\+ \(num_params,\)\), got \(2, 4\)"),
                          (torch.full((2, 3), float("nan")), "action must be finite")):
        with pytest.raises(ValueError, match=match):
            env.step(env.reset().set("action", action))
    # No action at all was "'NoneType' object has no attribute 'shape'"; a task returning
    # no tensor torch's "new(): invalid data type 'str'".
    with pytest.raises(KeyError, match=r"step needs the episodes' parameters θ under "
                                       r"'action', of shape \(2, 3\); the tensordict has"):
        env.step(env.reset().set("act", torch.zeros(2, 3)))
    for raw in (None, "high"):
        env = EpisodicEnv(lambda th, raw=raw: raw, 3, batch_size=(2,))
        with pytest.raises(TypeError, match=rf"the task must return rewards of shape \(2,\), "
                                            rf"got {type(raw).__name__}"):
            env.step(env.reset().set("action", torch.zeros(2, 3)))


def test_a_scale_tril_set_on_the_module_is_checked_as_the_distributions_is():
    """LinearGaussianModule.set kept only the lower part of an upper-triangular factor
    (Σ = I for U = triu(ones)), and took covariance_matrix and scale_tril together."""
    import pytest

    module = LinearGaussianModule(3)
    with pytest.raises(ValueError, match="scale_tril must be lower triangular"):
        module.set(scale_tril=torch.triu(torch.ones(3, 3, dtype=torch.float64)))
    with pytest.raises(ValueError, match="give covariance_matrix or scale_tril, not both"):
        module.set(covariance_matrix=torch.eye(3), scale_tril=torch.eye(3))
    with pytest.raises(ValueError, match="scale_tril must have a strictly positive diagonal"):
        module.set(scale_tril=-torch.eye(3))
    with pytest.raises(ValueError, match="scale_tril must be finite"):
        module.set(scale_tril=torch.full((3, 3), float("nan")).tril())
    torch.testing.assert_close(module.scale_tril, torch.eye(3, dtype=torch.float64),
                               rtol=0, atol=0)  # every refusal left it as it was
    L = torch.tensor([[2.0, 0, 0], [0.5, 1.0, 0], [-0.3, 0.2, 0.7]], dtype=torch.float64)
    module.set(scale_tril=L)
    torch.testing.assert_close(module().covariance_matrix, L @ L.T, rtol=1e-15, atol=0)
