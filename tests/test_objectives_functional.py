"""REPS duals against brute-force scipy minimisation; the M-step against numpy least squares."""

import math
import re
import warnings

import numpy as np
import pytest
import torch
from scipy.optimize import minimize, minimize_scalar

from vptorch import LinearGaussian
from vptorch.objectives import (
    creps_dual,
    creps_weights,
    decoupled_kl_update,
    effective_sample_size,
    kl_bounded_update,
    kl_to_uniform,
    per_component_shares,
    reps_dual,
    reps_weights,
    weighted_fit,
)


def brute_eta(rewards, epsilon):
    """Minimise the dual (written here in NumPy) over log η with a bounded scalar search."""
    R = np.asarray(rewards, float)
    shift = R.max()

    def dual(log_eta):
        eta = math.exp(log_eta)
        a = (R - shift) / eta
        return eta * epsilon + shift + eta * (np.log(np.mean(np.exp(a - a.max()))) + a.max())

    span = max(R.max() - R.min(), 1e-300)
    res = minimize_scalar(dual, bounds=(math.log(span) - 25, math.log(span) + 25),
                          method="bounded", options={"xatol": 1e-12})
    return math.exp(res.x)


def reward_sets():
    rng = np.random.default_rng(1)
    return {
        "normal": rng.normal(size=150),
        "tiny": rng.normal(size=150) * 1e-6,
        "huge_offset": rng.normal(size=150) * 1e8 + 1e8,
        "cauchy": rng.standard_cauchy(size=150),
        "letters": -1e4 / (rng.integers(0, 400, size=150) + 1.0),
        "few": np.array([0.0, 1.0, 3.0]),
        # One episode 1e6 below the rest: at the start (η = the spread) the weights are
        # flat, the slope ~0 and the Newton step huge; without the clamp of ±2 in log η
        # it overflowed at ε = 3.
        "low_outlier": np.r_[rng.normal(size=149), -1e6],
    }


@pytest.mark.parametrize("name", list(reward_sets()))
@pytest.mark.parametrize("epsilon", [0.1, 0.5, 1.0, 3.0])
def test_reps_matches_brute_force_and_kl_equals_epsilon(name, epsilon):
    R = reward_sets()[name]
    if epsilon >= math.log(len(R)):
        pytest.skip("bound inactive")
    weights, eta = reps_weights(torch.tensor(R), epsilon)
    assert abs(kl_to_uniform(weights).item() - epsilon) < 1e-6
    ref = brute_eta(R, epsilon)
    assert abs(eta.item() - ref) / ref < 1e-5
    ref_w = np.exp((R - R.max()) / ref)
    np.testing.assert_allclose(weights.numpy(), ref_w / ref_w.sum(), rtol=1e-4, atol=1e-12)
    assert abs(weights.sum().item() - 1) < 1e-12


def test_reps_dual_is_the_numpy_dual_and_its_minimiser_gives_the_weights():
    """g(η) = η ε + η log((1/N) Σ exp(R_i / η)), written here in NumPy; its minimiser over
    a fine grid is the η reps_weights returns."""
    R = reward_sets()["normal"]
    epsilon = 0.5

    def numpy_dual(eta):
        a = R / eta
        return eta * epsilon + eta * (np.log(np.mean(np.exp(a - a.max()))) + a.max())

    for eta in (0.05, 0.3, 1.0, 7.0):
        ours = reps_dual(torch.tensor(eta, dtype=torch.float64), torch.tensor(R), epsilon)
        assert ours.item() == pytest.approx(numpy_dual(eta), rel=1e-13)
    _, eta = reps_weights(torch.tensor(R), epsilon)
    grid = np.exp(np.linspace(math.log(eta.item()) - 0.05, math.log(eta.item()) + 0.05, 2001))
    best = grid[np.argmin([numpy_dual(x) for x in grid])]
    assert abs(best - eta.item()) / eta.item() < 1e-4


def test_reps_constant_and_inactive_bound():
    w, eta = reps_weights(torch.full((10,), -3.0), 0.5)
    assert torch.allclose(w, torch.full((10,), 0.1)) and eta.item() == 0.0
    w, eta = reps_weights(torch.tensor([0.0, 1.0, 1.0]), 5.0)  # ε ≥ log(3/2): greedy
    assert torch.allclose(w, torch.tensor([0.0, 0.5, 0.5])) and eta.item() == 0.0
    w, _ = reps_weights(torch.tensor([2.0]), 0.5)
    assert w.item() == 1.0


@pytest.mark.parametrize("bad, match", [
    (torch.tensor([]), "empty"),
    (torch.tensor([1.0, float("nan")]), "finite"),
    (torch.tensor([1.0, float("inf")]), "finite"),
    (torch.ones(3, 2), "shape"),
])
def test_reps_bad_rewards(bad, match):
    with pytest.raises(ValueError, match=match):
        reps_weights(bad, 0.5)


def test_bad_epsilon():
    """Constant and spread rewards alike (a float ε skips the check's call when it is in
    range: inf, which would make every bound inactive, is not)."""
    for rewards in (torch.ones(3), torch.tensor([0.0, 1.0, 3.0])):
        for eps in (0.0, -1.0, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="epsilon must be finite and > 0"):
                reps_weights(rewards, eps)
        for eps in ("0.5", True):
            with pytest.raises(TypeError, match="epsilon must be a real number"):
                reps_weights(rewards, eps)


def test_inputs_outside_their_domain_are_named():
    """Each gave an answer: η ≤ 0 a NaN or a negative dual value, an episode owned by no
    component was left out of every share, and a covariance that is none was stepped
    towards (its negative eigenvalues clamped)."""
    rewards = torch.randn(5, dtype=torch.float64)
    for eta in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="eta must be finite and > 0"):
            reps_dual(eta, rewards, 0.5)
    with pytest.raises(ValueError, match=r"owners must be component indices in \[0, 3\), "
                                         r"got 0 … 5"):
        per_component_shares(rewards, torch.tensor([0, 1, 2, 0, 5]), 3, 0.5)
    old = LinearGaussian(torch.zeros(4, 1, dtype=torch.float64),
                         torch.eye(4, dtype=torch.float64))
    for update in (lambda S: kl_bounded_update(old, torch.ones(4, 1), S, 0.1),
                   lambda S: decoupled_kl_update(old, torch.ones(4, 1), S, 0.1, 0.01)):
        with pytest.raises(ValueError, match="covariance_matrix must be positive "
                                             "semi-definite .* -2"):
            update(-2 * torch.eye(4, dtype=torch.float64))
        singular = torch.diag(torch.tensor([1.0, 1.0, 1.0, 0.0], dtype=torch.float64))
        update(singular)  # semi-definite (a fit with fewer episodes than parameters) is fine
        # An asymmetric Σ was bounded as its lower triangle (eigvalsh reads one), and the
        # step went towards the asymmetric matrix: a "covariance" that is none, returned.
        asymmetric = torch.eye(4, dtype=torch.float64)
        asymmetric[0, 1] = 0.5
        with pytest.raises(ValueError, match="covariance_matrix must be symmetric, got a "
                                             "relative asymmetry of 0.5"):
            update(asymmetric)
        update(asymmetric + asymmetric.T - torch.eye(4, dtype=torch.float64))  # symmetric


def contextual_problem(rng, N=200, extra=0):
    s = rng.uniform(-1, 1, size=(N, 2))
    features = np.c_[s, rng.normal(size=(N, extra)), np.ones(N)]
    R = -10 * (s[:, 0] - 0.3) ** 2 + 3 * s[:, 1] + rng.normal(size=N)
    return torch.tensor(R), torch.tensor(features)


def brute_creps(R, features, epsilon):
    """BFGS on the dual over (log η, v), with numerical gradients, in NumPy."""
    R, X = np.asarray(R), np.asarray(features)
    mean = X.mean(0)

    def dual(p):
        eta, v = math.exp(p[0]), p[1:]
        a = (R - X @ v) / eta
        return eta * epsilon + v @ mean + eta * (np.log(np.mean(np.exp(a - a.max()))) + a.max())

    res = minimize(dual, np.r_[math.log(R.std()), np.zeros(X.shape[1])], method="BFGS",
                   options={"gtol": 1e-10, "maxiter": 10_000})
    return res.fun


def assert_creps_optimum(R, features, epsilon):
    """creps_weights meets KL = ε and the feature match, at a dual no higher than BFGS's."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # converged: no warning
        weights, eta, v = creps_weights(R, features, epsilon)
    assert abs(kl_to_uniform(weights).item() - epsilon) < 1e-6
    np.testing.assert_allclose((weights @ features).numpy(), features.mean(0).numpy(), atol=1e-7)
    ours = creps_dual(eta, v, R, features, epsilon).item()
    assert ours <= brute_creps(R, features, epsilon) + 1e-7 * abs(ours)


@pytest.mark.parametrize("extra", [0, 1, 12])
def test_creps_matches_brute_force_and_meets_constraints(extra):
    rng = np.random.default_rng(extra)
    assert_creps_optimum(*contextual_problem(rng, extra=extra), 0.5)


def test_creps_needs_its_step_control_on_a_tight_bound():
    """17 episodes, 2 context features, ε = 0.0106: Newton's full steps overshoot here (taking
    every step, η ran off to 1e9 and 200 iterations did not converge), so the damped steps
    that lower the dual are what converge; the optimum is checked against BFGS on the dual."""
    R = torch.tensor([0.0811, 0.3586, 1.981, 0.071, 2.1846, 0.8986, 0.7424, 1.8384, -0.2741,
                      -0.7578, -0.012, -0.3662, -0.7291, 2.0739, 1.3158, 0.9315, 2.3973],
                     dtype=torch.float64)
    s = torch.tensor([[-0.0836, 0.2963], [0.0785, 0.0961], [0.303, -0.117], [0.094, 0.1089],
                      [0.2952, 0.1563], [0.0398, 0.0812], [0.022, -0.0627], [0.1563, -0.233],
                      [-0.0178, -0.1414], [-0.1115, -0.0164], [0.2156, 0.0224],
                      [-0.0979, 0.2768], [-0.1795, 0.0882], [0.3874, 0.3214], [0.1687, 0.0435],
                      [0.0432, -0.2108], [0.2151, -0.2281]], dtype=torch.float64)
    assert_creps_optimum(R, torch.cat([s, torch.ones(17, 1, dtype=torch.float64)], 1), 0.0106)


def test_creps_collinear_and_constant_features_converge():
    rng = np.random.default_rng(3)
    R, features = contextual_problem(rng)
    doubled = torch.cat([features[:, :2], 2 * features[:, :2], features[:, 2:]], 1)
    w1, eta1, _ = creps_weights(R, features, 0.5)
    w2, eta2, _ = creps_weights(R, doubled, 0.5)
    torch.testing.assert_close(w1, w2, rtol=1e-5, atol=1e-9)
    assert abs(eta1.item() - eta2.item()) < 1e-5 * eta1.item()
    w, _, _ = creps_weights(torch.ones(20), torch.ones(20, 1), 0.5)  # constant rewards
    assert torch.allclose(w, torch.full((20,), 0.05))


def test_creps_reduces_to_reps_without_context():
    R = torch.tensor(np.random.default_rng(4).normal(size=100))
    w_c, eta_c, v = creps_weights(R, torch.ones(100, 1), 0.7)
    w, eta = reps_weights(R, 0.7)
    torch.testing.assert_close(w_c, w, rtol=1e-6, atol=1e-12)
    assert eta_c.item() == pytest.approx(eta.item(), rel=1e-6)
    assert v.tolist() == [0.0]  # a constant feature's baseline is not identified: minimum norm


def test_weighted_fit_against_numpy_weighted_least_squares():
    rng = np.random.default_rng(5)
    N, P, F = 80, 6, 3
    context = np.c_[rng.normal(size=(N, F - 1)), np.ones(N)]
    theta = context @ rng.normal(size=(F, P)) + rng.normal(size=(N, P))
    w = rng.uniform(size=N)
    w /= w.sum()
    A, S = weighted_fit(torch.tensor(theta), torch.tensor(w), torch.tensor(context))
    sw = np.sqrt(w)[:, None]
    coef = np.linalg.lstsq(sw * context, sw * theta, rcond=None)[0]  # (F, P)
    np.testing.assert_allclose(A.numpy(), coef.T, rtol=1e-10, atol=1e-12)
    resid = theta - context @ coef
    np.testing.assert_allclose(S.numpy(), np.cov(resid.T, aweights=w, bias=True), rtol=1e-10)
    mean, cov = weighted_fit(torch.tensor(theta), torch.tensor(w))
    np.testing.assert_allclose(mean[:, 0].numpy(), np.average(theta, axis=0, weights=w))
    np.testing.assert_allclose(cov.numpy(), np.cov(theta.T, aweights=w, bias=True), rtol=1e-10)
    unbiased = weighted_fit(torch.tensor(theta), torch.tensor(w), unbiased=True)[1]
    # NumPy's reliability-weights estimate divides by Σw - Σw²/Σw = 1 - Σw².
    np.testing.assert_allclose(unbiased.numpy(), np.cov(theta.T, aweights=w, ddof=1), rtol=1e-10)


def test_weighted_fit_unbiased_on_one_episode_is_the_floor_not_nan():
    """All weight on one episode: the reliability factor 1 − Σ d_i² is 0 and the scatter 0;
    0 / 0 gave a NaN covariance. The scatter is 0, so Σ is the floor ``min_variance`` I."""
    theta = torch.tensor(np.random.default_rng(12).normal(size=(6, 3)))
    one_hot = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    for context in (None, torch.ones(6, 1, dtype=torch.float64)):
        A, S = weighted_fit(theta, one_hot, context, unbiased=True, min_variance=1e-6)
        torch.testing.assert_close(A[:, -1], theta[2], rtol=0, atol=1e-12)
        torch.testing.assert_close(S, 1e-6 * torch.eye(3, dtype=torch.float64), rtol=0,
                                   atol=1e-18)


def test_weighted_fit_unbiased_with_context():
    rng = np.random.default_rng(11)
    n, F = 12, 3
    context = np.concatenate([rng.normal(size=(n, F - 1)), np.ones((n, 1))], 1)
    # Equal weights: the textbook OLS noise estimate RSS / (N - F).
    theta = rng.normal(size=(n, 2))
    S = weighted_fit(torch.tensor(theta), torch.ones(n), torch.tensor(context), unbiased=True)[1]
    resid = theta - context @ np.linalg.lstsq(context, theta, rcond=None)[0]
    np.testing.assert_allclose(S.numpy(), resid.T @ resid / (n - F), rtol=1e-10)
    # Unequal weights: the estimate's mean over many noise draws is the noise variance.
    w = torch.tensor(rng.uniform(0.05, 1.0, size=n))
    draws = 4000
    noise = rng.normal(size=(draws, n)) * 1.5
    estimates = [float(weighted_fit(torch.tensor(e[:, None]), w, torch.tensor(context),
                                    unbiased=True)[1]) for e in noise]
    biased = [float(weighted_fit(torch.tensor(e[:, None]), w, torch.tensor(context))[1])
              for e in noise[:500]]
    stderr = np.std(estimates) / np.sqrt(draws)
    assert abs(np.mean(estimates) - 2.25) < 4 * stderr
    assert np.mean(biased) < 2.25 * 0.9  # the plain weighted scatter is biased low


@pytest.mark.parametrize("shrinkage", [0.3, 1.0])
def test_weighted_fit_shrinks_towards_the_diagonal_of_the_weighted_scatter(shrinkage):
    rng = np.random.default_rng(9)
    theta = rng.normal(size=(60, 5)) @ rng.normal(size=(5, 5))
    w = rng.uniform(size=60)
    w /= w.sum()
    scatter = np.cov(theta.T, aweights=w, bias=True)
    _, S = weighted_fit(torch.tensor(theta), torch.tensor(w), shrinkage=shrinkage)
    expected = (1 - shrinkage) * scatter + shrinkage * np.diag(np.diag(scatter))
    np.testing.assert_allclose(S.numpy(), expected, rtol=1e-10, atol=1e-14)


def test_weighted_fit_regularisers_keep_positive_definite():
    rng = np.random.default_rng(6)
    theta = torch.tensor(rng.normal(size=(10, 40)))  # fewer samples than parameters
    w = torch.ones(10)
    _, S = weighted_fit(theta, w)
    assert torch.linalg.cholesky_ex(S).info != 0
    _, S = weighted_fit(theta, w, min_variance=1e-6)
    assert torch.linalg.cholesky_ex(S).info == 0
    _, S = weighted_fit(theta, w, shrinkage=0.5)
    assert torch.linalg.cholesky_ex(S).info == 0
    context = torch.cat([torch.tensor(rng.normal(size=(10, 2))), torch.ones(10, 1)], 1)
    A0, _ = weighted_fit(theta, w, context)
    A1, _ = weighted_fit(theta, w, context, ridge=1e6)
    assert A1[:, :2].abs().max() < 1e-3 * A0[:, :2].abs().max()
    torch.testing.assert_close(A1[:, -1], theta.mean(0) - (A1[:, :2] @ context[:, :2].mean(0)),
                               rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("bad, match", [
    (dict(weights=-torch.ones(5)), "weights"),
    (dict(weights=torch.zeros(5)), "weights"),
    (dict(weights=torch.ones(4)), "weights"),
    (dict(shrinkage=2.0), "shrinkage"),
    (dict(ridge=-1.0), "ridge"),
    (dict(min_variance=-1e-3), "min_variance"),
    (dict(shrinkage=math.nan), "shrinkage"),
    (dict(context=torch.ones(4, 2)), "context"),
    (dict(context=torch.ones(5, 0)), r"context must have shape \(5, F\) with F >= 1"),
])
def test_weighted_fit_bad_input(bad, match):
    kwargs = dict(weights=torch.ones(5)) | bad
    with pytest.raises(ValueError, match=match):
        weighted_fit(torch.zeros(5, 3), **kwargs)


def _fit_problem(dtype, contextual):
    """θ (6, 3), uniform weights and, if ``contextual``, context features (6, 2)."""
    g = torch.Generator().manual_seed(0)
    theta = torch.randn(6, 3, generator=g, dtype=torch.float64).to(dtype)
    context = torch.cat([torch.rand(6, 1, generator=g, dtype=torch.float64),
                         torch.ones(6, 1, dtype=torch.float64)], 1).to(dtype)
    return theta, torch.ones(6, dtype=dtype), context if contextual else None


@pytest.mark.parametrize("contextual", [False, True])
@pytest.mark.parametrize("weight", [1.0, 0.0])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_weighted_fit_names_a_non_finite_episode_even_of_weight_0(value, weight, contextual):
    """Without context θ's finiteness is read off the scatter: 0 · inf is NaN, so an episode
    of weight 0 is caught too (with context, LAPACK's least squares would refuse it first,
    with an internal-assert error)."""
    theta, w, context = _fit_problem(torch.float64, contextual)
    theta[2, 1], w[2] = value, weight
    with pytest.raises(ValueError, match="theta must be finite, got NaN or Inf entries"):
        weighted_fit(theta, w, context)


@pytest.mark.parametrize("contextual", [False, True])
@pytest.mark.parametrize("dtype, big", [(torch.float64, 1e200), (torch.float32, 1e30)])
def test_weighted_fit_names_a_scatter_that_overflows(dtype, big, contextual):
    """Finite θ whose squares overflow its dtype gave an inf and NaN covariance without a
    word. With weight 0 the same episode does not enter the fit: the answer is finite and
    that of the fit without it."""
    theta, w, context = _fit_problem(dtype, contextual)
    theta[2, 1] = big
    with pytest.raises(ValueError, match=r"the weighted fit's covariance overflows torch\."
                                         rf"{str(dtype)[6:]} \(\|theta\| up to .*\): rescale"):
        weighted_fit(theta, w, context)
    w[2] = 0.0
    kept = torch.arange(6) != 2
    rest = weighted_fit(theta[kept], w[kept], None if context is None else context[kept])
    for ours, expected in zip(weighted_fit(theta, w, context), rest, strict=True):
        assert torch.isfinite(ours).all()
        torch.testing.assert_close(ours, expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("contextual", [False, True])
def test_weighted_fit_names_a_min_variance_that_overflows(contextual):
    """A min_variance beyond float32's range made the covariance inf on its diagonal and NaN
    off it (0 · inf) and was reported as "rescale theta", for θ of order 1. The largest
    that fits is taken as given."""
    theta, w, context = _fit_problem(torch.float32, contextual)
    for too_big in (1e39, 1e300):
        with pytest.raises(ValueError, match=rf"min_variance = {re.escape(f'{too_big:g}')} overflows the "
                                             r"covariance in torch\.float32 \(largest finite "
                                             r"3\.4e\+38\): pass a smaller one"):
            weighted_fit(theta, w, context, min_variance=too_big)
    largest = float(torch.finfo(torch.float32).max)
    _, covariance = weighted_fit(theta, w, context, min_variance=largest / 2)
    assert torch.isfinite(covariance).all()
    assert covariance.diagonal().tolist() == [largest / 2] * theta.shape[1]  # Σ_jj ≪ its ulp
    # θ that overflows still says so, with or without min_variance.
    theta[2, 1] = 1e30
    with pytest.raises(ValueError, match="rescale theta"):
        weighted_fit(theta, w, context, min_variance=1.0)


def test_weighted_fit_names_an_empty_batch():
    """No episodes gave torch's "min(): Expected reduction dim" from the weights' check."""
    with pytest.raises(ValueError, match=r"theta must hold at least one episode, got shape "
                                         r"\(0, 3\)"):
        weighted_fit(torch.zeros(0, 3), torch.zeros(0))


def test_ess_and_kl_to_uniform():
    w = torch.tensor([0.5, 0.5, 0.0, 0.0])
    assert effective_sample_size(w).item() == pytest.approx(2.0)
    assert kl_to_uniform(w).item() == pytest.approx(math.log(2))


def test_ess_and_kl_to_uniform_refuse_weights_that_are_no_distribution():
    """Unnormalised weights c·d gave KL + log c and ESS / c² (3.50 and 0.29 for c = 3),
    negative ones a NaN KL, and no weights an ESS of inf: numbers that look like answers."""
    d = np.random.default_rng(0).dirichlet(np.ones(7), size=3)  # (3, 7): a batch of three
    weights = torch.tensor(d)
    kl = (d * np.log(7 * d)).sum(-1)  # by hand, in NumPy
    assert torch.allclose(kl_to_uniform(weights), torch.tensor(kl), rtol=1e-13, atol=0)
    assert torch.allclose(effective_sample_size(weights), torch.tensor(1 / (d**2).sum(-1)),
                          rtol=1e-13, atol=0)
    float32 = weights[0].float() / weights[0].float().sum()  # normalised in float32
    assert kl_to_uniform(float32).item() == pytest.approx(kl[0], rel=1e-5)
    for bad in (3 * weights, torch.tensor([-0.5, 1.5]), torch.tensor([0.5, 0.2])):
        for measure in (kl_to_uniform, effective_sample_size):
            with pytest.raises(ValueError, match="weights must be normalised .* divide them "
                                                 "by their sum first"):
                measure(bad)
        # The library's own callers, with weights from their solvers, skip the check.
        assert torch.isfinite(effective_sample_size(3 * weights, validate=False)).all()
    for measure in (kl_to_uniform, effective_sample_size):
        with pytest.raises(ValueError, match=r"weights must have shape \(..., N\) with N >= 1"):
            measure(torch.tensor([]))
        with pytest.raises(ValueError, match="weights must be finite"):
            measure(torch.tensor([float("nan"), 1.0]))


def test_the_solvers_options_and_the_duals_inputs_are_named():
    """creps_weights(max_iter=0) raised UnboundLocalError; a negative or NaN tol was taken
    (a solve that cannot converge, or one that stops at once); reps_dual took ε < 0 and
    creps_dual η = 0 (a NaN dual) and a v of the wrong length (torch's "size mismatch")."""
    rewards = torch.randn(6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    features = torch.cat([torch.randn(6, 1, dtype=torch.float64), torch.ones(6, 1,
                                                                              dtype=torch.float64)], 1)
    solvers = (lambda **o: reps_weights(rewards, 0.5, **o),
               lambda **o: creps_weights(rewards, features, 0.5, **o))
    for solve in solvers:
        for max_iter in (0, -1, 2.5, True):
            with pytest.raises(ValueError, match="max_iter must be an integer >= 1"):
                solve(max_iter=max_iter)
        for tol in (-1e-3, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="tol must be finite and >= 0"):
                solve(tol=tol)
    with pytest.raises(ValueError, match="epsilon must be finite and > 0"):
        reps_dual(1.0, rewards, -0.5)
    for eta in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="eta must be finite and > 0"):
            creps_dual(eta, torch.zeros(2), rewards, features, 0.5)
    with pytest.raises(ValueError, match=r"v must have shape \(2,\), one coefficient per "
                                         r"feature, got \(3,\)"):
        creps_dual(1.0, torch.zeros(3), rewards, features, 0.5)
    with pytest.raises(ValueError, match=r"features must have shape \(6, F\)"):
        creps_dual(1.0, torch.zeros(2), rewards, features[:5], 0.5)
    with pytest.raises(ValueError, match="epsilon must be finite and > 0"):
        creps_dual(1.0, torch.zeros(2), rewards, features, 0.0)
    # The dual itself, where its inputs are good: against its formula in NumPy.
    R, X, v = rewards.numpy(), features.numpy(), np.array([0.3, -0.2])
    a = (R - X @ v) / 1.7
    expected = 1.7 * 0.5 + v @ X.mean(0) + 1.7 * (np.log(np.mean(np.exp(a - a.max()))) + a.max())
    assert creps_dual(1.7, torch.tensor(v), rewards, features, 0.5).item() == pytest.approx(
        expected, rel=1e-13)


def test_kl_bounded_update_meets_the_bound():
    P = 5
    old = LinearGaussian(torch.zeros(P, 1), torch.eye(P))
    new_A, new_S = torch.full((P, 1), 3.0), 0.01 * torch.eye(P)
    A, S, alpha = kl_bounded_update(old, new_A, new_S, 0.5)
    kl = torch.distributions.kl_divergence(LinearGaussian(A, S), old).item()
    assert 0 < alpha < 1 and abs(kl - 0.5) < 1e-6
    A, S, alpha = kl_bounded_update(old, 0.01 + torch.zeros(P, 1), torch.eye(P), 0.5)
    assert alpha == 1.0


@pytest.mark.parametrize("excess", [1.01, 1.2, 1.45])
def test_a_full_step_just_beyond_the_bound_is_shortened_to_it(excess):
    """A fit whose full step's KL (torch's, from the two Gaussians) exceeds the bound by a
    little is stepped towards only as far as the bound, never taken whole."""
    P = 4
    old = LinearGaussian(torch.zeros(P, 1, dtype=torch.float64),
                         torch.eye(P, dtype=torch.float64))
    fit_A = torch.full((P, 1), 0.2, dtype=torch.float64)
    fit_S = torch.diag(torch.tensor([0.8, 1.1, 0.9, 1.3], dtype=torch.float64))
    full = torch.distributions.kl_divergence(LinearGaussian(fit_A, fit_S), old).item()
    bound = full / excess
    A, S, alpha = kl_bounded_update(old, fit_A, fit_S, bound)
    kl = torch.distributions.kl_divergence(LinearGaussian(A, S), old).item()
    assert alpha < 1 and kl == pytest.approx(bound, rel=1e-9)


def random_gaussian(rng, P, F=1):
    A = torch.tensor(rng.normal(size=(P, F)))
    B = torch.tensor(rng.normal(size=(P, P)))
    return A, B @ B.T / P + 0.1 * torch.eye(P, dtype=torch.float64)


@pytest.mark.parametrize("F", [1, 3])
def test_decoupled_kl_update_splits_the_kl_and_meets_each_bound(F):
    rng = np.random.default_rng(7)
    P, N = 6, 40
    A0, S0 = random_gaussian(rng, P, F)
    A1, S1 = random_gaussian(rng, P, F)
    context = None if F == 1 else torch.cat(
        [torch.tensor(rng.normal(size=(N, F - 1))), torch.ones(N, 1, dtype=torch.float64)], 1)
    old = LinearGaussian(A0, S0, context=context)
    A, S, alpha, beta = decoupled_kl_update(old, A1, S1, 0.3, 0.2, context=context)
    assert 0 < alpha < 1 and 0 < beta < 1
    torch.testing.assert_close(A, A0 + alpha * (A1 - A0))
    torch.testing.assert_close(S, (1 - beta) * S0 + beta * S1)
    # Second derivation: each part from torch's KL of Gaussians, varying one at a time.
    kl_mean = torch.distributions.kl_divergence(
        LinearGaussian(A, S0, context=context), old).mean().item()
    kl_cov = torch.distributions.kl_divergence(
        LinearGaussian(A0, S, context=context), old).mean().item()
    assert kl_mean == pytest.approx(0.3, rel=1e-9)
    assert kl_cov == pytest.approx(0.2, rel=1e-9)
    # The parts add up to the whole KL (exact, with the old covariance in the mean's part).
    whole = torch.distributions.kl_divergence(LinearGaussian(A, S, context=context), old)
    assert whole.mean().item() == pytest.approx(kl_mean + kl_cov, rel=1e-9)
    # β is the largest step within the bound: a brute-force scan of KL_Σ agrees.
    grid = np.linspace(0, 1, 2001)
    kls = np.array([torch.distributions.kl_divergence(
        LinearGaussian(A0, (1 - b) * S0 + b * S1, context=context), old).mean().item()
        for b in grid])
    assert beta == pytest.approx(grid[kls <= 0.2].max(), abs=1e-3)


def test_decoupled_kl_update_takes_whole_steps_within_the_bounds_and_checks_input():
    rng = np.random.default_rng(8)
    A0, S0 = random_gaussian(rng, 4)
    old = LinearGaussian(A0, S0)
    _, _, alpha, beta = decoupled_kl_update(old, A0 + 1e-3, S0 * 1.01, 1.0, 1.0)
    assert (alpha, beta) == (1.0, 1.0)
    _, _, alpha, beta = decoupled_kl_update(old, A0 + 100.0, S0 * 1e-3, None, 0.5)
    assert alpha == 1.0 and 0 < beta < 1  # the mean unbounded, the covariance still bounded
    with pytest.raises(ValueError, match="covariance_bound"):
        decoupled_kl_update(old, A0, S0, 1.0, 0.0)
    with pytest.raises(ValueError, match="covariance_matrix"):
        decoupled_kl_update(old, A0, torch.eye(3, dtype=torch.float64), 1.0, 1.0)
    with pytest.raises(ValueError, match="mean_matrix"):
        decoupled_kl_update(old, A0 * float("nan"), S0, 1.0, 1.0)


def test_weighted_fit_slope_prior_is_least_squares_with_pseudo_episodes():
    rng = np.random.default_rng(9)
    N, P, F, m = 60, 4, 3, 25.0
    theta = torch.tensor(rng.normal(size=(N, P)))
    context = torch.cat([torch.tensor(rng.uniform(-1, 1, size=(N, F - 1))),
                         torch.ones(N, 1, dtype=torch.float64)], 1)
    w = torch.tensor(rng.uniform(0.1, 1, size=N))
    w = w / w.sum()
    prior = torch.tensor(rng.normal(size=(P, F)))
    A, S = weighted_fit(theta, w, context, prior_mean_matrix=prior, prior_episodes=m)
    # Second derivation: NumPy least squares on the weighted rows stacked with pseudo-rows
    # U = chol(Λ)ᵀ (Λ = (m/N) C) on the context columns, whose targets B₀'s slopes fit exactly.
    X, Y = context.numpy(), theta.numpy()
    centred = X[:, :-1] - X[:, :-1].mean(0)
    U = np.linalg.cholesky((m / N) * centred.T @ centred / N).T
    rows = np.vstack([np.sqrt(w.numpy())[:, None] * X, np.c_[U, np.zeros((F - 1, 1))]])
    targets = np.vstack([np.sqrt(w.numpy())[:, None] * Y, U @ prior.numpy()[:, :-1].T])
    expected = np.linalg.lstsq(rows, targets, rcond=None)[0].T
    np.testing.assert_allclose(A.numpy(), expected, atol=1e-12)
    residual = Y - X @ expected.T
    np.testing.assert_allclose(S.numpy(), (residual.T * w.numpy()) @ residual, atol=1e-12)
    # Limits: no prior is the plain fit; an overwhelming one keeps the prior's slopes.
    plain, _ = weighted_fit(theta, w, context)
    torch.testing.assert_close(weighted_fit(theta, w, context, prior_mean_matrix=prior)[0], plain)
    strong, _ = weighted_fit(theta, w, context, prior_mean_matrix=prior, prior_episodes=1e12)
    torch.testing.assert_close(strong[:, :-1], prior[:, :-1], atol=1e-8, rtol=0)
    with pytest.raises(ValueError, match="prior_mean_matrix"):
        weighted_fit(theta, w, context, prior_episodes=m)
    with pytest.raises(ValueError, match="prior_mean_matrix must have shape"):
        weighted_fit(theta, w, context, prior_mean_matrix=prior[:, :2], prior_episodes=m)
    with pytest.raises(ValueError, match="prior_episodes"):
        weighted_fit(theta, w, context, prior_mean_matrix=prior, prior_episodes=-1.0)


def test_the_trust_regions_refuse_a_fit_that_is_not_positive_semi_definite():
    """A fitted Σ = L M Lᵀ (L L ᵀ the old covariance) has the eigenvalues of M relative to
    the old one: −1e-4 is no covariance and is named; −1e-10 is a semi-definite one's
    rounding, and the step towards it stays positive definite."""
    rng = np.random.default_rng(13)
    A0, S0 = random_gaussian(rng, 4)
    old, L = LinearGaussian(A0, S0), torch.linalg.cholesky(S0)
    for update in (lambda S: decoupled_kl_update(old, A0, S, 1.0, 0.5)[1],
                   lambda S: kl_bounded_update(old, A0, S, 0.5)[1]):
        for smallest in (-1e-4, -1e-2):
            S = L @ torch.diag(torch.tensor([1.0, 2.0, 0.5, smallest],
                                            dtype=torch.float64)) @ L.T
            with pytest.raises(ValueError, match=r"covariance_matrix must be positive "
                                                 r"semi-definite \(its smallest eigenvalue "
                                                 rf"relative to the old covariance is {smallest:g}"):
                update(S)
        S = L @ torch.diag(torch.tensor([1.0, 2.0, 0.5, -1e-10], dtype=torch.float64)) @ L.T
        assert torch.linalg.eigvalsh(update(S)).min() > 0


@pytest.mark.parametrize("ratio", [1e-12, 1e8])
def test_decoupled_kl_update_stays_positive_definite_for_extreme_fits(ratio):
    rng = np.random.default_rng(10)
    A0, S0 = random_gaussian(rng, 30)
    old = LinearGaussian(A0, S0)
    A, S, alpha, beta = decoupled_kl_update(old, A0 + 1e3, ratio * S0, 0.5, 0.5)
    assert 0 < alpha < 1 and 0 < beta < 1
    assert bool(torch.isfinite(A).all()) and torch.linalg.eigvalsh(S).min() > 0
    kl = torch.distributions.kl_divergence(LinearGaussian(A0, S), old).item()
    assert kl == pytest.approx(0.5, rel=1e-6)


def test_kl_bounded_update_with_contexts_meets_the_bound_in_torchs_kl():
    rng = np.random.default_rng(11)
    P, F, N = 8, 3, 50
    A0, S0 = random_gaussian(rng, P, F)
    A1, S1 = random_gaussian(rng, P, F)
    context = torch.cat([torch.tensor(rng.normal(size=(N, F - 1))),
                         torch.ones(N, 1, dtype=torch.float64)], 1)
    old = LinearGaussian(A0, S0, context=context)
    A, S, alpha = kl_bounded_update(old, A1, 0.05 * S1, 0.7, context=context)
    kl = torch.distributions.kl_divergence(LinearGaussian(A, S, context=context), old)
    assert 0 < alpha < 1 and kl.mean().item() == pytest.approx(0.7, abs=1e-9)
    torch.testing.assert_close(A, A0 + alpha * (A1 - A0))
    torch.testing.assert_close(S, (1 - alpha) * S0 + alpha * 0.05 * S1)


def test_solvers_warn_when_they_stop_short_of_convergence():
    """The old code returned after max_iter (REPS) or a stalled step (C-REPS) in silence."""
    rng = np.random.default_rng(11)
    R, features = contextual_problem(rng)
    with pytest.warns(RuntimeWarning, match=r"reps_weights did not converge.*\|KL"):
        reps_weights(R, 0.5, max_iter=1)
    with pytest.warns(RuntimeWarning, match="creps_weights did not converge.*residual"):
        creps_weights(R, features, 0.5, max_iter=1)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # converged solves say nothing
        reps_weights(R, 0.5)
        creps_weights(R, features, 0.5)


@pytest.mark.parametrize("scale", [1e155, 1e300, 1e-300])
def test_creps_is_scale_free_to_the_float64_limits(scale):
    """Rewards ≥ 1e155 gave NaN weights and η = ∞ (the std's square overflowed)."""
    rng = np.random.default_rng(12)
    R, features = contextual_problem(rng)
    R = R / R.abs().max()
    w1, eta1, v1 = creps_weights(R, features, 0.5)
    w, eta, v = creps_weights(R * scale, features, 0.5)
    assert torch.isfinite(w).all() and math.isfinite(eta.item())
    torch.testing.assert_close(w, w1, rtol=1e-9, atol=1e-15)
    assert eta.item() == pytest.approx(eta1.item() * scale, rel=1e-9)
    torch.testing.assert_close(v[:-1] / scale, v1[:-1], rtol=1e-8, atol=1e-12)


def test_rewards_spanning_beyond_float_range_still_get_their_weights():
    """Finite rewards between −1.7e308 and 1.7e308 (their span overflows) gave NaN weights
    and η = ∞ from reps_weights without a word. The weights are the brute-force dual's of
    the rewards divided by 1.7e308, and η that one's times 1.7e308."""
    R = np.random.default_rng(13).normal(size=150)
    R = R / np.abs(R).max()
    scale = 1.7e308
    weights, eta = reps_weights(torch.tensor(R * scale), 0.5)
    ref = brute_eta(R, 0.5)
    ref_w = np.exp((R - R.max()) / ref)
    np.testing.assert_allclose(weights.numpy(), ref_w / ref_w.sum(), rtol=1e-4, atol=1e-12)
    assert abs(kl_to_uniform(weights).item() - 0.5) < 1e-6
    assert eta.item() == pytest.approx(ref * scale, rel=1e-5)
    features = torch.cat([torch.tensor(R[:, None] ** 2), torch.ones(150, 1)], 1)
    w, _, _ = creps_weights(torch.tensor(R * scale), features, 0.5)
    torch.testing.assert_close(w, creps_weights(torch.tensor(R), features, 0.5)[0],
                               rtol=1e-9, atol=1e-15)


def core_devices():
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", core_devices())
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_reps_and_creps_weights_in_every_dtype_and_device(dtype, device):
    """float32 C-REPS crashed (addmv Double/Float); results follow the input's dtype/device.

    The reference is the float64 brute-force dual minimum; float32 inputs carry ~1e-7
    rounding, so their KL and feature match hold to 1e-5.
    """
    rng = np.random.default_rng(13)
    R, features = contextual_problem(rng)
    R, features = R.to(dtype=dtype, device=device), features.to(dtype=dtype, device=device)
    tol = 1e-5 if dtype == torch.float32 else 1e-8
    weights, eta = reps_weights(R, 0.5)
    assert weights.dtype == dtype and weights.device.type == device
    assert abs(kl_to_uniform(weights.double()).item() - 0.5) < tol
    assert eta.item() == pytest.approx(brute_eta(R.double().cpu().numpy(), 0.5), rel=1e-4)
    weights, eta, v = creps_weights(R, features, 0.5)
    assert weights.dtype == v.dtype == dtype and v.device.type == device
    assert abs(kl_to_uniform(weights.double()).item() - 0.5) < tol
    match = (weights.double() @ features.double() - features.double().mean(0)).abs().max()
    assert match.item() < 10 * tol
    ours = creps_dual(eta.double(), v.double(), R.double(), features.double(), 0.5).item()
    best = brute_creps(R.double().cpu(), features.double().cpu(), 0.5)
    assert ours <= best + 10 * tol * abs(best)


@pytest.mark.parametrize("device", core_devices())
@pytest.mark.parametrize("dtype, rtol", [(torch.float32, 1e-4), (torch.float64, 1e-10)])
def test_weighted_fit_in_each_dtype_and_device_matches_numpy(dtype, rtol, device):
    rng = np.random.default_rng(14)
    theta = rng.normal(size=(60, 3))
    context = np.c_[rng.uniform(-1, 1, size=(60, 1)), np.ones(60)]
    w = rng.uniform(size=60)
    d = w / w.sum()
    # Weighted least squares and the weighted residual scatter, written out in NumPy.
    B = np.linalg.solve(context.T @ (d[:, None] * context), context.T @ (d[:, None] * theta))
    residual = theta - context @ B
    cov_ref = residual.T @ (d[:, None] * residual)
    A, cov = weighted_fit(torch.tensor(theta, dtype=dtype, device=device),
                          torch.tensor(w, dtype=dtype, device=device),
                          torch.tensor(context, dtype=dtype, device=device))
    assert A.dtype == cov.dtype == dtype and A.device.type == device
    np.testing.assert_allclose(A.double().cpu().numpy(), B.T, rtol=rtol, atol=rtol)
    np.testing.assert_allclose(cov.double().cpu().numpy(), cov_ref, rtol=rtol, atol=rtol)


@pytest.mark.parametrize("device", core_devices())
@pytest.mark.parametrize("dtype, rtol", [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_mixture_shares_in_each_dtype_and_device_match_numpy(dtype, rtol, device):
    """The E-step of a mixture: responsibilities (softmax of log w_k + log π_k, in NumPy)
    times the brute-force REPS weights; per component, each owner's own REPS weights."""
    from vptorch.objectives import em_shares, per_component_shares

    rng = np.random.default_rng(15)
    R = rng.normal(size=30) * 4.0
    log_joint = rng.normal(size=(30, 3)) * 5.0
    responsibilities = np.exp(log_joint - log_joint.max(1, keepdims=True))
    responsibilities /= responsibilities.sum(1, keepdims=True)
    d = np.exp((R - R.max()) / brute_eta(R, 0.5))
    expected = (d / d.sum())[:, None] * responsibilities
    shares, eta = em_shares(torch.tensor(R, dtype=dtype, device=device),
                            torch.tensor(log_joint, dtype=dtype, device=device), 0.5)
    assert shares.dtype == dtype and shares.device.type == device and eta.dtype == dtype
    np.testing.assert_allclose(shares.double().cpu().numpy(), expected, rtol=1e-5 + rtol,
                               atol=1e-9)
    owners = np.arange(30) % 3
    shares, eta = per_component_shares(torch.tensor(R, dtype=dtype, device=device),
                                       torch.tensor(owners, device=device), 3, 0.5)
    assert shares.dtype == eta.dtype == dtype and eta.shape == (3,)
    for k in range(3):
        mine = owners == k
        dk = np.exp((R[mine] - R[mine].max()) / brute_eta(R[mine], 0.5))
        np.testing.assert_allclose(shares[mine, k].double().cpu().numpy(), dk / dk.sum(),
                                   rtol=1e-5 + rtol)
        assert (shares[~mine, k] == 0).all()


@pytest.mark.parametrize("features, match", [
    (torch.ones(7, 2), r"features must have shape \(6, F\) with F >= 1, got \(7, 2\)"),
    (torch.ones(6), r"features must have shape \(6, F\) with F >= 1, got \(6,\)"),
    (torch.ones(6, 0), r"features must have shape \(6, F\) with F >= 1, got \(6, 0\)"),
    (torch.full((6, 2), float("nan")), "features must be finite"),
])
def test_creps_weights_names_features_of_the_wrong_form(features, match):
    with pytest.raises(ValueError, match=match):
        creps_weights(torch.arange(6.0), features, 0.5)
