"""Pluggable policy-search methods: REPS as before to the last digit, PI^BB against its
formulas in NumPy, CMA-ES against pycma driven by hand, via-points and corrections with every
method, checkpoints that resume."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from vptorch import (
    CMAES,
    CREPS,
    DMP,
    PIBB,
    REPS,
    DMPPolicy,
    PolicySearch,
    ScheduledTeacher,
    ViaPoint,
)
from vptorch.objectives import creps_weights

cma = pytest.importorskip("cma")
REFERENCE = Path(__file__).resolve().parents[1] / "results" / "reference"


def small_problem():
    dmp = DMP(2, 5)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.zeros(2))
    times = dmp.time_grid(30)
    target = torch.stack([torch.sin(3 * times), times], -1)

    def task(theta):
        return -(dmp.positions(theta, times, prior.y0) - target).pow(2).sum((-1, -2))

    keyframes = [ViaPoint(float(times[i]), target[i], 1e-3) for i in (9, 19, 29)]
    return prior, task, keyframes


def test_default_equals_explicit_reps_to_the_last_digit():
    prior, task, keyframes = small_problem()
    kwargs = {"samples": 30, "via_points": keyframes[:1], "seed": 5,
              "fit_options": {"min_variance": 1e-8}}
    a = PolicySearch(prior, task, epsilon=0.7, kl_bound=2.0, **kwargs)
    b = PolicySearch(prior, task, method=REPS(0.7, kl_bound=2.0,
                                              fit_options={"min_variance": 1e-8}), **kwargs)
    a.run(4, progress=False)
    b.run(4, progress=False)
    assert a.rewards == b.rewards
    assert torch.equal(a.policy.mean_matrix, b.policy.mean_matrix)
    assert torch.equal(a.policy.scale_tril, b.policy.scale_tril)


def test_reps_reproduces_a_stored_reference_run():
    """The first trial of insertion_joint_seeds300.json (train/insertion.py --via-point joint),
    with method=REPS(...) given explicitly."""
    from vptorch.envs.insertion import InsertionTask

    stored = json.loads((REFERENCE / "insertion_joint_seeds300.json").read_text())
    config = stored["config"]
    torch.set_num_threads(1)
    task = InsertionTask(threads=2)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=config["goal_variance"],
                                 weight_variance=config["weight_variance"], y0=task.y0)
    via = ViaPoint(config["via_time"], task.hole_via_point_configuration(config["via_height"]),
                   config["via_variance"])
    search = PolicySearch(prior, task, samples=config["samples"], via_points=[via],
                          method=REPS(config["epsilon"],
                                      fit_options={"min_variance": config["min_variance"]}),
                          seed=config["seed"])
    search.run(config["iterations"], progress=False)
    expected = stored["methods"]["via_points"]["rewards"][0]
    if search.rewards != expected:
        # Only where the arithmetic is not the reference machine's (MKL picks its kernels
        # by CPU): the prior's roll-out differs in its last digits (8e-15 on an AMD EPYC),
        # the contacts amplify them, and the run must still end where the stored one does:
        # within 2 cm of the goal (reward in cm^2). The explicit method equals the default
        # path to the last digit on any machine (test_default_equals_explicit_reps_...).
        assert search.rewards[0] == pytest.approx(expected[0], rel=1e-12)
        assert len(search.rewards) == len(expected)
        assert search.rewards[-1] > -4.0


def test_a_failed_fit_reports_the_effective_sample_size_of_its_weights_normalised():
    """A mixture's component is fitted on its share of the episodes, which does not sum to
    1: the message reported 1 / Σ w², the ESS divided by the share's square (1.33 for
    three episodes of weight 0.5 each, against their ESS of 3)."""
    prior = DMPPolicy.from_prior(DMP(2, 5), goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.zeros(2, dtype=torch.float64))
    theta = prior.sample((3,), generator=torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match=r"12 parameters, effective sample size 3\.0\)"):
        REPS(1.0).fit(prior, theta, torch.full((3,), 0.5, dtype=torch.float64))


def test_pibb_update_matches_its_formulas_in_numpy():
    prior, task, _ = small_problem()
    g = torch.Generator().manual_seed(1)
    theta = prior.sample((25,), generator=g)
    rewards = task(theta)
    method = PIBB(eliteness=10.0, learning_rate=0.5, min_variance=0.0)
    new = method.update(prior, theta, rewards)
    th, cost = theta.numpy(), -rewards.numpy()
    s = np.exp(-10.0 * (cost - cost.min()) / (cost.max() - cost.min()))
    w = s / s.sum()
    mean = w @ th
    d = th - prior.loc.numpy()
    cov = 0.5 * prior.covariance_matrix.numpy() + 0.5 * (d.T * w) @ d
    np.testing.assert_allclose(new.loc.numpy(), mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(new.covariance_matrix.numpy(), cov, rtol=1e-10, atol=1e-10)
    # The floor lifts only the variances below it, to it, and leaves the rest of Σ.
    floor = float(np.median(np.diag(cov)))
    floored = PIBB(eliteness=10.0, learning_rate=0.5, min_variance=floor).update(
        prior, theta, rewards).covariance_matrix.numpy()
    expected = cov + np.diag(np.maximum(floor - np.diag(cov), 0.0))
    np.testing.assert_allclose(floored, expected, rtol=1e-10, atol=1e-10)
    assert (np.diag(cov) < floor).any() and (np.diag(cov) > floor).any()


def test_pibb_with_a_zero_learning_rate_moves_the_mean_and_holds_the_exploration():
    """λ = 0: the mean is PI^BB's weighted average (its formula in NumPy), the covariance the
    policy's own, to its symmetrisation and Cholesky factor's rounding."""
    prior, task, _ = small_problem()
    theta = prior.sample((25,), generator=torch.Generator().manual_seed(1))
    rewards = task(theta)
    new = PIBB(eliteness=10.0, learning_rate=0.0, min_variance=0.0).update(prior, theta,
                                                                           rewards)
    cost = -rewards.numpy()
    s = np.exp(-10.0 * (cost - cost.min()) / (cost.max() - cost.min()))
    np.testing.assert_allclose(new.loc.numpy(), s @ theta.numpy() / s.sum(), rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(new.covariance_matrix.numpy(), prior.covariance_matrix.numpy(),
                               rtol=1e-12, atol=1e-12)
    assert not np.allclose(new.loc.numpy(), prior.loc.numpy())
    # Held means Σ itself, not (1 − 0) Σ + 0 · S: a scatter that overflows (θ of order 1e160)
    # would make that NaN. The mean still moves, to the episodes' weighted average.
    far = theta * 1e160
    held = PIBB(learning_rate=0.0, min_variance=0.0).update(prior, far, rewards)
    np.testing.assert_allclose(held.covariance_matrix.numpy(), prior.covariance_matrix.numpy(),
                               rtol=1e-12, atol=1e-12)
    assert torch.isfinite(held.loc).all() and held.loc.abs().max() > 1e150


def test_pibb_on_equal_rewards_weighs_every_episode_alike():
    """No spread to normalise by: 0 / 0 gave NaN weights. Every episode is as good, so the
    weights are uniform (its formulas in NumPy, as above)."""
    prior, _, _ = small_problem()
    theta = prior.sample((25,), generator=torch.Generator().manual_seed(1))
    method = PIBB(learning_rate=0.5, min_variance=0.0)
    new = method.update(prior, theta, torch.full((25,), -3.0))
    th = theta.numpy()
    d = th - prior.loc.numpy()
    cov = 0.5 * prior.covariance_matrix.numpy() + 0.5 * d.T @ d / 25
    np.testing.assert_allclose(new.loc.numpy(), th.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(new.covariance_matrix.numpy(), cov, rtol=1e-10, atol=1e-10)


def test_pibb_takes_rewards_whose_span_overflows():
    """Finite rewards between −1.7e308 and 1.7e308 met "covariance not positive definite
    (effective sample size nan)": PI^BB's normalised costs are scale-free, so the update is
    the one of the rewards divided by 1.7e308 (its formulas in NumPy, as above)."""
    prior, _, _ = small_problem()
    theta = prior.sample((25,), generator=torch.Generator().manual_seed(1))
    unit = np.random.default_rng(2).uniform(-1, 1, size=25)
    unit[:2] = [-1.0, 1.0]
    new = PIBB(min_variance=0.0).update(prior, theta, torch.tensor(unit * 1.7e308))
    cost = -unit
    s = np.exp(-10.0 * (cost - cost.min()) / (cost.max() - cost.min()))
    w = s / s.sum()
    np.testing.assert_allclose(new.loc.numpy(), w @ theta.numpy(), rtol=1e-12, atol=1e-12)


def test_cmaes_is_pycma_in_the_policy_frame():
    """Our update equals pycma told the whitened episodes by hand, mapped back."""
    prior, task, keyframes = small_problem()
    start = prior.condition(keyframes)  # a correlated, non-identity frame
    g = torch.Generator().manual_seed(2)
    theta = start.sample((20,), generator=g)
    rewards = task(theta)
    new = CMAES(seed=3).update(start, theta, rewards)
    L0, mu0 = start.scale_tril, start.loc
    u = torch.linalg.solve_triangular(L0, (theta - mu0).T, upper=False).T.numpy()
    es = cma.CMAEvolutionStrategy([0.0] * len(mu0), 1.0,
                                  {"popsize": 20, "seed": 4, "verbose": -9})
    es.ask()  # pycma's protocol: tell follows an ask
    es.tell(list(u), (-rewards).tolist())
    mean = mu0.numpy() + L0.numpy() @ es.mean
    cov = es.sigma**2 * L0.numpy() @ es.sm.C @ L0.numpy().T
    np.testing.assert_allclose(new.loc.numpy(), mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(new.covariance_matrix.numpy(), cov, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("make", [lambda: REPS(1.0), lambda: PIBB(), lambda: CMAES()],
                         ids=["reps", "pibb", "cmaes"])
def test_every_method_learns_from_via_points_and_takes_corrections(make):
    prior, task, keyframes = small_problem()
    teacher = ScheduledTeacher({2: keyframes[1:]})
    search = PolicySearch(prior, task, samples=30, via_points=keyframes[:1], teacher=teacher,
                          method=make(), seed=0, fit_options={"min_variance": 1e-8})
    start = search.rewards[0] if search.history else None
    search.run(6, progress=False)
    rewards = search.rewards
    start = rewards[0]
    assert rewards[-1] > start  # learns
    assert search.history[2]["corrections"] == 2
    # The correction conditioned the search distribution: the next update started there.
    assert search.history[2]["reward"] > search.history[2]["reward_before_corrections"]


def test_cmaes_restarts_from_the_corrected_policy():
    prior, task, keyframes = small_problem()
    method = CMAES()
    g = torch.Generator().manual_seed(0)
    theta = prior.sample((20,), generator=g)
    first = method.update(prior, theta, task(theta))
    corrected = first.condition(keyframes)
    theta = corrected.sample((20,), generator=g)
    method.update(corrected, theta, task(theta))
    torch.testing.assert_close(method.state_dict()["frame_mean"], corrected.loc)


def test_cmaes_checkpoint_resumes_to_the_same_numbers(tmp_path):
    prior, task, keyframes = small_problem()

    def search():
        return PolicySearch(prior, task, samples=20, via_points=keyframes, method=CMAES(),
                            seed=7)

    whole = search()
    whole.run(5, progress=False)
    path = tmp_path / "cma.ckpt.pt"
    first = search()
    first.run(2, progress=False, checkpoint=path)
    resumed = search()
    resumed.run(5, progress=False, checkpoint=path)
    assert resumed.rewards == whole.rewards
    assert torch.equal(resumed.policy.mean_matrix, whole.policy.mean_matrix)


def test_bad_combinations_are_refused():
    prior, task, _ = small_problem()
    with pytest.raises(ValueError, match="belong to the method"):
        PolicySearch(prior, task, samples=10, epsilon=1.0, method=REPS(1.0))
    with pytest.raises(TypeError, match="epsilon= .* or method="):
        PolicySearch(prior, task, samples=10)
    for not_a_method in (object(), {}, {"epsilon": 1.0}):  # a dict has update() too
        with pytest.raises(TypeError, match="method must be a SearchMethod"):
            PolicySearch(prior, task, samples=10, method=not_a_method)
    with pytest.raises(ValueError, match="needs contexts"):
        PolicySearch(prior, task, samples=10, method=CREPS(1.0))
    contextual = DMPPolicy.from_prior(prior.dmp, goal_variance=1.0, weight_variance=1.0,
                                      y0=torch.zeros(2), num_features=2,
                                      context=torch.ones(2))
    with pytest.raises(ValueError, match="not contextual"):
        PolicySearch(contextual, lambda th, c: -th.pow(2).sum(-1), samples=10,
                     contexts=lambda n, g: torch.ones(n, 2), method=CMAES())
    with pytest.raises(ValueError, match=r"learning_rate must be in \[0, 1\], got 1.5"):
        PIBB(learning_rate=1.5)
    with pytest.raises(ValueError, match="learning_rate must be finite and >= 0"):
        PIBB(learning_rate=-0.1)
    with pytest.raises(ValueError, match="eliteness"):
        PIBB(eliteness=0.0)
    # Python integers beyond float range are out of range, not an OverflowError.
    for make in (REPS, PIBB, CMAES, lambda v: PIBB(learning_rate=v)):
        with pytest.raises(ValueError, match="must be finite"):
            make(10**400)
    for seed in (float("inf"), -1, 2.5, "0"):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            CMAES(seed=seed)
    for options in (0.5, [("popsize", 3)], torch.zeros(3)):
        with pytest.raises(TypeError, match="options must be a dict"):
            CMAES(options=options)
    # pycma's names, checked when the method is built (they failed at the first update).
    with pytest.raises(ValueError, match="options: popsizee is not a valid option"):
        CMAES(options={"popsizee": 3})
    # Options the loop owns: popsize 20 with 10 samples restarted pycma at every update (its
    # popsize never equalled the episodes'), and the run went on without a word.
    for name, owner in (("popsize", "PolicySearch"), ("POPSIZE", "PolicySearch"),
                        ("popsize_factor", "PolicySearch"), ("seed", r"CMAES\(seed")):
        with pytest.raises(ValueError, match=f"options may not set '{name.lower()}': it is "
                                             f"set by .*{owner}"):
            CMAES(options={name: 2})
    assert CMAES(options={"CMA_mirrors": 0.5}).cma_options == {"CMA_mirrors": 0.5}
    with pytest.raises(TypeError, match="fit_options must be a dict"):
        REPS(fit_options=torch.zeros(3))
    with pytest.raises(ValueError, match=r"fit_options has unknown options \['min_var'\]; "
                                         r"valid: .*'min_variance'"):
        REPS(fit_options={"min_var": 1e-6})


def test_a_methods_fit_options_join_the_fingerprint(tmp_path):
    """REPS(fit_options=...) given as method=: a checkpoint written with min_variance 1e-6
    was resumed by a run with 1e-3 without a word (the method's options left them out)."""
    from vptorch import CheckpointMismatchError

    prior, task, _ = small_problem()
    path = tmp_path / "run.pt"

    def search(min_variance):
        return PolicySearch(prior, task, samples=20, seed=0, method=REPS(
            0.7, fit_options={"min_variance": min_variance}))

    search(1e-6).run(2, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match="min_variance"):
        search(1e-3).run(3, checkpoint=path, progress=False)
    resumed = search(1e-6)
    resumed.run(3, checkpoint=path, progress=False)
    whole = search(1e-6)
    whole.run(3, progress=False)
    assert resumed.rewards == whole.rewards


def test_the_context_sampler_and_creps_baseline_features_join_the_fingerprint():
    from vptorch import CREPS

    prior = DMPPolicy.from_prior(DMP(1, 2), goal_variance=1.0, weight_variance=1.0,
                                 y0=torch.zeros(1), num_features=2,
                                 context=torch.tensor([0.5, 1.0]))

    def task(theta, context):
        return -(theta.sum(-1) - context[:, 0]) ** 2

    def contexts(n, g):
        return torch.cat([torch.rand(n, 1, generator=g, dtype=torch.float64),
                          torch.ones(n, 1, dtype=torch.float64)], 1)

    def quadratic(phi):
        return torch.cat([phi, phi[:, :1] ** 2], 1)

    plain, rich = (PolicySearch(prior, task, samples=10, epsilon=1.0, contexts=contexts,
                                baseline_features=f) for f in (None, quadratic))
    assert rich.fingerprint["baseline_features"].endswith("fingerprint.<locals>.quadratic")
    assert "baseline_features" not in plain.fingerprint
    assert plain.fingerprint["contexts"].endswith("<locals>.contexts")
    method = CREPS(1.0, baseline_features=quadratic)
    assert method.options()["baseline_features"].endswith("quadratic")
    # Not a callable: it failed at the first update ("'int' object is not callable").
    for bad in (3, "quadratic"):
        with pytest.raises(TypeError, match=f"baseline_features must be a callable .* got "
                                            f"{type(bad).__name__}"):
            CREPS(1.0, baseline_features=bad)
        with pytest.raises(TypeError, match="baseline_features must be a callable"):
            PolicySearch(prior, task, samples=10, epsilon=1.0, contexts=contexts,
                         baseline_features=bad)
    # And the weights are the contextual dual's on those features, not on Φ itself.
    phi = contexts(40, torch.Generator().manual_seed(0))
    theta = prior.with_context(phi).sample(generator=torch.Generator().manual_seed(1))
    rewards = task(theta, phi) - 3 * phi[:, 0] ** 2  # a baseline that is quadratic in Φ
    weights, _ = method.weights(rewards, phi)
    expected, _, _ = creps_weights(rewards, quadratic(phi), 1.0)
    on_phi, _, _ = creps_weights(rewards, phi, 1.0)
    torch.testing.assert_close(weights, expected, rtol=0, atol=0)
    assert float((weights - on_phi).abs().max()) > 1e-3


def test_every_update_names_episodes_of_the_wrong_form():
    """In a loop of one's own, a θ of another P met a misleading "covariance not positive
    definite (7 parameters)" (REPS) or torch's and pycma's errors, and NaN rewards passed
    CMA-ES and PI^BB unnoticed. Each update now names the method and the expected form."""
    from vptorch import MixturePolicy
    from vptorch.methods import MixtureREPS

    prior, task, _ = small_problem()
    P = prior.event_shape[0]
    theta = prior.sample((10,), generator=torch.Generator().manual_seed(0))
    rewards = task(theta)
    mixture = MixturePolicy(torch.zeros(2), [prior, prior])
    owners = torch.arange(2).repeat_interleave(5)
    floor = {"min_variance": 1e-6}  # 10 episodes for P = 12
    cases = [(REPS(0.5, fit_options=floor), prior, {}), (PIBB(), prior, {}),
             (CMAES(), prior, {}), (MixtureREPS(0.5, fit_options=floor), mixture,
                                     {"owners": owners})]
    for method, policy, extra in cases:
        name = type(method).__name__
        bad = {
            "another P": (theta[:, :-1], rewards),
            "fewer rewards": (theta, rewards[:-1]),
            "no episodes": (theta[:0], rewards[:0]),
        }
        for t, r in bad.values():
            with pytest.raises(ValueError, match=rf"{name}.update needs theta \(N, {P}\)"):
                method.update(policy, t, r, **extra)
        with pytest.raises(ValueError, match="rewards must be finite"):
            method.update(policy, theta, torch.full_like(rewards, float("nan")), **extra)
        method.update(policy, theta, rewards.unsqueeze(-1), **extra)  # (N, 1) as before
