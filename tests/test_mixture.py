"""MixturePolicy against a dense NumPy reference: the joint Gaussian of each component and
weights from the marginal likelihoods; log-space weights; sampling and densities."""

import numpy as np
import pytest
import torch
from conftest import assert_sample_moments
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


def dense(mixture, vias):
    """Per component, the textbook conditioning of the joint Gaussian of (θ, y*), and the
    posterior weights w_k N(y*; m_k, C_k) / Z, all in NumPy from DMP.linear_map."""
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
    H, c, y, R = np.array(rows), np.array(offs), np.array(ys), np.diag(noise)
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


def test_conditioning_matches_the_dense_reference():
    mixture = two_modes(np.random.default_rng(0))
    vias = [ViaPoint(0.4, [0.5, -0.3], 0.05), ViaPoint(0.8, [1.0], 0.02, dofs=[1])]
    posterior = mixture.condition(vias)
    w, means, covs = dense(mixture, vias)
    np.testing.assert_allclose(posterior.weights.numpy(), w, rtol=1e-9, atol=1e-15)
    for k, comp in enumerate(posterior.components):
        np.testing.assert_allclose(comp.mean.numpy(), means[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(comp.covariance_matrix.numpy(), covs[k], rtol=1e-9,
                                   atol=1e-12)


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


def test_a_via_point_ten_thousand_standard_deviations_away_keeps_finite_weights():
    mixture = two_modes(np.random.default_rng(2))
    far = ViaPoint(0.5, [1e4 * 30.0, 0.0], 1e-2)  # far outside both predictive spreads
    posterior = mixture.condition([far])
    assert torch.isfinite(posterior.logits).all() and torch.isfinite(posterior.weights).all()
    assert posterior.weights.sum().item() == pytest.approx(1.0, abs=1e-12)
    w, _, _ = dense(mixture, [far])
    np.testing.assert_allclose(posterior.weights.numpy(), w, rtol=1e-6, atol=1e-300)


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


def test_bad_mixtures_are_named():
    mixture = two_modes(np.random.default_rng(4))
    a, b = mixture.components
    with pytest.raises(ValueError, match=r"logits must have shape \(2,\)"):
        MixturePolicy(torch.zeros(3), [a, b])
    with pytest.raises(TypeError, match="DMPPolicy"):
        MixturePolicy(torch.zeros(1), [object()])
    other = DMPPolicy(a.dmp, a.mean_matrix, a.covariance_matrix, y0=torch.zeros(2))
    with pytest.raises(ValueError, match="start state"):
        MixturePolicy(torch.zeros(2), [a, other])
    with pytest.raises(NotImplementedError, match="uncertain time"):
        mixture.condition([ViaPoint(0.5, [0.0, 0.0], 0.1, time_std=0.1)])


def obstacle_prior():
    from vptorch.envs import ObstacleTask

    task = ObstacleTask()
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=0.01, weight_variance=400.0,
                                 y0=task.y0, goal_mean=[1.0, 0.0])
    return task, prior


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
    assert r_up.item() == pytest.approx(r_down.item(), rel=1e-12)  # symmetric
    assert r_mid < r_up - 1.0  # the average drives through the obstacle


def test_em_reports_the_component_that_loses_its_support_and_per_component_keeps_both():
    from vptorch import PolicySearch

    task, prior = obstacle_prior()
    g = torch.Generator().manual_seed(1003)
    starts = prior.sample((2,), generator=g)
    components = [DMPPolicy(task.dmp, m[:, None], scale_tril=prior.scale_tril, y0=task.y0)
                  for m in starts]
    runs = {}
    for update in ("em", "per_component"):
        search = PolicySearch(MixturePolicy(torch.zeros(2), components), task, samples=60,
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
        PolicySearch(MixturePolicy(torch.zeros(2), components), task, samples=10,
                     epsilon=1.0, mixture_update="nope")
    with pytest.raises(NotImplementedError, match="checkpoints"):
        each.state_dict()
