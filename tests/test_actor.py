"""The policy as a torchrl actor in torchrl's Collector, and the loss modules' one-line M-step.

Real torchrl (Collector, check_env_specs, CSVLogger), no mocks."""

import warnings

import numpy as np
import pytest
import torch
from conftest import assert_sample_moments
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from vptorch import LinearGaussianModule
from vptorch.envs import EpisodicEnv
from vptorch.objectives import (
    ContextualREPSLoss,
    REPSLoss,
    creps_weights,
    decoupled_kl_update,
    kl_bounded_update,
    reps_weights,
    weighted_fit,
)

TARGET = torch.linspace(-1, 1, 6, dtype=torch.float64)


def quadratic(theta, context=None):
    target = TARGET if context is None else context[:, :1] * TARGET
    return -(theta - target).pow(2).sum(-1)


def contexts(n, generator):
    return torch.cat([torch.rand(n, 1, generator=generator, dtype=torch.float64) + 0.5,
                      torch.ones(n, 1, dtype=torch.float64)], 1)


def contextual_policy():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(6, 6))
    return LinearGaussianModule(6, 2, mean_matrix=torch.tensor(rng.normal(size=(6, 2))),
                                covariance_matrix=torch.tensor(X @ X.T / 6) + torch.eye(6))


def test_the_actor_samples_the_policy_at_each_context_and_reports_log_probs():
    policy = contextual_policy()
    actor = policy.as_actor(generator=torch.Generator().manual_seed(0),
                            log_prob_key="sample_log_prob")
    phi = torch.tensor([0.7, 1.0], dtype=torch.float64)
    td = TensorDict({"context": phi.expand(20_000, 2)}, [20_000])
    out = actor(td)
    pi = policy(phi)
    assert_sample_moments(out["action"], pi.mean, pi.covariance_matrix)
    torch.testing.assert_close(out["sample_log_prob"], pi.log_prob(out["action"]))
    with pytest.raises(KeyError, match="context"):
        actor(TensorDict({}, []))


def test_the_env_runs_in_a_collector_without_glue_or_warnings():
    env = EpisodicEnv(quadratic, 6, contexts=contexts, num_features=2, batch_size=(8,))
    check_env_specs(env)
    policy = contextual_policy()
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)  # e.g. "missing InitTracker"
        collector = Collector(env, policy.as_actor(), frames_per_batch=8, total_frames=16)
        batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].shape == (8, 1)
    batch = batches[0]
    rewards = quadratic(batch["action"].reshape(-1, 6), batch["context"].reshape(-1, 2))
    torch.testing.assert_close(batch["next", "reward"].reshape(-1), rewards)
    assert batch["is_init"].all() and batch["next", "done"].all()


def test_fit_is_the_closed_form_m_step_and_the_collector_samples_the_updated_policy():
    env = EpisodicEnv(quadratic, 6, batch_size=(50,))
    policy = LinearGaussianModule(6, covariance_matrix=torch.eye(6, dtype=torch.float64))
    generator = torch.Generator().manual_seed(1)
    actor = policy.as_actor(generator=generator)
    loss = REPSLoss(policy, epsilon=0.5)
    collector = Collector(env, actor, frames_per_batch=50, total_frames=100, use_buffers=False)
    batches = iter(collector)
    batch = next(batches)
    theta, rewards = batch["action"].reshape(50, 6), batch["next", "reward"].reshape(50)
    weights, eta = reps_weights(rewards, 0.5)
    A, S = weighted_fit(theta, weights, min_variance=1e-6)
    out = loss.fit_(batch, min_variance=1e-6)  # the one line
    torch.testing.assert_close(policy.mean_matrix.detach(), A, rtol=0, atol=0)
    torch.testing.assert_close(policy().covariance_matrix, S, rtol=1e-12, atol=1e-12)
    assert out["eta"].item() == eta.item() and abs(out["kl"].item() - 0.5) < 1e-8
    assert out["policy_kl"].item() > 0
    # The collector's actor is the updated policy: its next batch is the fit's sample.
    state = generator.get_state()
    with torch.no_grad():  # as the collector runs the actor: the exact fitted factor
        expected = policy().sample((50,), generator=torch.Generator().set_state(state))
    torch.testing.assert_close(next(batches)["action"].reshape(50, 6), expected, rtol=0, atol=0)
    collector.shutdown()


@pytest.mark.parametrize("bounds", [{"kl_bound": 0.05},
                                    {"kl_bound": 0.05, "covariance_kl_bound": 0.02}])
def test_fit_reaches_the_trust_regions_of_the_m_step(bounds):
    policy = contextual_policy()
    loss = ContextualREPSLoss(policy, epsilon=0.5)
    generator = torch.Generator().manual_seed(2)
    context = contexts(80, generator)
    with torch.no_grad():
        sampler = policy(context)
    theta = sampler.sample(generator=generator)
    batch = TensorDict({"action": theta, "reward": quadratic(theta, context),
                        "context": context}, [80])
    weights, _, _ = creps_weights(batch["reward"], context, 0.5)
    A, S = weighted_fit(theta, weights, context, min_variance=1e-6)
    if "covariance_kl_bound" in bounds:
        A_ref, S_ref, alpha, beta = decoupled_kl_update(sampler, A, S, 0.05, 0.02,
                                                        context=context)
    else:
        A_ref, S_ref, alpha = kl_bounded_update(sampler, A, S, 0.05, context=context)
        beta = alpha
    out = loss.fit_(batch, min_variance=1e-6, **bounds)
    torch.testing.assert_close(policy.mean_matrix.detach(), A_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(policy(context).covariance_matrix[0], S_ref, rtol=1e-10,
                               atol=1e-12)
    assert out["alpha"].item() == alpha < 1 and out["alpha_covariance"].item() == beta
    assert out["policy_kl"].item() <= sum(bounds.values()) + 1e-6


def test_the_loss_reads_a_collector_batch_of_any_shape():
    policy = LinearGaussianModule(6)
    theta = policy().sample((12,))
    flat = TensorDict({"action": theta, "reward": quadratic(theta)}, [12])
    nested = TensorDict({"action": theta.reshape(12, 1, 6),
                         "next": {"reward": quadratic(theta).reshape(12, 1, 1)}}, [12, 1])
    torch.testing.assert_close(REPSLoss(policy, epsilon=0.5)(nested)["loss_policy"],
                               REPSLoss(policy, epsilon=0.5)(flat)["loss_policy"])


def test_batched_episodic_envs_pass_torchrls_checks():
    from torchrl.envs import SerialEnv

    env = SerialEnv(2, lambda: EpisodicEnv(quadratic, 6, batch_size=(3,)))
    check_env_specs(env)
    td = env.reset()
    td["action"] = torch.zeros(2, 3, 6, dtype=torch.float64)
    rewards = env.step(td)["next", "reward"]
    torch.testing.assert_close(rewards, quadratic(torch.zeros(6, 6)).reshape(2, 3, 1))
    env.close()



VALIDATION_PROBE = """
import torch
{before}
{entry}
try:
    torch.distributions.Normal(0.0, -1.0)  # invalid: a negative scale
except ValueError:
    print("checked", end="")
else:
    print("unchecked", end="")
"""


def test_vptorchs_imports_of_torchrl_keep_the_users_distribution_checks():
    """Importing torchrl.data turns torch.distributions' checks off process-wide (torchrl
    0.15, the pinned range); through vptorch's lazy imports a program keeps its setting, on
    or off. Fresh interpreters (this one has torchrl loaded), all started at once."""
    import subprocess
    import sys

    off = "torch.distributions.Distribution.set_default_validate_args(False)"
    cases = {
        ("", "from vptorch.objectives import REPSLoss"): "checked",
        ("", "from vptorch.envs import EpisodicEnv"): "checked",
        ("", "from vptorch import LinearGaussianModule; "
             "LinearGaussianModule(3).as_actor().spec"): "checked",
        (off, "from vptorch.objectives import REPSLoss"): "unchecked",
    }
    runs = {case: subprocess.Popen([sys.executable, "-c", VALIDATION_PROBE.format(
        before=case[0], entry=case[1])], stdout=subprocess.PIPE, text=True)
        for case in cases}
    found = {case: run.communicate()[0] for case, run in runs.items()}
    assert found == cases
