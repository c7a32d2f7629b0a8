"""Via-points at uncertain times against a brute-force dense integral, the fixed-time limit
and rejection sampling of (θ, t)."""

import math

import numpy as np
import pytest
import torch
from scipy import stats

from vptorch import DMP, DMPPolicy, MixturePolicy, ViaPoint
from vptorch.timing import TimeMixture, uncertain_time_mixture


def brute_force(policy, via, fine=4_001):
    """The mixture's mean and covariance by a fine Simpson rule over t, in NumPy float64:
    for every t the textbook Gaussian conditioning on dense M_t from DMP.linear_map."""
    dmp = policy.dmp
    if via.time_window is not None:
        lo, hi = via.time_window
        prior = lambda t: np.ones_like(t)  # noqa: E731
    else:
        lo, hi = max(0.0, via.time - 5 * via.time_std), min(dmp.duration,
                                                            via.time + 5 * via.time_std)
        prior = lambda t: stats.norm.pdf(t, via.time, via.time_std)  # noqa: E731
    t = np.linspace(lo, hi, fine)
    M, c = dmp.linear_map(torch.tensor(t), policy.y0, derivative=via.derivative)
    dofs = list(range(dmp.num_dofs)) if via.dofs is None else via.dofs
    H, c = M.numpy()[:, dofs], c.numpy()[:, dofs]  # (n, d, P), (n, d)
    mu = policy.mean.numpy()
    S = policy.covariance_matrix.numpy()
    y = via.position.numpy()
    R = np.diag(via.variance.numpy())
    cov_y = H @ S @ H.transpose(0, 2, 1) + R
    resid = y - (H @ mu) - c
    gain = np.linalg.solve(cov_y, H @ S).transpose(0, 2, 1)  # (n, P, d)
    means = mu + np.einsum("npd,nd->np", gain, resid)
    covs = S - gain @ H @ S
    log_lik = -0.5 * (np.einsum("nd,nd->n", resid, np.linalg.solve(cov_y, resid[..., None])
                                [..., 0]) + np.linalg.slogdet(cov_y)[1])
    density = prior(t) * np.exp(log_lik - log_lik.max())  # ∝ p(t | y*)
    simpson = np.ones(fine)
    simpson[1:-1:2], simpson[2:-1:2] = 4, 2
    w = simpson * density
    w /= w.sum()
    mean = w @ means
    cov = np.einsum("n,npq->pq", w, covs) + np.einsum("n,np,nq->pq", w, means - mean,
                                                       means - mean)
    return mean, cov, t, density / np.trapezoid(density, t)


def letters_like_prior():
    dmp = DMP(2, 10)
    return DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                y0=torch.tensor([0.1, -0.2]))


@pytest.mark.parametrize("via", [
    ViaPoint(0.5, [0.3, -0.2], 0.05, time_std=0.05),
    ViaPoint(0.97, [0.5, 0.1], 0.05, time_std=0.05),  # truncated by the movement's end
    ViaPoint(0.0, [0.4], 0.05, dofs=[1], time_window=(0.2, 0.6)),
    ViaPoint(0.5, [1.0, -1.0], 0.1, derivative=1, time_std=0.03),
])
def test_mixture_moments_match_a_brute_force_dense_integral(via):
    policy = letters_like_prior()
    posterior = policy.condition([via])
    mean, cov, _, _ = brute_force(policy, via)
    np.testing.assert_allclose(posterior.mean.numpy(), mean, rtol=1e-6,
                               atol=1e-6 * np.abs(mean).max())
    np.testing.assert_allclose(posterior.covariance_matrix.numpy(), cov, rtol=1e-6,
                               atol=1e-6 * np.abs(cov).max())


def test_the_time_posterior_is_the_brute_force_density():
    policy = letters_like_prior()
    via = ViaPoint(0.0, [0.3, -0.1], 0.02, time_window=(0.1, 0.9))
    mixture = policy.via_point_time_posterior(via)
    _, _, t, density = brute_force(policy, via)  # ∫ = 1 on the fine grid
    at_nodes = np.interp(mixture.times.numpy(), t, density)
    np.testing.assert_allclose(mixture.density.numpy(), at_nodes, rtol=1e-4,
                               atol=1e-6 * density.max())
    assert mixture.weights.sum().item() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.filterwarnings("ignore:via_points .* at t = 0 cannot move the policy")  # t = 0
@pytest.mark.parametrize("time", [0.0, 0.4, 1.0])  # the movement's ends truncate it
@pytest.mark.parametrize("time_std", [1e-12, 1e-30, 1e-300])  # 1e-30: 0.4 ± 5e-30 is 0.4
def test_a_vanishing_time_std_recovers_the_fixed_time_posterior(time, time_std):
    policy = letters_like_prior()
    fixed = policy.condition([ViaPoint(time, [0.3, -0.2], 0.01)])
    blurred = policy.condition([ViaPoint(time, [0.3, -0.2], 0.01, time_std=time_std)])
    torch.testing.assert_close(blurred.mean, fixed.mean, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(blurred.covariance_matrix, fixed.covariance_matrix, rtol=1e-9,
                               atol=1e-9 * fixed.covariance_matrix.abs().max().item())
    # A mixture's weights follow the fixed-time marginal likelihoods too.
    other = policy.condition([ViaPoint(0.7, [0.1, 0.1], 0.01)])
    mixture = MixturePolicy(torch.zeros(2), [policy, other])
    at_fixed = mixture.condition([ViaPoint(time, [0.3, -0.2], 0.01)])
    at_blurred = mixture.condition([ViaPoint(time, [0.3, -0.2], 0.01, time_std=time_std)],
                                   max_components=2)
    torch.testing.assert_close(at_blurred.weights, at_fixed.weights, rtol=1e-9, atol=1e-12)


def test_the_moments_match_rejection_sampling_of_theta_and_time():
    """Draw (θ, t) from the prior, keep each with probability N(y*; y(t; θ), σ_y) / max: the
    kept θ are exact posterior samples. Mean within 3 standard errors, covariance too."""
    dmp = DMP(1, 3)
    policy = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=25.0,
                                  y0=torch.zeros(1))
    via = ViaPoint(0.5, [0.6], 0.01, time_std=0.1)
    posterior = policy.condition([via])
    g = torch.Generator().manual_seed(0)
    n = 2_000_000
    theta = policy.sample((n,), generator=g)
    # Times from the truncated normal, on a 2,001-point grid (the map is cached per time;
    # the grid's error, ~1e-7 in the moments, is far below the sampling error).
    grid = torch.linspace(0, 1, 2001)
    prior = torch.exp(-0.5 * ((grid - via.time) / via.time_std) ** 2)
    t_index = torch.multinomial(prior / prior.sum(), n, replacement=True, generator=g)
    M, c = dmp.linear_map(grid, policy.y0)  # (2001, 1, P)
    y = (M[t_index] @ theta.unsqueeze(-1)).squeeze(-1) + c[t_index]
    accept = torch.rand(n, generator=g) < torch.exp(-0.5 * (y[:, 0] - 0.6) ** 2 / 0.01)
    kept = theta[accept]
    assert len(kept) > 20_000
    mean, cov = posterior.mean, posterior.covariance_matrix
    k = 3.0
    se_mean = (cov.diagonal() / len(kept)).sqrt()
    assert torch.all((kept.mean(0) - mean).abs() <= k * se_mean)
    emp = torch.cov(kept.T)
    d = cov.diagonal()
    se_cov = ((d[:, None] * d[None, :] + cov**2) / len(kept)).sqrt()
    assert torch.all((emp - cov).abs() <= k * se_cov)


def test_bad_timings_are_named():
    with pytest.raises(ValueError, match="time_std must be finite and > 0"):
        ViaPoint(0.5, [1.0], 0.1, time_std=0.0)
    with pytest.raises(ValueError, match="time_window must be"):
        ViaPoint(0.5, [1.0], 0.1, time_window=(0.6, 0.2))
    with pytest.raises(ValueError, match="not both"):
        ViaPoint(0.5, [1.0], 0.1, time_std=0.1, time_window=(0.1, 0.2))
    policy = letters_like_prior()
    with pytest.raises(ValueError, match="outside the movement"):
        policy.condition([ViaPoint(0.5, [1.0, 1.0], 0.1, time_window=(2.0, 3.0))])
    with pytest.raises(ValueError, match="time_std or time_window"):
        policy.via_point_time_posterior(ViaPoint(0.5, [1.0, 1.0], 0.1))
    for nodes in (0, 2.5, True, "33"):
        with pytest.raises(ValueError, match="nodes must be an integer >= 1"):
            policy.via_point_time_posterior(ViaPoint(0.5, [1.0, 1.0], 0.1, time_std=0.1),
                                            nodes=nodes)
    # 10⁵ nodes asked NumPy's rule for 75 GiB, 10⁹ hung the process; the most is taken.
    uncertain = ViaPoint(0.5, [1.0, 1.0], 0.1, time_std=0.1)
    for nodes in (1001, 10**9):
        for call in (lambda n: policy.via_point_time_posterior(uncertain, nodes=n),
                     lambda n: MixturePolicy(torch.zeros(1), [policy]).condition(
                         [uncertain], nodes=n, max_components=1)):
            with pytest.raises(ValueError, match=rf"nodes must be at most 1000 \(the "
                                                 rf"quadrature's .*\), got {nodes}"):
                call(nodes)
    with pytest.raises(ValueError, match="nodes must be at most 1000"):  # checked up front
        MixturePolicy(torch.zeros(1), [policy]).condition([ViaPoint(0.5, [1.0, 1.0], 0.1)],
                                                          nodes=10**9)
    assert policy.via_point_time_posterior(uncertain, nodes=1000).times.shape == (1000,)
    assert math.isfinite(policy.condition([ViaPoint(0.5, [1e4, 1e4], 0.1, time_std=0.1)])
                         .mean.abs().max().item())  # a far via-point: no underflow to NaN


def test_the_timing_functions_name_what_they_cannot_take():
    """time_grid and uncertain_time_mixture (public in vptorch.timing) raised "unsupported
    operand type(s) for *: 'float' and 'NoneType'" for a fixed time, an AttributeError for
    a mixture or a non-via-point, and time_grid gave NaN times for a NaN duration."""
    from vptorch.timing import time_grid

    policy = letters_like_prior()
    fixed = ViaPoint(0.5, [1.0, 1.0], 0.1)
    blurred = ViaPoint(0.5, [1.0, 1.0], 0.1, time_std=0.1)
    for via, error, got in ((fixed, ValueError, "got one at the fixed time 0.5"),
                            (3, TypeError, "got int"), (None, TypeError, "got NoneType")):
        # One check for these and the policies' via_point_time_posterior, which raised a
        # ValueError where these raised a TypeError for the same fixed-time via-point.
        for call in (lambda v: time_grid(v, 1.0), lambda v: uncertain_time_mixture(policy, v),
                     policy.via_point_time_posterior,
                     MixturePolicy(torch.zeros(2), [policy, policy]).via_point_time_posterior):
            with pytest.raises(error, match="via must be a ViaPoint with time_std or "
                                            f"time_window, {got}"):
                call(via)
    for duration in (float("nan"), 0.0, -1.0):
        with pytest.raises(ValueError, match="duration must be finite and > 0"):
            time_grid(blurred, duration)
    mixture = MixturePolicy(torch.zeros(2), [policy, policy])
    with pytest.raises(TypeError, match="policy must be a DMPPolicy, got MixturePolicy"):
        uncertain_time_mixture(mixture, blurred)
    # Where they are defined: 33 Gauss–Legendre nodes on 0.5 ± 5 σ_t, inside [0, 1].
    times, log_quadrature, _ = time_grid(blurred, 1.0)
    assert times.shape == (33,) and 0.0 <= float(times.min()) < float(times.max()) <= 1.0
    assert float(log_quadrature.exp().sum()) == pytest.approx(1.0, rel=1e-12)  # ∫ dt on [0, 1]


def test_merging_cuts_the_nodes_into_consecutive_groups_of_equal_mass():
    """Eight nodes of equal weight into four groups: nodes (0, 1), (2, 3), (4, 5), (6, 7),
    each the moment-matched Gaussian of its pair (NumPy), each of weight 1/4."""
    from vptorch.timing import TimeMixture

    rng = np.random.default_rng(4)
    G, P = 8, 3
    means = torch.tensor(rng.normal(size=(G, P, 1)))
    X = rng.normal(size=(G, P, P))
    covariances = torch.tensor(X @ X.transpose(0, 2, 1) + np.eye(P))
    times = torch.linspace(0.1, 0.8, G, dtype=torch.float64)
    log_w = torch.full((G,), -math.log(G), dtype=torch.float64)
    mixture = TimeMixture(times, log_w, means, covariances, torch.ones(G), torch.tensor(0.0))
    log_weights, merged_means, merged_covariances = mixture.merged(4, torch.ones(1))
    np.testing.assert_allclose(log_weights.exp().numpy(), np.full(4, 0.25), rtol=1e-15)
    for k in range(4):
        pair = means[2 * k:2 * k + 2, :, 0].numpy()
        mean = pair.mean(0)
        spread = pair - mean
        cov = covariances[2 * k:2 * k + 2].numpy().mean(0) + spread.T @ spread / 2
        np.testing.assert_allclose(merged_means[k, :, 0].numpy(), mean, rtol=1e-13)
        np.testing.assert_allclose(merged_covariances[k].numpy(), cov, rtol=1e-13)


@pytest.mark.parametrize("variance", [1e-30, 1e-300])
def test_an_uncertain_time_after_a_near_exact_via_point_keeps_it_pinned(variance):
    """The moments' covariance form Σ − Σ Hᵀ S⁻¹ H Σ rounds a pinned direction (variance
    1e-31 of ‖Σ‖ = 100) to ±eps ‖Σ‖: Σ̄ had an eigenvalue of −3e-15 and the conditioning
    raised "covariance_matrix must be positive definite". Its factor now comes from the
    fixed-time posteriors' square roots (a QR of the stacked factors), which must equal the
    covariance form's Σ̄ to rounding: two derivations of the same moments."""
    dmp = DMP(2, 10)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.zeros(2))
    pinned = prior.condition([ViaPoint(0.5, [0.5, 0.3], variance)])
    via = ViaPoint(0.5, [0.5, 0.3], 1e-4, time_std=0.1)
    posterior = pinned.condition([via])
    mean, cov = posterior.trajectory_moments(torch.tensor([0.5], dtype=torch.float64))
    torch.testing.assert_close(mean[0], torch.tensor([0.5, 0.3], dtype=torch.float64),
                               rtol=0, atol=1e-12)
    assert float(cov[0].diagonal().max()) < 1e-29  # still pinned (the prior's: 100)
    mixture = uncertain_time_mixture(pinned, via)
    mean_matrix, covariance = mixture.moments(pinned.context)
    assert float(torch.linalg.eigvalsh(covariance)[0]) < 0  # why Cholesky failed
    L = posterior.scale_tril
    assert bool((L.diagonal() > 0).all())
    torch.testing.assert_close(L @ L.mT, covariance, rtol=0,
                               atol=1e-13 * float(covariance.abs().max()))
    torch.testing.assert_close(posterior.mean_matrix, mean_matrix, rtol=0, atol=0)


@pytest.mark.parametrize("max_components", [None, 4, 2])
def test_a_mixture_conditions_an_uncertain_time_after_a_near_exact_via_point(max_components):
    """The same failure in a MixturePolicy: each component's merged covariance (or, with no
    cap, each node's) is in the covariance form and failed its Cholesky. Each component's
    factor must equal its covariance form to rounding, keep the point pinned, and the
    weights stay those of the merged mixture."""
    dmp = DMP(2, 10)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.zeros(2))
    other = prior.condition([ViaPoint(0.5, [-0.5, 0.3], 1e-2)])
    pinned = MixturePolicy(torch.zeros(2), [prior, other]).condition(
        [ViaPoint(0.5, [0.5, 0.3], 1e-30)])
    via = ViaPoint(0.5, [0.5, 0.3], 1e-4, time_std=0.1)
    posterior = pinned.condition([via], max_components=max_components)
    per = 33 if max_components is None else max_components // 2
    expected_logits, expected_means, expected_covariances, failing = [], [], [], 0
    for log_w, component in zip(pinned.logits, pinned.components, strict=True):
        times = uncertain_time_mixture(component, via)
        log_nodes, means, covariances = times.merged(per, component.context)
        expected_logits.append(log_w + times.log_evidence + log_nodes)
        expected_means.append(means)
        expected_covariances.append(covariances)
        failing += int((torch.linalg.cholesky_ex(covariances)[1] != 0).sum())
    assert failing > 0  # the case this test is for
    logits = torch.cat(expected_logits)
    torch.testing.assert_close(posterior.logits, logits - torch.logsumexp(logits, 0),
                               rtol=0, atol=1e-14)  # MixturePolicy normalises once more
    t = torch.tensor([0.5], dtype=torch.float64)
    for component, mean_matrix, covariance in zip(
            posterior.components, torch.cat(expected_means), torch.cat(expected_covariances),
            strict=True):
        L = component.scale_tril
        assert bool((L.diagonal() > 0).all())
        torch.testing.assert_close(L @ L.mT, covariance, rtol=0,
                                   atol=1e-13 * float(covariance.abs().max()))
        torch.testing.assert_close(component.mean_matrix, mean_matrix, rtol=0, atol=0)
        mean, cov = component.trajectory_moments(t)
        # Still pinned (the prior's variance: 100): 1e-30 where the factor came from the
        # square roots, ~1e-20 where the covariance form's Cholesky passed.
        assert float(cov[0].diagonal().max()) < 1e-16
        torch.testing.assert_close(mean[0], torch.tensor([0.5, 0.3], dtype=torch.float64),
                                   rtol=0, atol=1e-12)


def test_groups_name_each_nodes_merged_component_and_share():
    """By hand, from the rule (cut at the nodes' mass midpoints into equal-mass groups):
    weights (0, 0.9, 0.1, 0) in 3 groups put the first zero node alone in group 0, which
    merged leaves out, and so for the middle group of (0.5, 0, 0.5, 0); G or more groups
    keep every node."""
    P = 2
    mixture = TimeMixture(
        torch.tensor([0.2, 0.4, 0.6, 0.8], dtype=torch.float64),
        torch.tensor([0.0, 0.9, 0.1, 0.0], dtype=torch.float64).log(),
        torch.arange(4 * P, dtype=torch.float64).reshape(4, P, 1),
        torch.eye(P, dtype=torch.float64).expand(4, P, P).clone(),
        torch.ones(4, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64))
    group, shares = mixture.groups(3)  # midpoints 0, 0.45, 0.95, 1
    assert group.tolist() == [-1, 0, 1, 1]
    assert shares.tolist() == [0.0, 1.0, 1.0, 0.0]
    assert mixture.merged(3, torch.ones(1, dtype=torch.float64))[0].shape == (2,)
    middle = mixture._replace(log_weights=torch.tensor([0.5, 0.0, 0.5, 0.0]).double().log())
    group, shares = middle.groups(3)  # midpoints 0.25, 0.5, 0.75, 1: the middle group empty
    assert group.tolist() == [0, -1, 1, 1]
    assert shares.tolist() == [1.0, 0.0, 1.0, 0.0]
    mixture = mixture._replace(log_weights=torch.tensor([0.3, 0.3, 0.4, 0.0]).double().log())
    group, shares = mixture.groups(2)  # midpoints 0.15, 0.45, 0.8, 1: {0, 1} and {2, 3}
    assert group.tolist() == [0, 0, 1, 1]
    torch.testing.assert_close(shares, torch.tensor([0.5, 0.5, 1.0, 0.0], dtype=torch.float64))
    means = mixture.merged(2, torch.ones(1, dtype=torch.float64))[1]
    torch.testing.assert_close(means[:, :, 0], torch.tensor([[1.0, 2.0], [4.0, 5.0]],
                                                            dtype=torch.float64))
    group, shares = mixture.groups(4)
    assert group.tolist() == [0, 1, 2, 3] and shares.tolist() == [1.0] * 4


def test_a_via_point_whose_likelihood_underflows_everywhere_is_named():
    """At 1e300 (about 1e154 predictive standard deviations and more) every node's
    log-likelihood is −inf in float64: the weights were 0 / 0, the conditioning raised
    "torch.cat(): expected a non-empty list of Tensors" and the time posterior was NaN."""
    dmp = DMP(2, 10)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.zeros(2))
    far = ViaPoint(0.5, [1e300, 0.0], 1e-6, time_std=0.1)
    message = r"the via-point at about t = 0.5 \(position \[1e\+300, 0.0\]\) lies so far"
    with pytest.raises(ValueError, match=message):
        prior.condition([far])
    with pytest.raises(ValueError, match=message):
        prior.via_point_time_posterior(far)
    mixture = MixturePolicy(torch.zeros(2), [prior, prior.condition(
        [ViaPoint(0.5, [1.0, 0.0], 1e-2)])])
    message = r"the via-points \(t = 0.5, position \[1e\+300, 0.0\]\) lie so far from every"
    for via in (far, ViaPoint(0.5, [1e300, 0.0], 1e-6)):  # uncertain and fixed time
        with pytest.raises(ValueError, match=message):
            mixture.condition([via], max_components=4)
    with pytest.raises(ValueError, match=message):
        mixture.via_point_time_posterior(far)


@pytest.mark.parametrize("max_components", [None, 8])
def test_a_component_the_via_point_cannot_reach_gets_weight_0(max_components):
    """A via-point 1e158 away: −inf log-likelihood under a narrow component, finite under a
    wide one (variances 1e200). The exact posterior is then the wide one's alone: the
    narrow one had NaN node weights, which failed the uncapped conditioning ("logits must
    be finite") and made the time posterior's density NaN."""
    dmp = DMP(2, 10)
    wide = DMPPolicy.from_prior(dmp, goal_variance=1e200, weight_variance=1e200,
                                y0=torch.zeros(2))
    narrow = DMPPolicy.from_prior(dmp, goal_variance=1e-2, weight_variance=1e-2,
                                  y0=torch.zeros(2))
    via = ViaPoint(0.5, [1e158, 0.0], 1e-6, time_std=0.1)
    both = MixturePolicy(torch.tensor([0.3, -0.3]), [narrow, wide])
    alone = MixturePolicy(torch.zeros(1), [wide])
    posterior = both.condition([via], max_components=max_components)
    expected = alone.condition([via], max_components=max_components and max_components // 2)
    torch.testing.assert_close(posterior.logits, expected.logits, rtol=0, atol=0)
    for a, b in zip(posterior.components, expected.components, strict=True):
        torch.testing.assert_close(a.mean_matrix, b.mean_matrix, rtol=0, atol=0)
        torch.testing.assert_close(a.scale_tril, b.scale_tril, rtol=0, atol=0)
    when, when_alone = both.via_point_time_posterior(via), wide.via_point_time_posterior(via)
    torch.testing.assert_close(when.density, when_alone.density, rtol=1e-12, atol=0)
    torch.testing.assert_close(when.log_weights, when_alone.log_weights, rtol=1e-12, atol=0)
    # The whole mixture's evidence: the wide component's, at its prior weight.
    torch.testing.assert_close(when.log_evidence, when_alone.log_evidence
                               + torch.log_softmax(both.logits, 0)[1], rtol=1e-14, atol=0)


def test_a_batch_of_policies_or_start_states_is_refused_by_name():
    """The time mixture conditions one policy from one start: a batched start state gave
    torch's "output with shape [33, 2] doesn't match the broadcast shape [2, 33, 2]"."""
    dmp = DMP(2, 5)
    via = ViaPoint(0.5, [1.0, 1.0], 1e-2, time_std=0.1)
    starts = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0,
                                  y0=torch.zeros(3, 2))
    for policy in (starts, MixturePolicy(torch.zeros(1), [starts])):
        with pytest.raises(NotImplementedError, match=r"one start state at a time; this "
                           r"policy's y0 and yd0 have batch shape \(3,\)"):
            policy.condition([via])
    batch = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0,
                                 y0=torch.zeros(2)).expand((4,))
    with pytest.raises(NotImplementedError, match=r"batch shape \(4,\)"):
        batch.condition([via])
