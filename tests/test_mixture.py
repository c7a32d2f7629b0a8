"""MixturePolicy against a dense NumPy reference: the joint Gaussian of each component and
weights from the marginal likelihoods; log-space weights; sampling and densities."""

import numpy as np
import pytest
import torch
from conftest import assert_sample_moments, ode_solve
from scipy import stats

from vptorch import DMP, DMPPolicy, MixturePolicy, ViaPoint


def two_modes(rng):
    dmp = DMP(2, 5)
    P = dmp.num_params
    comps = []
    for shift in (-1.0, 1.0):
        X = rng.normal(size=(P, P))
        comps.append(DMPPolicy(dmp, torch.tensor(rng.normal(size=(P, 1)) + shift),
                               torch.tensor(0.05 * (X @ X.T / P + np.eye(P))),
                               y0=torch.tensor([0.1, 0.2])))
    return MixturePolicy(torch.tensor([0.3, -0.2]), comps)


def dense_observations(mixture, vias):
    """H, c, y*, R of the via-points, in NumPy from DMP.linear_map."""
    dmp = mixture.dmp
    first = mixture.components[0]
    rows, offs, ys, noise = [], [], [], []
    for v in vias:
        M, c = dmp.linear_map(torch.tensor([v.time]), first.y0, derivative=v.derivative)
        dofs = range(dmp.num_dofs) if v.dofs is None else v.dofs
        for i, d in enumerate(dofs):
            rows.append(M[0, d].numpy())
            offs.append(c[0, d].item())
            ys.append(v.position[i].item())
            noise.append(v.variance[i].item())
    return np.array(rows), np.array(offs), np.array(ys), np.diag(noise)


def dense_evidence(mixture, vias):
    """log N(y*; H μ_k + c, H Σ_k Hᵀ + R) of each component, by SciPy."""
    H, c, y, R = dense_observations(mixture, vias)
    return np.array([stats.multivariate_normal(H @ comp.mean.numpy() + c, H @ comp.
                     covariance_matrix.numpy() @ H.T + R).logpdf(y)
                     for comp in mixture.components])


def dense(mixture, vias):
    """Per component, the textbook conditioning of the joint Gaussian of (θ, y*), and the
    posterior weights w_k N(y*; m_k, C_k) / Z, all in NumPy from DMP.linear_map."""
    H, c, y, R = dense_observations(mixture, vias)
    log_w, means, covs = [], [], []
    w0 = np.exp(mixture.logits.numpy())
    for k, comp in enumerate(mixture.components):
        mu, S = comp.mean.numpy(), comp.covariance_matrix.numpy()
        C = H @ S @ H.T + R
        log_w.append(np.log(w0[k]) + stats.multivariate_normal(H @ mu + c, C).logpdf(y))
        gain = S @ H.T @ np.linalg.inv(C)
        means.append(mu + gain @ (y - H @ mu - c))
        covs.append(S - gain @ H @ S)
    log_w = np.array(log_w)
    return np.exp(log_w - np.logaddexp.reduce(log_w)), means, covs


def assert_matches_dense(posterior, prior_mixture, vias, *, covariance_rtol=1e-9):
    """``posterior`` against :func:`dense` conditioning of ``prior_mixture`` on ``vias``."""
    w, means, covs = dense(prior_mixture, vias)
    np.testing.assert_allclose(posterior.weights.numpy(), w, rtol=1e-9, atol=1e-15)
    for k, comp in enumerate(posterior.components):
        np.testing.assert_allclose(comp.mean.numpy(), means[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(comp.covariance_matrix.numpy(), covs[k],
                                   rtol=covariance_rtol, atol=1e-12)


def test_conditioning_matches_the_dense_reference():
    mixture = two_modes(np.random.default_rng(0))
    vias = [ViaPoint(0.4, [0.5, -0.3], 0.05), ViaPoint(0.8, [1.0], 0.02, dofs=[1])]
    posterior = mixture.condition(vias)
    assert_matches_dense(posterior, mixture, vias)


def test_the_marginal_log_likelihoods_are_the_via_points_densities():
    mixture = two_modes(np.random.default_rng(0))
    vias = [ViaPoint(0.4, [0.5, -0.3], 0.05), ViaPoint(0.8, [1.0], 0.02, dofs=[1])]
    np.testing.assert_allclose(mixture.marginal_log_likelihoods(vias).numpy(),
                               dense_evidence(mixture, vias), rtol=1e-10)


def test_joint_equals_sequential_and_a_via_point_picks_a_mode():
    mixture = two_modes(np.random.default_rng(1))
    vias = [ViaPoint(0.3, [0.2, 0.1], 0.01), ViaPoint(0.7, [-0.4, 0.3], 0.01)]
    joint = mixture.condition(vias)
    one_by_one = mixture.condition(vias[:1]).condition(vias[1:])
    torch.testing.assert_close(joint.weights, one_by_one.weights, rtol=1e-9, atol=1e-14)
    for a, b in zip(joint.components, one_by_one.components, strict=True):
        torch.testing.assert_close(a.mean, b.mean, rtol=1e-9, atol=1e-11)
    # Points of component 1's own mean path move (nearly) all weight to it (these random
    # components overlap widely, so one point is not decisive here; four are).
    t = torch.tensor([0.2, 0.4, 0.6, 0.8])
    on_1 = mixture.components[1].mean_trajectory(t)
    chosen = mixture.condition([ViaPoint(float(s), p, 1e-4) for s, p in zip(t, on_1,
                                                                             strict=True)])
    assert chosen.weights[1] > 0.99
    ratio = chosen.weights[1] / chosen.weights[0]
    assert ratio.item() == pytest.approx(
        float(torch.exp(chosen.logits[1] - chosen.logits[0])), rel=1e-12)


def test_a_fallback_component_is_exact_and_takes_the_weight_only_when_nothing_else_explains():
    mixture = two_modes(np.random.default_rng(0))
    prior = DMPPolicy.from_prior(mixture.dmp, goal_variance=4.0, weight_variance=400.0,
                                 y0=mixture.components[0].y0)
    lam = 0.01
    # The reference: the same K + 1 components with weights (1 - λ) w_k and λ, in NumPy.
    w = np.exp(mixture.logits.numpy())
    widened = MixturePolicy(torch.tensor(np.log(np.r_[(1 - lam) * w, lam])),
                            [*mixture.components, prior])
    near = [ViaPoint(0.5, [-0.67, -1.27], 0.01)]  # on component 0's mean path
    far = [ViaPoint(0.5, [0.7, 4.0], 0.01)]  # > 10 σ from both, 2 σ from the prior
    for vias, fallback_share in ((near, (0, 1e-2)), (far, (0.99, 1))):
        posterior = mixture.condition(vias, fallback=prior, fallback_weight=lam)
        assert_matches_dense(posterior, widened, vias, covariance_rtol=1e-8)
        assert fallback_share[0] <= posterior.weights[-1] <= fallback_share[1]
    # Without a fallback the far via-point can only pick the less unlikely component.
    assert mixture.condition(far).num_components == 2
    with pytest.raises(ValueError, match="weight"):
        mixture.with_component(prior, 1.0)
    with pytest.raises(ValueError, match="fallback_weight must be finite and > 0"):
        mixture.condition(far, fallback=prior, fallback_weight=0.0)
    with pytest.raises(TypeError, match="fallback_weight must be a real number"):
        mixture.condition(far, fallback=prior, fallback_weight="a little")
    with pytest.raises(TypeError, match="fallback"):
        mixture.condition(far, fallback=mixture)


def test_a_via_point_ten_thousand_standard_deviations_away_keeps_finite_weights():
    mixture = two_modes(np.random.default_rng(2))
    far = ViaPoint(0.5, [1e4 * 30.0, 0.0], 1e-2)  # far outside both predictive spreads
    posterior = mixture.condition([far])
    assert torch.isfinite(posterior.logits).all() and torch.isfinite(posterior.weights).all()
    assert posterior.weights.sum().item() == pytest.approx(1.0, abs=1e-12)
    w, _, _ = dense(mixture, [far])
    np.testing.assert_allclose(posterior.weights.numpy(), w, rtol=1e-6, atol=1e-300)


def dense_uncertain_time(mixture, via, fine=4_001):
    """Brute force for a via-point at an uncertain time, in NumPy float64: for every t of a
    fine Simpson grid and every component, the textbook conditioning on dense M_t from
    DMP.linear_map; the components' evidences ∫ p(t) N(y*; m_t, C_t) dt / ∫ p(t) dt, the
    posterior weight of each original component and the whole mixture's mean and covariance."""
    dmp = mixture.dmp
    first = mixture.components[0]
    lo, hi = max(0.0, via.time - 5 * via.time_std), min(dmp.duration, via.time + 5 * via.time_std)
    t = np.linspace(lo, hi, fine)
    prior = stats.norm.pdf(t, via.time, via.time_std)
    simpson = np.ones(fine)
    simpson[1:-1:2], simpson[2:-1:2] = 4, 2
    simpson *= (t[1] - t[0]) / 3
    M, c = dmp.linear_map(torch.tensor(t), first.y0)
    H, c, y = M.numpy(), c.numpy(), via.position.numpy()
    R = np.diag(via.variance.numpy())
    log_evidence, moments = [], []
    for comp in mixture.components:
        mu, S = comp.mean.numpy(), comp.covariance_matrix.numpy()
        C = H @ S @ H.transpose(0, 2, 1) + R
        r = y - H @ mu - c
        log_lik = -0.5 * (np.einsum("nd,nd->n", r, np.linalg.solve(C, r[..., None])[..., 0])
                          + np.linalg.slogdet(C)[1] + len(y) * np.log(2 * np.pi))
        top = log_lik.max()
        log_evidence.append(top + np.log(simpson @ (prior * np.exp(log_lik - top)))
                            - np.log(simpson @ prior))
        gain = np.linalg.solve(C, H @ S).transpose(0, 2, 1)
        moments.append((simpson * prior * np.exp(log_lik - top),
                        mu + np.einsum("npd,nd->np", gain, r), S - gain @ H @ S))
    log_w = np.log(mixture.weights.numpy()) + np.array(log_evidence)
    w = np.exp(log_w - np.logaddexp.reduce(log_w))
    mean = sum(wk * (q @ m) / q.sum() for wk, (q, m, _) in zip(w, moments, strict=True))
    cov = sum(wk * (np.einsum("n,npq->pq", q, s) + np.einsum("n,np,nq->pq", q, m - mean, m - mean))
              / q.sum() for wk, (q, m, s) in zip(w, moments, strict=True))
    return w, np.array(log_evidence), mean, cov


@pytest.mark.parametrize("max_components", [None, 2, 8])
def test_a_via_point_at_an_uncertain_time_matches_the_dense_reference(max_components):
    mixture = two_modes(np.random.default_rng(5))
    via = ViaPoint(0.45, [0.3, -0.2], 0.05, time_std=0.08)
    posterior = mixture.condition([via], max_components=max_components)
    w, _, mean, cov = dense_uncertain_time(mixture, via)
    per = 33 if max_components is None else max(1, max_components // 2)
    assert posterior.num_components == 2 * per  # no group empty here
    # The posterior components are component 0's groups, then component 1's.
    origin = torch.arange(2).repeat_interleave(per)
    sums = [posterior.weights[origin == k].sum().item() for k in (0, 1)]
    np.testing.assert_allclose(sums, w, rtol=1e-6)
    np.testing.assert_allclose(posterior.mean.numpy(), mean, rtol=1e-6,
                               atol=1e-6 * np.abs(mean).max())
    np.testing.assert_allclose(posterior.covariance_matrix.numpy(), cov, rtol=1e-6,
                               atol=1e-6 * np.abs(cov).max())


def test_when_a_mixture_passes_an_uncertain_via_point_matches_the_dense_density():
    """p(t | y*) ∝ p(t) Σ_k w_k N(y*; H_t μ_k + c_t, H_t Σ_k H_tᵀ + S) at the nodes (dense,
    in NumPy), and the evidence is the brute-force Simpson one's mixture."""
    mixture = two_modes(np.random.default_rng(5))
    via = ViaPoint(0.45, [0.3, -0.2], 0.05, time_std=0.08)
    when = mixture.via_point_time_posterior(via)
    t = when.times.numpy()
    M, c = mixture.dmp.linear_map(when.times, mixture.components[0].y0)
    H, c, y = M.numpy(), c.numpy(), via.position.numpy()
    likelihood = 0.0
    for w, comp in zip(mixture.weights.numpy(), mixture.components, strict=True):
        S = comp.covariance_matrix.numpy()
        C = H @ S @ H.transpose(0, 2, 1) + np.diag(via.variance.numpy())
        likelihood = likelihood + w * np.array([
            stats.multivariate_normal(H[g] @ comp.mean.numpy() + c[g], C[g]).pdf(y)
            for g in range(len(t))])
    unnormalised = stats.norm.pdf(t, via.time, via.time_std) * likelihood
    ratio = when.density.numpy() / unnormalised
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-9)
    assert abs(float(when.log_weights.exp().sum()) - 1) < 1e-12
    _, log_evidence, _, _ = dense_uncertain_time(mixture, via)
    expected = np.logaddexp.reduce(np.log(mixture.weights.numpy()) + log_evidence)
    assert float(when.log_evidence) == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="time_std or time_window"):
        mixture.via_point_time_posterior(ViaPoint(0.45, [0.3, -0.2], 0.05))


def test_an_uncertain_time_gives_a_single_gaussian_its_mixture_over_times():
    """K = 1: the mixture's moments are DMPPolicy.condition's moment-matched Gaussian, its
    weights the time posterior, and its evidence the brute-force one."""
    mixture = two_modes(np.random.default_rng(6))
    policy = mixture.components[0]
    via = ViaPoint(0.6, [0.1, 0.4], 0.02, time_std=0.05)
    single = MixturePolicy(torch.zeros(1), [policy]).condition([via])
    matched = policy.condition([via])
    torch.testing.assert_close(single.mean, matched.mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(single.covariance_matrix, matched.covariance_matrix,
                               rtol=1e-10, atol=1e-12)
    times = policy.via_point_time_posterior(via)
    torch.testing.assert_close(single.logits, times.log_weights, rtol=1e-12, atol=1e-12)
    _, log_evidence, _, _ = dense_uncertain_time(MixturePolicy(torch.zeros(1), [policy]), via)
    assert times.log_evidence.item() == pytest.approx(log_evidence[0], rel=1e-7)
    # A vanishing time spread recovers the fixed-time posterior.
    sharp = MixturePolicy(torch.zeros(1), [policy]).condition(
        [ViaPoint(0.6, [0.1, 0.4], 0.02, time_std=1e-7)], max_components=1)
    fixed = policy.condition([ViaPoint(0.6, [0.1, 0.4], 0.02)])
    torch.testing.assert_close(sharp.components[0].mean, fixed.mean, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(sharp.components[0].covariance_matrix,
                               fixed.covariance_matrix, rtol=1e-8, atol=1e-10)


def test_a_far_via_point_at_an_uncertain_time_keeps_finite_weights():
    mixture = two_modes(np.random.default_rng(7))
    far = ViaPoint(0.5, [1e4 * 30.0, 0.0], 1e-2, time_std=0.1)
    posterior = mixture.condition([far], max_components=4)
    assert torch.isfinite(posterior.logits).all()
    assert posterior.weights.sum().item() == pytest.approx(1.0, abs=1e-12)


def test_sampling_log_prob_and_moments():
    mixture = two_modes(np.random.default_rng(3))
    samples = mixture.sample((60_000,), generator=torch.Generator().manual_seed(0))
    assert samples.shape == (60_000, mixture.event_shape[0])
    assert_sample_moments(samples, mixture.mean, mixture.covariance_matrix)
    theta = samples[:5]
    ref = np.logaddexp.reduce([np.log(w) + stats.multivariate_normal(
        c.mean.numpy(), c.covariance_matrix.numpy()).logpdf(theta.numpy())
        for w, c in zip(mixture.weights.numpy(), mixture.components, strict=True)], axis=0)
    np.testing.assert_allclose(mixture.log_prob(theta).numpy(), ref, rtol=1e-10)
    times = torch.linspace(0, 1, 7)
    mean, cov = mixture.trajectory_moments(times)
    paths = mixture.dmp.positions(samples, times, mixture.components[0].y0)
    assert_sample_moments(paths, mean, cov)
    assert mixture.has_rsample is False


def test_an_expanded_mixture_is_the_same_mixture_for_every_member():
    mixture = two_modes(np.random.default_rng(5))
    P = mixture.event_shape[0]
    batch = mixture.expand((3, 2))
    assert batch.batch_shape == (3, 2) and batch.expand(()).batch_shape == ()
    assert batch.mean.shape == (3, 2, P) and batch.variance.shape == (3, 2, P)
    samples = batch.sample((20_000,), generator=torch.Generator().manual_seed(1))
    assert samples.shape == (20_000, 3, 2, P)
    assert_sample_moments(samples, batch.mean, batch.covariance_matrix)
    # Members draw independently: the first entry of two members is uncorrelated.
    a, b = samples[:, 0, 0, 0], samples[:, 2, 1, 0]
    assert abs(float(torch.corrcoef(torch.stack([a, b]))[0, 1])) < 5 / 20_000**0.5
    theta = samples[:4, :1, :1]  # (4, 1, 1, P) broadcast against the batch
    ref = np.logaddexp.reduce([np.log(w) + stats.multivariate_normal(
        c.mean.numpy(), c.covariance_matrix.numpy()).logpdf(theta[:, 0, 0].numpy())
        for w, c in zip(mixture.weights.numpy(), mixture.components, strict=True)], axis=0)
    got = batch.log_prob(theta)
    assert got.shape == (4, 3, 2)
    np.testing.assert_allclose(got.numpy(), np.broadcast_to(ref[:, None, None], (4, 3, 2)),
                               rtol=1e-10)
    assert batch.log_prob(theta[0, 0, 0]).shape == (3, 2)
    with pytest.raises(ValueError, match="broadcast"):
        batch.log_prob(torch.zeros(4, P, dtype=torch.float64))
    # Conditioning gives every member the one exact posterior.
    vias = [ViaPoint(0.4, [0.3, -0.2], 1e-2)]
    posterior = batch.condition(vias)
    assert posterior.batch_shape == (3, 2)
    assert_matches_dense(posterior, mixture, vias)
    mean, cov = posterior.trajectory_moments(torch.linspace(0, 1, 5))
    assert mean.shape == (3, 2, 5, 2) and cov.shape == (3, 2, 5, 2, 2)
    with pytest.raises(NotImplementedError, match="discrete"):
        batch.rsample()


def test_bad_mixtures_are_named():
    mixture = two_modes(np.random.default_rng(4))
    a, b = mixture.components
    with pytest.raises(ValueError, match=r"logits must have shape \(2,\)"):
        MixturePolicy(torch.zeros(3), [a, b])
    with pytest.raises(TypeError, match="DMPPolicy"):
        MixturePolicy(torch.zeros(1), [object()])
    with pytest.raises(TypeError, match="components must be a sequence of DMPPolicy"):
        MixturePolicy(torch.zeros(1), a)
    with pytest.raises(TypeError, match="sample_shape must be a sequence of ints"):
        mixture.sample(3)
    with pytest.raises(ValueError, match="sample_shape must have non-negative sizes"):
        mixture.sample((-2,))
    with pytest.raises(TypeError, match="batch_shape must be a sequence of ints"):
        mixture.expand(None)
    with pytest.raises(TypeError, match="via_points must be a sequence of ViaPoint"):
        mixture.condition(0.5)
    other = DMPPolicy(a.dmp, a.mean_matrix, a.covariance_matrix, y0=torch.zeros(2))
    with pytest.raises(ValueError, match="start state"):
        MixturePolicy(torch.zeros(2), [a, other])
    # A DMP whose repr is the same (α_z shown to 6 digits) but whose maps are not: it was
    # mixed in, and sampled paths drew its θ through the first component's DMP.
    close = DMP(a.dmp.num_dofs, a.dmp.num_basis, alpha_z=a.dmp.alpha_z + 1e-7)
    assert repr(close) == repr(a.dmp)
    shifted = DMPPolicy(close, a.mean_matrix, a.covariance_matrix, y0=a.y0, yd0=a.yd0)
    with pytest.raises(ValueError, match=r"components\[1\] has another DMP than "
                                         r"components\[0\] \(alpha_z: .* vs .*; centers: "):
        MixturePolicy(torch.zeros(2), [a, shifted])
    equal = DMP.from_state_dict(a.dmp.state_dict())  # another object, the same maps
    MixturePolicy(torch.zeros(2), [a, DMPPolicy(equal, a.mean_matrix, a.covariance_matrix,
                                                y0=a.y0, yd0=a.yd0)])
    for bad in (0, 2.5, True, -1):
        with pytest.raises(ValueError, match="max_components must be an integer >= 1"):
            mixture.condition([ViaPoint(0.5, [0.0, 0.0], 0.1)], max_components=bad)
    # The mixture names itself (its component's message named a DMPPolicy).
    P = mixture.event_shape[0]
    checked = MixturePolicy(mixture.logits, mixture.components, validate_args=True)
    with pytest.raises(ValueError, match="support.*of the distribution MixturePolicy"):
        checked.log_prob(torch.full((P,), float("nan")))
    with pytest.raises(NotImplementedError, match="mode has no closed form"):
        _ = mixture.mode


def point_prior(task, weight_variance: float):
    """A task of the point and the prior its experiment uses (train/multimodal.py)."""
    return task, DMPPolicy.from_prior(task.dmp, goal_variance=0.01,
                                      weight_variance=weight_variance, y0=task.y0,
                                      goal_mean=[1.0, 0.0])


def obstacle_prior():
    from vptorch.envs import ObstacleTask

    return point_prior(ObstacleTask(), 400.0)


def test_the_obstacle_task_has_two_solutions_and_punishes_their_average():
    task, prior = obstacle_prior()
    # Two mirrored detours: θ's y-weights negated mirror the path across the x-axis.
    via_up = [ViaPoint(0.5, [0.5, 0.35], 1e-4)]
    up = prior.condition(via_up).mean
    down = up.clone().view(2, -1)
    down[1] = -down[1]
    down = down.reshape(-1)
    r_up, r_down, r_mid = task(torch.stack([up, down, 0.5 * (up + down)]))
    assert task.side(up[None]).item() == 1 and task.side(down[None]).item() == -1
    # The offset at the disc: the via-point's 0.35 (σ = 0.01, the path's point nearest
    # x = 0.5 on a 100-step grid), mirrored exactly.
    assert task.offset(up).item() == pytest.approx(0.35, abs=0.02)
    assert task.offset(down).item() == -task.offset(up).item()
    assert r_up.item() == pytest.approx(r_down.item(), rel=1e-12)  # symmetric
    assert r_mid < r_up - 1.0  # the average drives through the obstacle


def test_the_obstacle_reward_is_its_definition_on_the_ode_solution():
    """R = −(w_g ‖y(T) − g‖² + w_c mean_t max(0, r − ‖y(t) − c‖)² / r²) on paths integrated
    from Eq. (1) (DOP853), for paths near and through the disc; and the side is the sign
    of y at x = 0.5, however small (0.01 above or below the centre)."""
    task, prior = obstacle_prior()
    thetas = [prior.condition([ViaPoint(0.5, [0.5, y], 1e-6)]).mean for y in
              (0.35, 0.1, 0.01, -0.01, -0.3)]
    thetas.append(prior.sample(generator=torch.Generator().manual_seed(0)))
    rewards = task(torch.stack(thetas))
    for theta, reward in zip(thetas, rewards, strict=True):
        y, _, _ = ode_solve(task.dmp, theta.numpy(), task.times.numpy(), task.y0.numpy(),
                            np.zeros(2))
        miss = np.sum((y[-1] - [1.0, 0.0]) ** 2)
        depth = np.maximum(0.0, 0.2 - np.linalg.norm(y - [0.5, 0.0], axis=1))
        expected = -(100.0 * miss + 1000.0 * np.mean((depth / 0.2) ** 2))
        assert float(reward) == pytest.approx(expected, rel=1e-8, abs=1e-10)
    sides = task.side(torch.stack(thetas[:5])).tolist()
    assert sides == [1.0, 1.0, 1.0, -1.0, -1.0]
    assert abs(task.offset(thetas[2]).item() - 0.01) < 0.005


def gaps_prior():
    from vptorch.envs import GapsTask

    return point_prior(GapsTask(), 6400.0)


def test_the_gaps_reward_is_its_definition_on_the_ode_solution():
    """R = −(w_g ‖y(T) − g‖² + w_w (d / h)²), d the distance of the path's y at x = 0.5 (its
    grid point nearest it) outside the nearer gap, counted case by case on paths integrated
    from Eq. (1) (DOP853): in each gap, between them, beyond them, and a prior sample."""
    task, prior = gaps_prior()
    a, h = task.gap_offset, task.half_width
    wanted = (0.1, 0.115, -0.09, 0.0, 0.05, -0.2, 0.3)
    thetas = [prior.condition([ViaPoint(0.13, [0.5, y], 1e-8)]).mean for y in wanted]
    thetas.append(prior.sample(generator=torch.Generator().manual_seed(0)))
    rewards = task(torch.stack(thetas))
    cases = []
    for theta, reward in zip(thetas, rewards, strict=True):
        y, _, _ = ode_solve(task.dmp, theta.numpy(), task.times.numpy(), task.y0.numpy(),
                            np.zeros(2))
        at = y[np.argmin(np.abs(y[:, 0] - 0.5)), 1]
        if a - h <= at <= a + h or -a - h <= at <= -a + h:
            d, case = 0.0, "in a gap"
        elif -a + h < at < a - h:
            d, case = (a - h) - abs(at), "between"
        else:
            d, case = abs(at) - (a + h), "beyond"
        cases.append(case)
        miss = np.sum((y[-1] - [1.0, 0.0]) ** 2)
        expected = -(100.0 * miss + 10.0 * (d / h) ** 2)
        assert float(reward) == pytest.approx(expected, rel=1e-8, abs=1e-10), (at, case)
    assert cases[:7] == ["in a gap"] * 3 + ["between"] * 2 + ["beyond"] * 2
    assert task.side(torch.stack(thetas[:3])).tolist() == [1.0, 1.0, -1.0]
    assert task.gaps == [(a - h, a + h), (-a - h, -a + h)]


def test_the_tasks_geometry_is_the_stored_runs_and_the_wall_is_where_the_reward_says():
    """``geometry()`` gives the fields the stored runs' figures were drawn from, and the
    drawn wall's pieces cover exactly the heights where the reward's wall term is positive
    (d > 0 in the definition's cases, as in the test above), the gaps left open."""
    import json
    from pathlib import Path

    from vptorch.envs import GapsTask, ObstacleTask

    stored = Path(__file__).resolve().parents[1] / "results" / "reference"
    disc = json.loads((stored / "multimodal.json").read_text())["figure"]
    gaps = json.loads((stored / "multimodal_gaps.json").read_text())["figure"]
    assert ObstacleTask().geometry() == {k: disc[k] for k in ("center", "radius")}
    task = GapsTask()
    geometry = json.loads(json.dumps(task.geometry()))  # as a results file holds it
    assert geometry == {k: gaps[k] for k in ("wall", "gaps")}
    a, h = task.gap_offset, task.half_width
    pieces = task.wall_pieces(task.gaps, -0.4, 0.4)
    for y in np.linspace(-0.39, 0.39, 157):
        d = max(0.0, abs(abs(y) - a) - h)
        on_wall = any(low < y < high for low, high in pieces)
        assert on_wall == (d > 1e-12), y


def test_the_gaps_task_names_its_bad_settings():
    from vptorch.envs import GapsTask

    with pytest.raises(ValueError, match="half_width must be < gap_offset = 0.1"):
        GapsTask(half_width=0.1)
    with pytest.raises(ValueError, match="gap_offset must be finite and > 0"):
        GapsTask(gap_offset=-0.1)
    with pytest.raises(ValueError, match="the gaps task has no contexts"):
        GapsTask()(torch.zeros(1, GapsTask().num_params), torch.ones(1, 2))


def test_held_exploration_wider_than_the_gaps_stays_between_them_and_adapted_commits():
    """The fixed point docs/results.md derives: PI^BB with its exploration held (the paths'
    spread at the wall 0.15, above the gaps' spacing 0.1) keeps its mean between the gaps,
    |y| < a / 2 at the wall; REPS, whose covariance shrinks, ends in a gap (seeds 7–9)."""
    from vptorch import PolicySearch
    from vptorch.methods import PIBB

    task, prior = gaps_prior()
    spread = task.offset(prior.sample((4000,), generator=torch.Generator().manual_seed(0)))
    assert float(spread.std()) > task.gap_offset  # wider than the gaps' half-spacing
    for seed in (7, 8, 9):
        held = PolicySearch(prior, task, samples=100, method=PIBB(learning_rate=0.0),
                            seed=seed)
        held.run(15, progress=False)
        assert abs(float(task.offset(held.policy.mean))) < task.gap_offset / 2
        adapted = PolicySearch(prior, task, samples=100, epsilon=1.0, seed=seed,
                               fit_options={"min_variance": 1e-6})
        adapted.run(15, progress=False)
        y = abs(float(task.offset(adapted.policy.mean)))
        assert abs(y - task.gap_offset) <= task.half_width  # in one of the gaps


def test_a_mixture_is_judged_and_watched_by_its_heaviest_component():
    """The search's reward of the mean and a simulated teacher both follow the heaviest
    component, the movement a mixture executes, even when a lighter one is better."""
    from vptorch import PolicySearch, SimulatedTeacher

    task, prior = obstacle_prior()
    through = prior.condition([ViaPoint(0.5, [0.5, 0.0], 1e-6)])  # into the disc
    above = prior.condition([ViaPoint(0.5, [0.5, 0.35], 1e-6)])
    mixture = MixturePolicy(torch.log(torch.tensor([0.2, 0.8])), [above, through])
    search = PolicySearch(mixture, task, samples=20, epsilon=1.0, seed=0)
    r_above, r_through = task(torch.stack([above.loc, through.loc])).tolist()
    assert r_above > r_through  # the lighter component is the better one
    assert search.mean_reward() == r_through
    assert search.component_rewards == [r_above, r_through]
    reference = above.mean_trajectory(task.times)
    teacher = SimulatedTeacher(task.times, reference, variance=1e-4, threshold=0.0)
    expected = (through.mean_trajectory(task.times) - reference).norm(dim=-1)
    torch.testing.assert_close(teacher.deviation(mixture), expected, rtol=0, atol=0)


def test_em_reports_the_component_that_loses_its_support_and_per_component_keeps_both():
    from vptorch import PolicySearch

    task, mixture = obstacle_mixture(2, seed=1003)
    runs = {}
    for update in ("em", "per_component"):
        search = PolicySearch(mixture, task, samples=60,
                              epsilon=1.0, seed=0, fit_options={"min_variance": 1e-6},
                              mixture_update=update)
        search.run(12, progress=False)
        runs[update] = search
    em, each = runs["em"], runs["per_component"]
    assert min(em.policy.weights).item() < 1e-6  # the better solution took all the weight
    assert any(entry["lost_support"] for entry in em.history[1:])  # ... and it was reported
    torch.testing.assert_close(each.policy.weights, torch.full((2,), 0.5, dtype=torch.float64))
    assert all(r > each.rewards[0] for r in each.component_rewards)  # both were refined
    with pytest.raises(ValueError, match="mixture_update"):
        PolicySearch(mixture, task, samples=10,
                     epsilon=1.0, mixture_update="nope")


def test_a_mixture_search_resumes_from_its_checkpoint_exactly(tmp_path):
    """Interrupted after 3 iterations, then resumed: the same numbers as one run of 6, with
    a teacher whose via-point at an uncertain time splits the components mid-run (K grows
    from 2 to 8, and the checkpoint holds whatever K there is)."""
    from vptorch import PolicySearch, ScheduledTeacher

    task, mixture = obstacle_mixture(2, seed=1004)
    prior = obstacle_prior()[1]

    def make(**kwargs):
        teacher = ScheduledTeacher({2: [ViaPoint(0.5, [0.5, 0.35], 1e-3, time_std=0.1)]})
        return PolicySearch(mixture, task, samples=40,
                            epsilon=1.0, seed=3, fit_options={"min_variance": 1e-6},
                            teacher=teacher, max_components=8, **kwargs)

    full = make()
    full.run(6, progress=False)
    # Each component split into at most 4 groups of its 33 time nodes (fewer where one
    # node holds more than a quarter of the mass).
    assert 2 < full.policy.num_components <= 8
    assert full.history[2]["weights"] != full.history[1]["weights"]
    path = tmp_path / "mixture.pt"
    make().run(3, checkpoint=path, progress=False)
    resumed = make()
    resumed.run(6, checkpoint=path, progress=False)
    assert resumed.history == full.history
    assert resumed.component_rewards == full.component_rewards
    torch.testing.assert_close(resumed.policy.logits, full.policy.logits, rtol=0, atol=0)
    for a, b in zip(resumed.policy.components, full.policy.components, strict=True):
        torch.testing.assert_close(a.mean, b.mean, rtol=0, atol=0)
        torch.testing.assert_close(a.scale_tril, b.scale_tril, rtol=0, atol=0)
    with pytest.raises(ValueError, match="MixturePolicy search only"):
        PolicySearch(prior, task, samples=10, epsilon=1.0, max_components=4)
    with pytest.raises(ValueError, match="max_components must be an integer >= 1"):
        PolicySearch(mixture, task, samples=10,
                     epsilon=1.0, max_components=0)
    with pytest.raises(ValueError, match="single Gaussian's search"):
        PolicySearch(mixture, task, samples=10,
                     epsilon=1.0, correction_deformation=True)


def test_a_search_with_a_fallback_learns_the_solution_no_component_had(tmp_path):
    """Both components pass below the disc; the teacher points above. Without a fallback
    the via-point can only re-weigh the two below; with the prior as fallback, the prior
    conditioned on it takes the weight, and only it is refined afterwards."""
    from vptorch import CheckpointMismatchError, PolicySearch, ScheduledTeacher

    task, prior = obstacle_prior()
    below = prior.condition([ViaPoint(0.5, [0.5, -0.35], 1e-4)])
    narrow = [DMPPolicy(task.dmp, below.mean_matrix + 0.01 * k, scale_tril=0.05 *
                        below.scale_tril, y0=task.y0) for k in range(2)]
    assert all(task.side(c.mean[None]).item() == -1 for c in narrow)
    above = ViaPoint(0.5, [0.5, 0.35], 1e-3)

    def make(**kwargs):
        return PolicySearch(MixturePolicy(torch.zeros(2), narrow), task, samples=30,
                            epsilon=1.0, seed=5, fit_options={"min_variance": 1e-6},
                            teacher=ScheduledTeacher({1: [above]}), **kwargs)

    plain = make()
    plain.run(3, progress=False)
    assert plain.policy.num_components == 2
    assert all(task.side(c.mean[None]).item() == -1 for c in plain.policy.components)
    path = tmp_path / "fallback.pt"
    rescued = make(correction_fallback=prior)
    rescued.run(3, checkpoint=path, progress=False)
    policy = rescued.policy
    assert policy.num_components == 3 and policy.weights[-1] >= 0.99
    assert task.side(policy.components[-1].mean[None]).item() == 1
    after = rescued.history[1]["weights"]
    assert after[-1] >= 0.99  # right after the via-point, before any learning
    # The components below were not refined after the via-point (too few episodes).
    assert all(set(h["lost_support"]) >= {0, 1} for h in rescued.history[2:])
    with pytest.raises(CheckpointMismatchError, match="correction_fallback"):
        make().run(4, checkpoint=path, progress=False)
    # A loop of one's own (or the studio) conditions with the search's options: the very
    # posterior the search's teacher step gave after iteration 1.
    one = make(correction_fallback=prior)
    one.run(1, progress=False)
    assert plain.correction_options() == {}
    options = one.correction_options()
    assert set(options) == {"fallback", "fallback_weight", "drop_fallback_below"}
    silent = make(correction_fallback=prior)
    silent.teacher = None  # the same episodes; the correction is ours to make
    silent.run(1, progress=False)
    mine = silent.policy.condition([above], **options)
    assert torch.equal(mine.logits, one.policy.logits)
    assert all(torch.equal(a.mean_matrix, b.mean_matrix) and
               torch.equal(a.scale_tril, b.scale_tril)
               for a, b in zip(mine.components, one.policy.components, strict=True))
    # A correction that a component explains adds no component.
    explained = make(correction_fallback=prior)
    explained.teacher = ScheduledTeacher({1: [ViaPoint(0.5, [0.5, -0.35], 1e-3)]})
    explained.run(2, progress=False)
    assert explained.policy.num_components == 2
    with pytest.raises(ValueError, match="MixturePolicy search only"):
        PolicySearch(prior, task, samples=10, epsilon=1.0, correction_fallback=prior)
    with pytest.raises(TypeError, match="correction_fallback must be a DMPPolicy"):
        make(correction_fallback=MixturePolicy(torch.zeros(2), narrow))
    with pytest.raises(ValueError, match=r"correction_fallback_weight must be in \(0, 1\)"):
        make(correction_fallback=prior, correction_fallback_weight=1.5)
    with pytest.raises(ValueError, match="components\\[2\\] starts elsewhere"):
        make(correction_fallback=DMPPolicy.from_prior(task.dmp, goal_variance=1.0,
                                                      weight_variance=1.0, y0=[0.3, 0.3]))


def test_a_fallback_is_dropped_below_its_threshold_and_the_threshold_needs_a_fallback():
    rng = np.random.default_rng(3)
    mixture = two_modes(rng)
    prior = mixture.components[0]
    wide = DMPPolicy(prior.dmp, prior.mean_matrix, prior.covariance_matrix * 100, y0=prior.y0)
    near = [ViaPoint(0.5, mixture.components[0].mean_trajectory(torch.tensor([0.5]))[0], 1e-4)]
    kept = mixture.condition(near, fallback=wide, fallback_weight=0.01)
    dropped = mixture.condition(near, fallback=wide, fallback_weight=0.01,
                                drop_fallback_below=float(kept.weights[-1]) * 1.01)
    assert dropped.num_components == mixture.num_components
    plain = mixture.condition(near)
    torch.testing.assert_close(dropped.logits, plain.logits, rtol=0, atol=0)
    same = mixture.condition(near, fallback=wide, fallback_weight=0.01,
                             drop_fallback_below=float(kept.weights[-1]) * 0.99)
    torch.testing.assert_close(same.logits, kept.logits, rtol=0, atol=0)
    with pytest.raises(ValueError, match="drop_fallback_below goes with fallback="):
        mixture.condition(near, drop_fallback_below=1e-6)
    with pytest.raises(ValueError, match="drop_fallback_below"):
        mixture.condition(near, fallback=wide, drop_fallback_below=1.5)


def brute_force_reps_weights(rewards, epsilon):
    """REPS's weights from its dual minimised by SciPy over log η: a second derivation."""
    from scipy.optimize import minimize_scalar
    from scipy.special import logsumexp

    R = np.asarray(rewards, dtype=np.float64)

    def dual(log_eta):
        eta = np.exp(log_eta)
        return eta * epsilon + eta * (logsumexp(R / eta) - np.log(R.size))

    spread = np.ptp(R)
    eta = np.exp(minimize_scalar(dual, bounds=(np.log(spread) - 15, np.log(spread) + 15),
                                 method="bounded", options={"xatol": 1e-12}).x)
    w = np.exp((R - R.max()) / eta)
    return w / w.sum()


def test_the_mixture_shares_match_scipy_densities_and_a_brute_force_dual():
    from vptorch.objectives import em_shares, per_component_shares

    rng = np.random.default_rng(7)
    mixture = two_modes(rng)
    theta = mixture.sample((40,), generator=torch.Generator().manual_seed(0))
    rewards = torch.tensor(rng.normal(size=40) * 3.0)
    log_joint = torch.stack([c.log_prob(theta) for c in mixture.components], -1) + \
        mixture.logits.log_softmax(-1)
    shares, _ = em_shares(rewards, log_joint, 0.7)
    # Responsibilities from SciPy's densities of the dense component Gaussians.
    dens = np.stack([w * stats.multivariate_normal(c.mean.numpy(), c.covariance_matrix.numpy()
                                                   ).pdf(theta.numpy())
                     for w, c in zip(mixture.weights.numpy(), mixture.components, strict=True)],
                    -1)
    expected = brute_force_reps_weights(rewards, 0.7)[:, None] * dens / dens.sum(-1,
                                                                               keepdims=True)
    np.testing.assert_allclose(shares.numpy(), expected, rtol=1e-6, atol=1e-12)
    owners = torch.arange(40) % 2
    shares, eta = per_component_shares(rewards, owners, 2, 0.7)
    assert eta.shape == (2,)
    for k in range(2):
        mine = (owners == k).numpy()
        np.testing.assert_allclose(shares[mine, k].numpy(),
                                   brute_force_reps_weights(rewards[mine], 0.7), rtol=1e-6)
        assert (shares[~mine, k] == 0).all()
    with pytest.raises(ValueError, match="component 1 owns no episode"):
        per_component_shares(rewards, torch.zeros(40, dtype=torch.long), 2, 0.7)
    with pytest.raises(ValueError, match="owners must be integers"):
        per_component_shares(rewards, owners.double(), 2, 0.7)
    with pytest.raises(ValueError, match=r"log_joint must have shape \(40, K\)"):
        em_shares(rewards, log_joint[:3], 0.7)


def test_a_mixture_around_prior_samples_is_centred_at_them_with_the_prior_s_covariance():
    task, prior = obstacle_prior()
    mixture = MixturePolicy.around_samples(prior, 3, generator=torch.Generator().manual_seed(9))
    samples = prior.sample((3,), generator=torch.Generator().manual_seed(9))
    torch.testing.assert_close(torch.stack([c.mean for c in mixture.components]), samples,
                               rtol=0, atol=0)
    for c in mixture.components:
        torch.testing.assert_close(c.covariance_matrix, prior.covariance_matrix, rtol=0, atol=0)
    torch.testing.assert_close(mixture.weights, torch.full((3,), 1 / 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="num_components must be an integer >= 1"):
        MixturePolicy.around_samples(prior, 0)
    # No draws, as torch's distributions give them (torch.multinomial refuses 0 samples).
    assert mixture.sample((0,)).shape == (0, prior.event_shape[0])
    assert mixture.expand((2,)).sample((0, 3)).shape == (0, 3, 2, prior.event_shape[0])
    contextual = DMPPolicy.from_prior(task.dmp, goal_variance=1.0, weight_variance=1.0,
                                      y0=task.y0, num_features=2,
                                      context=torch.tensor([0.5, 1.0]))
    with pytest.raises(TypeError, match="single-context DMPPolicy"):
        MixturePolicy.around_samples(contextual, 2)


def obstacle_mixture(num_components, seed):
    """The obstacle task and a mixture of the prior's shape centred at prior samples."""
    task, prior = obstacle_prior()
    return task, MixturePolicy.around_samples(prior, num_components,
                                              generator=torch.Generator().manual_seed(seed))


def test_mixture_reps_in_ones_own_loop_is_policy_search_to_the_last_digit():
    from vptorch import MixtureREPS, PolicySearch

    task, mixture = obstacle_mixture(3, seed=1005)
    for update in ("per_component", "em"):
        search = PolicySearch(mixture, task, samples=50, seed=4,
                              method=MixtureREPS(1.0, update=update,
                                                 fit_options={"min_variance": 1e-6}))
        search.run(3, progress=False)
        method = MixtureREPS(1.0, update=update, fit_options={"min_variance": 1e-6})
        policy, g = mixture, torch.Generator().manual_seed(4)
        for _ in range(3):
            theta = method.sample(policy, 50, g)
            policy = method.update(policy, theta, task(theta))
        torch.testing.assert_close(policy.logits, search.policy.logits, rtol=0, atol=0)
        for a, b in zip(policy.components, search.policy.components, strict=True):
            torch.testing.assert_close(a.mean, b.mean, rtol=0, atol=0)
            torch.testing.assert_close(a.scale_tril, b.scale_tril, rtol=0, atol=0)
        assert search.history[-1]["lost_support"] == method.info["lost_support"]


def test_a_mixture_searchs_log_entry_has_the_reward_before_corrections():
    """It lacked the key the single Gaussian's entry has: the reward of the update alone,
    which a search without the teacher (same seed, same episodes) ends the iteration at."""
    from vptorch import PolicySearch, ScheduledTeacher

    task, mixture = obstacle_mixture(2, seed=1006)

    def make(**kwargs):
        return PolicySearch(mixture, task, samples=40, epsilon=1.0, seed=5,
                            fit_options={"min_variance": 1e-6}, **kwargs)

    taught = make(teacher=ScheduledTeacher({2: [ViaPoint(0.5, [0.5, 0.35], 1e-3)]}))
    alone = make()
    taught.run(2, progress=False)
    alone.run(2, progress=False)
    assert "reward_before_corrections" not in taught.history[1]  # [0]: the initial policy
    entry, plain = taught.history[2], alone.history[2]
    assert entry["corrections"] == 1
    assert entry["reward_before_corrections"] == plain["reward"] == alone.mean_reward()
    assert entry["reward"] == taught.mean_reward()
    assert entry["weights"] != plain["weights"]


def test_mixture_reps_bounds_each_components_step_by_its_kl():
    from vptorch import MixtureREPS

    task, mixture = obstacle_mixture(2, seed=1006)
    g = torch.Generator().manual_seed(0)
    for method, bound in ((MixtureREPS(1.0, kl_bound=0.05), 0.05),
                          (MixtureREPS(1.0, kl_bound=0.02, covariance_kl_bound=0.01), 0.03)):
        theta = method.sample(mixture, 80, g)
        new = method.update(mixture, theta, task(theta))
        for a, b in zip(new.components, mixture.components, strict=True):
            kl = torch.distributions.kl_divergence(
                torch.distributions.MultivariateNormal(a.mean, a.covariance_matrix),
                torch.distributions.MultivariateNormal(b.mean, b.covariance_matrix))
            assert 0 < kl.item() <= bound * (1 + 1e-6)
    unbounded = MixtureREPS(1.0, fit_options={"min_variance": 1e-6})
    theta = unbounded.sample(mixture, 80, torch.Generator().manual_seed(0))
    far = unbounded.update(mixture, theta, task(theta))
    assert any(torch.distributions.kl_divergence(
        torch.distributions.MultivariateNormal(a.mean, a.covariance_matrix),
        torch.distributions.MultivariateNormal(b.mean, b.covariance_matrix)).item() > 0.05
        for a, b in zip(far.components, mixture.components, strict=True))


def test_per_component_sampling_counts_and_the_reported_weights():
    """Each component draws max(2, round(w_k N)) episodes; the info's η is the mean of the
    components' own REPS temperatures, and with equal counts the combined weights
    (1/K) Σ_k d⁽ᵏ⁾ are ε from uniform: KL = (1/K) Σ_k [ε + log(N / (K N_k))] = ε."""
    from vptorch import MixtureREPS
    from vptorch.objectives import reps_weights

    task, mixture = obstacle_mixture(2, seed=1006)
    method = MixtureREPS(0.5)
    lopsided = MixturePolicy(torch.tensor([0.999, 0.001]).log(), mixture.components)
    method.sample(lopsided, 100, torch.Generator().manual_seed(0))
    assert torch.bincount(method.owners).tolist() == [100, 2]
    equal = MixturePolicy(torch.zeros(2), mixture.components)
    theta = method.sample(equal, 60, torch.Generator().manual_seed(1))
    owners = method.owners.clone()
    rewards = task(theta)
    method.update(equal, theta, rewards)
    etas = [reps_weights(rewards[owners == k], 0.5)[1].item() for k in range(2)]
    assert method.info["eta"] == pytest.approx(sum(etas) / 2, rel=1e-12)
    assert method.info["kl"] == pytest.approx(0.5, abs=1e-6)


def test_mixture_methods_and_policies_do_not_mix_and_an_em_checkpoint_is_not_resumed(tmp_path):
    from vptorch import REPS, CheckpointMismatchError, MixtureREPS, PolicySearch

    task, prior = obstacle_prior()
    mixture = MixturePolicy(torch.zeros(2), [prior, prior])
    with pytest.raises(TypeError, match="a MixturePolicy is updated by MixtureREPS, got REPS"):
        PolicySearch(mixture, task, samples=10, method=REPS(1.0))
    with pytest.raises(TypeError, match="MixtureREPS updates a MixturePolicy, got a DMPPolicy"):
        PolicySearch(prior, task, samples=10, method=MixtureREPS(1.0))
    with pytest.raises(ValueError, match="give it to MixtureREPS"):
        PolicySearch(mixture, task, samples=10, method=MixtureREPS(1.0), mixture_update="em")
    with pytest.raises(ValueError, match="update must be 'per_component' or 'em'"):
        MixtureREPS(1.0, update="hard")
    method = MixtureREPS(1.0)
    with pytest.raises(TypeError, match="MixtureREPS updates a MixturePolicy, got DMPPolicy"):
        method.sample(prior, 10)
    theta = mixture.sample((10,))
    with pytest.raises(ValueError, match="needs owners"):
        method.update(mixture, theta, task(theta))
    with pytest.raises(ValueError, match=r"needs theta \(N, 18\) \(this policy's P\) and "
                                         r"rewards \(N,\) with N >= 1, got \(10, 18\) and "
                                         r"\(9,\)"):
        MixtureREPS(1.0, update="em").update(mixture, theta, task(theta)[:9])
    # The update rule defines the run: an EM checkpoint is refused by a per-component search.
    path = tmp_path / "em.pt"
    fit = {"min_variance": 1e-6}
    PolicySearch(mixture, task, samples=40, epsilon=1.0, mixture_update="em",
                 fit_options=fit).run(1, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match="mixture_update"):
        PolicySearch(mixture, task, samples=40, epsilon=1.0, fit_options=fit).run(
            2, checkpoint=path, progress=False)


def test_a_contextual_mixture_is_conditioned_only_where_its_last_feature_is_one():
    """The evidence of a fixed via-point y* at Φ = (0.7, 2) was that of 2 y*: refused, as
    the components' conditioning is."""
    dmp = DMP(1, 4)
    P = dmp.num_params
    components = [DMPPolicy(dmp, torch.full((P, 2), float(k)), torch.eye(P, dtype=torch.float64),
                            y0=[0.1], context=torch.tensor([0.7, 2.0])) for k in range(2)]
    mixture = MixturePolicy(torch.zeros(2), components)
    via = ViaPoint(0.5, [0.3], 1e-2)
    uncertain = ViaPoint(0.5, [0.3], 1e-2, time_std=0.05)
    for call in (lambda: mixture.marginal_log_likelihoods([via]),
                 lambda: mixture.condition([via]),
                 lambda: mixture.via_point_time_posterior(uncertain),
                 lambda: components[0].via_point_time_posterior(uncertain)):
        with pytest.raises(ValueError, match="last feature to be the constant 1"):
            call()
    at_one = MixturePolicy(torch.zeros(2), [c.with_context(torch.tensor([0.7, 1.0],
                                                                       dtype=torch.float64))
                                            for c in components])
    assert at_one.condition([via]).num_components == 2


def test_the_simulated_teacher_watches_a_mixtures_heaviest_component_and_steers_it():
    """It raised AttributeError (a mixture has no mean_trajectory); the mixture's mean path
    would average the solutions, so it watches the movement executed: the heaviest one."""
    from vptorch import SimulatedTeacher
    from vptorch.envs import ObstacleTask

    task = ObstacleTask()
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=0.01, weight_variance=400.0,
                                 y0=task.y0, goal_mean=[1.0, 0.0])
    above = prior.condition([ViaPoint(0.5, [0.5, 0.3], 1e-3)])
    below = prior.condition([ViaPoint(0.5, [0.5, -0.3], 1e-3)])
    mixture = MixturePolicy(torch.tensor([0.0, 1.0]), [above, below])  # below is heavier
    wanted = above.mean_trajectory(task.times)  # the teacher has the upper path in mind
    teacher = SimulatedTeacher(task.times, wanted, variance=1e-4, threshold=0.01)
    by_hand = (below.mean_trajectory(task.times) - wanted).norm(dim=-1)
    torch.testing.assert_close(teacher.deviation(mixture), by_hand, rtol=0, atol=0)
    corrections = teacher.correct(mixture, 1)
    assert [v.time for v in corrections] == [float(task.times[int(by_hand.argmax())])]
    assert mixture.condition(corrections).weights[0] > 0.99


def test_the_heaviest_component_is_the_first_of_the_largest_weights():
    dmp = DMP(1, 2)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0,
                                 y0=torch.zeros(1, dtype=torch.float64))
    rng = np.random.default_rng(3)
    for logits in [rng.normal(size=5) for _ in range(20)] + [np.zeros(4), np.log([0.2, 0.4,
                                                                                   0.4])]:
        mixture = MixturePolicy(torch.tensor(logits), [prior] * len(logits))
        weights = np.exp(logits - logits.max())  # NumPy's own softmax, up to a factor
        assert mixture.heaviest == int(np.flatnonzero(weights == weights.max())[0])
