"""Algorithm 1: convergence on known problems, teachers, reproducibility, checkpoints."""

import numpy as np
import pytest
import torch

from vptorch import DMP, DMPPolicy, PolicySearch, ScheduledTeacher, SimulatedTeacher, ViaPoint

DMP7 = DMP(7, 6)  # the insertion task's size: P = 49
TARGET = torch.linspace(-1, 1, DMP7.num_params)


def quadratic(theta):
    return -(theta - TARGET).pow(2).sum(-1)


def prior7(variance=1.0):
    return DMPPolicy.from_prior(DMP7, goal_variance=variance, weight_variance=variance,
                                y0=torch.zeros(7))


def test_reps_on_a_49_dim_quadratic_improves_monotonically_in_expectation():
    curves = []
    for seed in range(4):
        search = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, seed=seed)
        search.run(30, progress=False)
        curves.append(search.rewards)
    mean = np.mean(curves, 0)
    # Plain REPS triples the reward (≈ -17 → ≈ -5) and then stalls: the fitted Gaussian
    # shrinks faster than the mean moves; test_kl_bounded_m_step_* shows the remedy.
    assert mean[-1] > mean[0] / 3
    checkpoints = mean[::5]
    assert np.all(np.diff(checkpoints) > 0)


def test_kl_bounded_m_step_limits_the_policy_step_and_helps():
    plain = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, seed=0)
    bounded = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, kl_bound=1.0, seed=0)
    plain.run(20, progress=False)
    bounded.run(20, progress=False)
    assert max(e["policy_kl"] for e in plain.history[1:]) > 5.0  # the fit jumps far
    assert max(e["policy_kl"] for e in bounded.history[1:]) <= 1.0 + 1e-6
    assert bounded.rewards[-1] > plain.rewards[-1]


def test_decoupled_bounds_keep_each_part_and_beat_the_single_bound():
    joint = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, kl_bound=1.0, seed=0)
    decoupled = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, kl_bound=1.0,
                             covariance_kl_bound=0.5, seed=0)
    joint.run(20, progress=False)
    decoupled.run(20, progress=False)
    # The total KL is at most the sum of the parts' bounds; the covariance's bound binds.
    assert max(e["policy_kl"] for e in decoupled.history[1:]) <= 1.5 + 1e-6
    assert any(e["alpha_covariance"] < 1 for e in decoupled.history[1:])
    assert all(e["alpha"] == e["alpha_covariance"] for e in joint.history[1:])
    # The single bound is spent on shrinking Σ; apart, the mean travels (measured: -3.3 → -0.9).
    assert decoupled.rewards[-1] > joint.rewards[-1] / 2  # at least halves the error
    with pytest.raises(ValueError, match="covariance_kl_bound"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, covariance_kl_bound=-1.0)


def contextual_sphere():
    """bolero's contextual sphere: the optimum θ*(s) = W (s, 1) is linear in the context."""
    rng = np.random.default_rng(0)
    P, F = 6, 3
    W = torch.tensor(rng.normal(size=(P, F)))

    def task(theta, context):
        return -(theta - context @ W.T).pow(2).sum(-1)

    def contexts(n, generator):
        s = torch.rand(n, F - 1, generator=generator, dtype=torch.float64) * 2 - 1
        return torch.cat([s, torch.ones(n, 1, dtype=torch.float64)], 1)

    return W, task, contexts


def test_contextual_reps_learns_a_linear_policy():
    W, task, contexts = contextual_sphere()
    dmp = DMP(2, 2)  # P = 6
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(2),
                                 num_features=3, context=torch.tensor([0.0, 0.0, 1.0]))
    search = PolicySearch(prior, task, samples=100, epsilon=0.5, contexts=contexts,
                          evaluation_contexts=64, seed=0)
    search.run(25, progress=False)
    assert search.rewards[-1] > 0.2 * search.rewards[0]
    error = (search.policy.mean_matrix - W).abs().max()
    assert error < 0.5 * W.abs().max()


def test_slope_prior_holds_the_context_columns_at_the_sampling_policy():
    W, task, contexts = contextual_sphere()
    dmp = DMP(2, 2)
    prior = DMPPolicy(dmp, torch.tensor(np.random.default_rng(3).normal(size=(6, 3))),
                      torch.eye(6, dtype=torch.float64), y0=torch.zeros(2),
                      context=torch.tensor([0.0, 0.0, 1.0]))

    def search(episodes):
        s = PolicySearch(prior, task, samples=100, epsilon=0.5, contexts=contexts, seed=0,
                         fit_options={"prior_episodes": episodes})
        s.step()
        return s.policy.mean_matrix

    held, free = search(1e12), search(0.0)
    torch.testing.assert_close(held[:, :-1], prior.mean_matrix[:, :-1], atol=1e-8, rtol=0)
    assert (free[:, :-1] - prior.mean_matrix[:, :-1]).abs().max() > 0.1
    assert (held[:, -1] - prior.mean_matrix[:, -1]).abs().max() > 0.1  # the constant moves


def path_task(dmp, times, reference):
    """Reward: minus the squared distance of the path to a reference, a smooth tracking task."""
    def task(theta):
        y = dmp.positions(theta, times, torch.zeros(dmp.num_dofs))
        return -(y - reference).pow(2).sum((-1, -2))
    return task


def reference_path(times):
    return torch.stack([torch.sin(2 * np.pi * times), 1 - torch.cos(2 * np.pi * times)], -1)


def test_scheduled_teacher_jump_when_via_points_arrive():
    dmp = DMP(2, 15)
    times = dmp.time_grid(60)
    ref = reference_path(times)
    task = path_task(dmp, times, ref)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    index = np.linspace(5, 59, 8).astype(int)
    vias = [ViaPoint(float(times[i]), ref[i], 1e-4) for i in index]
    teacher = ScheduledTeacher({3: vias[1::2]})
    search = PolicySearch(prior, task, samples=60, epsilon=0.5, via_points=vias[0::2],
                          teacher=teacher, seed=0)
    search.run(6, progress=False)
    gains = np.diff(search.rewards)
    assert search.history[3]["corrections"] == 4
    assert gains[2] == gains.max() and gains[2] > 0  # the jump is at iteration 3


def test_simulated_teacher_corrects_the_worst_deviation():
    dmp = DMP(2, 15)
    times = dmp.time_grid(60)
    ref = reference_path(times)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    policy = prior.condition([ViaPoint(0.5, ref[30], 1e-4)])
    teacher = SimulatedTeacher(times, ref, variance=1e-4, threshold=0.05, max_corrections=5)
    before = teacher.deviation(policy)
    corrections = teacher.correct(policy, 1)
    assert 1 <= len(corrections) <= 5
    assert corrections[0].time == pytest.approx(float(times[before.argmax()]))
    after = teacher.deviation(policy.condition(corrections))
    assert after.max() < before.max()
    assert SimulatedTeacher(times, ref, variance=1e-4, threshold=1e9).correct(policy, 1) == []


def test_same_seed_same_numbers_and_resume_equals_uninterrupted(tmp_path):
    def make():
        return PolicySearch(prior7(), quadratic, samples=60, epsilon=0.5, seed=7)

    full = make()
    full.run(6, progress=False)
    again = make()
    again.run(6, progress=False)
    assert again.history == full.history

    path = tmp_path / "run.pt"
    first = make()
    first.run(3, checkpoint=path, progress=False)
    state = torch.load(path, weights_only=True)  # tensors and JSON only
    assert state["iteration"] == 3
    resumed = make()  # a fresh process would build the same search, then resume
    resumed.run(6, checkpoint=path, progress=False)
    assert resumed.history == full.history
    torch.testing.assert_close(resumed.policy.mean, full.policy.mean, rtol=0, atol=0)
    other = PolicySearch(prior7(), quadratic, samples=60, epsilon=0.5, seed=8)
    other.run(6, progress=False)
    assert other.history != full.history


def test_bad_tasks_and_options():
    with pytest.raises(ValueError, match="non-finite"):
        PolicySearch(prior7(), lambda th: th[:, 0] * float("nan"), samples=10,
                     epsilon=0.5).run(1, progress=False)
    with pytest.raises(ValueError, match="shape"):
        PolicySearch(prior7(), lambda th: th, samples=10, epsilon=0.5).run(1, progress=False)
    with pytest.raises(ValueError, match="samples"):
        PolicySearch(prior7(), quadratic, samples=1, epsilon=0.5)
    with pytest.raises(ValueError, match="min_variance"):  # 20 samples, 49 parameters
        PolicySearch(prior7(), quadratic, samples=20, epsilon=0.5).run(1, progress=False)
    PolicySearch(prior7(), quadratic, samples=20, epsilon=0.5,
                 fit_options={"min_variance": 1e-6}).run(1, progress=False)
    with pytest.raises(ValueError, match="epsilon"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.0)
    with pytest.raises(TypeError, match="teacher"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, teacher=object())
    with pytest.raises(ValueError, match="schedule"):
        ScheduledTeacher({0: []})
