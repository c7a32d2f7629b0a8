"""The correction prior (vptorch.corrections) against its derivation, computed independently
in NumPy: the radius it meets, where it widens, what it leaves alone."""

import math

import numpy as np
import pytest
import torch

from vptorch import DMP, DMPPolicy, PolicySearch, ScheduledTeacher, ViaPoint
from vptorch.corrections import deform_for, widen_for, widening_factor


def narrow_policy(rng):
    """A converged-looking policy: small, correlated covariance, 2 DoFs."""
    dmp = DMP(2, 8)
    P = dmp.num_params
    X = rng.normal(size=(P, P))
    cov = 1e-4 * (X @ X.T / P + 0.1 * np.eye(P))
    cov[: P // 2, P // 2:] = cov[P // 2:, : P // 2] = 0.0  # the DoFs independent
    return DMPPolicy(dmp, torch.tensor(rng.normal(size=(P, 1))), torch.tensor(cov),
                     y0=torch.tensor([0.2, -0.1]))


def predictive(policy, via):
    M, c = policy.dmp.linear_map(torch.tensor([via.time]), policy.y0)
    dofs = list(range(policy.dmp.num_dofs)) if via.dofs is None else via.dofs
    H = M[0, dofs].numpy()
    return H, H @ policy.mean.numpy() + c[0, dofs].numpy(), H @ policy.covariance_matrix.numpy() @ H.T


def test_a_via_point_within_the_radius_changes_nothing(rng):
    policy = narrow_policy(rng)
    H, m, V = predictive(policy, ViaPoint(0.5, [0.0, 0.0], 1e-6))
    on_mean = ViaPoint(0.5, m.tolist(), 1e-6)
    assert widen_for(policy, [on_mean], 2.0) is policy
    assert torch.equal(policy.condition([on_mean], widen=2.0).mean, policy.condition([on_mean]).mean)


def test_a_far_via_point_ends_exactly_at_the_radius(rng):
    policy = narrow_policy(rng)
    probe = ViaPoint(0.5, [0.0, 0.0], 1e-6)
    H, m, V = predictive(policy, probe)
    via = ViaPoint(0.5, (m + [0.3, -0.2]).tolist(), 1e-6)
    widened = widen_for(policy, [via], 1.5)
    _, m2, V2 = predictive(widened, probe)
    np.testing.assert_allclose(m2, m, rtol=1e-12)  # the mean stays
    r = via.position.numpy() - m
    d2 = r @ np.linalg.solve(V2 + 1e-6 * np.eye(2), r)
    assert d2 == pytest.approx(1.5**2 * 2, rel=1e-8)  # ρ² per observed row, R = 2
    # ... by scaling the predictive covariance at t* by (1 + λ), as derived.
    lam = widening_factor(torch.tensor(r), torch.tensor(V), torch.full((2,), 1e-6), 1.5)
    np.testing.assert_allclose(V2, (1 + lam) * V, rtol=1e-8, atol=1e-14)


def test_widening_is_rank_r_and_leaves_uncorrelated_outputs_alone(rng):
    policy = narrow_policy(rng)
    probe = ViaPoint(0.5, [0.0], 1e-6, dofs=[0])  # a correction of DoF 0 only
    H, m, V = predictive(policy, probe)
    via = ViaPoint(0.5, [m[0] + 0.5], 1e-6, dofs=[0])
    widened = widen_for(policy, [via], 1.0)
    S, S2 = policy.covariance_matrix.numpy(), widened.covariance_matrix.numpy()
    # Independent computation: Σ' − Σ = λ Σ Hᵀ V⁻¹ H Σ, a rank-1 matrix here.
    lam = widening_factor(torch.tensor(via.position.numpy() - m), torch.tensor(V),
                          torch.full((1,), 1e-6), 1.0)
    expected = lam * S @ H.T @ np.linalg.solve(V, H @ S)
    np.testing.assert_allclose(S2 - S, expected, rtol=1e-7, atol=1e-12 * np.abs(S).max())
    assert np.linalg.matrix_rank(S2 - S, tol=1e-9 * np.abs(S2 - S).max()) == 1
    # Any direction uncorrelated with y(t*) keeps its variance: e.g. DoF 1's whole path.
    times = torch.linspace(0, 1, 11)
    _, before = policy.trajectory_moments(times)
    _, after = widened.trajectory_moments(times)
    torch.testing.assert_close(after[:, 1, 1], before[:, 1, 1], rtol=1e-12, atol=1e-18)
    u = rng.normal(size=S.shape[0])
    h = H[0]
    u = u - (u @ S @ h) / (h @ S @ h) * h  # project out the correlation with Hθ
    assert abs(u @ S @ H.T).max() < 1e-12
    assert u @ S2 @ u == pytest.approx(u @ S @ u, rel=1e-10)


def test_a_correction_given_twice_widens_in_its_own_directions_only(rng):
    """The same via-point twice: H has rank 2 of 4 rows, and Σ' − Σ = λ Σ Hᵀ V⁺ H Σ (NumPy's
    pseudo-inverse) has rank 2; a basis Q with the rounding-level directions of H L in it
    would widen those as much."""
    policy = narrow_policy(rng)
    probe = ViaPoint(0.5, [0.0, 0.0], 1e-6)
    H1, m, _ = predictive(policy, probe)
    via = ViaPoint(0.5, (m + [0.3, -0.2]).tolist(), 1e-6)
    widened = widen_for(policy, [via, via], 1.5)
    S, S2 = policy.covariance_matrix.numpy(), widened.covariance_matrix.numpy()
    H = np.vstack([H1, H1])
    V = H @ S @ H.T
    r = np.concatenate([via.position.numpy() - m] * 2)
    lam = widening_factor(torch.tensor(r), torch.tensor(V), torch.full((4,), 1e-6), 1.5)
    expected = lam * S @ H.T @ np.linalg.pinv(V, rcond=1e-10) @ H @ S
    np.testing.assert_allclose(S2 - S, expected, rtol=1e-7, atol=1e-10 * np.abs(expected).max())
    assert np.linalg.matrix_rank(S2 - S, tol=1e-9 * np.abs(S2 - S).max()) == 2


def test_the_factor_matches_a_brute_force_scan():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(3, 3))
    V = torch.tensor(X @ X.T)
    noise = torch.tensor([0.01, 0.02, 0.5])
    r = torch.tensor(rng.normal(size=3) * 10)
    lam = widening_factor(r, V, noise, 2.0)
    grid = np.exp(np.linspace(-5, np.log(1e6), 200_001))
    target = 2.0**2 * 3  # ρ² R
    coarse = grid[::1000]
    d2 = np.array([float(r @ torch.linalg.solve((1 + g) * V + torch.diag(noise), r))
                   for g in coarse])
    first = int(np.argmax(d2 <= target))  # the scan's first λ that meets the radius
    assert coarse[max(first - 1, 0)] <= lam <= coarse[first]
    assert float(r @ torch.linalg.solve((1 + lam) * V + torch.diag(noise), r)) == \
        pytest.approx(target, rel=1e-9)


def test_widen_is_named_and_a_radius_beyond_float_range_widens_nothing():
    """``widen=0`` said "radius must be …" (widen_for's name for it), and ``widen=1e300``
    raised Python's bare OverflowError (34, 'Numerical result out of range') from ρ²: such
    a radius holds every correction already, so the policy is conditioned as it is."""
    prior = DMPPolicy.from_prior(DMP(2, 5), goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.zeros(2, dtype=torch.float64))
    far = [ViaPoint(0.5, [30.0, 20.0], 1e-4)]  # far outside the prior: ρ = 1 widens it
    for bad, error in [(0.0, ValueError), (-1.0, ValueError), (math.nan, ValueError),
                       ("2", TypeError)]:
        with pytest.raises(error, match="widen must be"):
            prior.condition(far, widen=bad)
    plain = prior.condition(far)
    assert not torch.equal(prior.condition(far, widen=1.0).covariance_matrix,
                           plain.covariance_matrix)
    for radius in (1e300, 1e154):  # ρ² overflows; ρ² just fits
        wide = prior.condition(far, widen=radius)
        assert torch.equal(wide.mean, plain.mean)
        assert torch.equal(wide.covariance_matrix, plain.covariance_matrix)


def test_widening_cannot_reach_an_output_the_parameters_do_not_move():
    """At t = 0 the path is the start state, whatever θ: no widening brings the via-point
    within the radius, and the bracket grew to inf (a NaN λ, then a NaN covariance) without
    the error that says so."""
    match = "cannot be brought within the radius: they ask for an output the policy's"
    with pytest.raises(ValueError, match=match):
        widening_factor(torch.tensor([1.0], dtype=torch.float64),
                        torch.zeros(1, 1, dtype=torch.float64),
                        torch.tensor([1e-4], dtype=torch.float64), 1.0)
    prior = DMPPolicy.from_prior(DMP(2, 5), goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.zeros(2, dtype=torch.float64))
    with pytest.warns(RuntimeWarning, match="at t = 0 cannot move the policy"), \
            pytest.raises(ValueError, match=match):
        prior.condition([ViaPoint(0.0, [1.0, 1.0], 1e-4)], widen=1.0)


def one_dof_search_problem():
    """A 1-DoF prior, a task (track y = 1) and a late correction far from it (y = 3)."""
    dmp = DMP(1, 6)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.zeros(1))
    times = dmp.time_grid(20)

    def task(theta):
        return -(dmp.positions(theta, times, prior.y0) - 1).pow(2).sum((-1, -2))

    return prior, task, [ViaPoint(0.5, [3.0], 1e-4)]


def test_policy_search_uses_the_correction_prior_for_the_teachers_via_points():
    prior, task, late = one_dof_search_problem()
    runs = {radius: PolicySearch(prior, task, samples=40, epsilon=0.5, seed=0,
                                 teacher=ScheduledTeacher({4: late}),
                                 fit_options={"min_variance": 1e-8},
                                 correction_radius=radius) for radius in (None, 1.0)}
    for search in runs.values():
        search.run(4, progress=False)
    plain, widened = runs[None], runs[1.0]
    assert plain.history[4]["reward_before_corrections"] == \
        widened.history[4]["reward_before_corrections"]  # the same run until the correction
    at = torch.tensor([0.5])
    miss = {r: abs(float(s.policy.mean_trajectory(at)[0, 0]) - 3.0) for r, s in runs.items()}
    assert miss[1.0] < miss[None]  # widened first, the correction is reached
    with pytest.raises(ValueError, match="correction_radius"):
        PolicySearch(prior, task, samples=10, epsilon=0.5, correction_radius=0.0)


def joint_posterior_mean(policy, vias, sigma_d):
    """E[θ | y*] under θ = μ + δ + ε, δ ~ N(0, Σ_δ), ε ~ N(0, Σ): the textbook conditioning of
    the joint Gaussian, in NumPy, with H from DMP.linear_map."""
    rows, offs, ys, noise = [], [], [], []
    for via in vias:
        M, c = policy.dmp.linear_map(torch.tensor([via.time]), policy.y0)
        dofs = list(range(policy.dmp.num_dofs)) if via.dofs is None else via.dofs
        rows += list(M[0, dofs].numpy())
        offs += list(c[0, dofs].numpy())
        ys += list(via.position.numpy())
        noise += list(via.variance.numpy())
    H, c, y, S = np.array(rows), np.array(offs), np.array(ys), np.diag(noise)
    W = policy.covariance_matrix.numpy() + sigma_d
    mu = policy.mean.numpy()
    return mu + W @ H.T @ np.linalg.solve(H @ W @ H.T + S, y - H @ mu - c), H, S


def test_the_deformation_prior_gives_the_models_posterior_mean_and_the_papers_covariance(rng):
    policy = narrow_policy(rng)
    X = rng.normal(size=(policy.dmp.num_params,) * 2)
    sigma_d = X @ X.T / X.shape[0] + np.eye(X.shape[0])  # wider than the narrow policy
    vias = [ViaPoint(0.4, [1.0, -0.5], 1e-4), ViaPoint(0.8, [0.3], 1e-3, dofs=[1])]
    corrected = policy.condition(vias, deform=torch.tensor(sigma_d))
    mean, H, S = joint_posterior_mean(policy, vias, sigma_d)
    np.testing.assert_allclose(corrected.mean.numpy(), mean, rtol=1e-8,
                               atol=1e-9 * np.abs(mean).max())
    # The covariance: the paper's conditioning of the current Σ on the same rows.
    Sigma = policy.covariance_matrix.numpy()
    paper = Sigma - Sigma @ H.T @ np.linalg.solve(H @ Sigma @ H.T + S, H @ Sigma)
    np.testing.assert_allclose(corrected.covariance_matrix.numpy(), paper, rtol=1e-7,
                               atol=1e-9 * np.abs(paper).max())
    # Limits: no deformation, or corrections on the mean, are the paper's conditioning.
    zero = policy.condition(vias, deform=torch.zeros_like(torch.tensor(sigma_d)))
    torch.testing.assert_close(zero.mean, policy.condition(vias).mean, rtol=1e-10, atol=1e-12)
    _, m, _ = predictive(policy, ViaPoint(0.5, [0.0, 0.0], 1e-6))
    on_mean = [ViaPoint(0.5, m.tolist(), 1e-6)]
    torch.testing.assert_close(policy.condition(on_mean, deform=torch.tensor(sigma_d)).mean,
                               policy.condition(on_mean).mean, rtol=1e-10, atol=1e-12)


def test_a_contextual_policy_is_conditioned_only_where_its_last_feature_is_one(rng):
    """At Φ = (0.7, 1) a via-point model y*(Φ) = B Φ with the deformation prior gives the
    model's posterior mean at Φ. At Φ = (0.7, 2) conditioning is refused, by every prior:
    y* and the start state's offset go into A's constant column (a fixed y* ended at 2 y*,
    a model at B Φ − c_t)."""
    narrow = narrow_policy(rng)
    P = narrow.dmp.num_params
    A = torch.tensor(rng.normal(size=(P, 2)))
    X = rng.normal(size=(P, P))
    sigma_d = X @ X.T / P + np.eye(P)
    B = torch.tensor(rng.normal(size=(2, 2)))
    context = torch.tensor([0.7, 1.0], dtype=torch.float64)
    policy = DMPPolicy(narrow.dmp, A, narrow.covariance_matrix, y0=narrow.y0, context=context)
    corrected = policy.condition([ViaPoint(0.4, B, 1e-4)], deform=torch.tensor(sigma_d))
    mean, _, _ = joint_posterior_mean(policy, [ViaPoint(0.4, B @ context, 1e-4)], sigma_d)
    np.testing.assert_allclose(corrected.mean.numpy(), mean, rtol=1e-8,
                               atol=1e-9 * np.abs(mean).max())
    elsewhere = policy.with_context(torch.tensor([0.7, 2.0], dtype=torch.float64))
    for via in (ViaPoint(0.4, [1.0, -0.5], 1e-4), ViaPoint(0.4, B, 1e-4)):
        for prior_options in ({}, {"deform": torch.tensor(sigma_d)}, {"widen": 1.0}):
            with pytest.raises(ValueError, match=r"needs its context's last feature to be "
                                                 r"the constant 1; .* last feature \[2.0\]"):
                elsewhere.condition([via], **prior_options)


def test_the_deformation_posterior_is_the_models_exact_posterior(rng):
    """exploration="posterior": θ ~ N(μ, Σ + Σ_δ) conditioned, against the joint Gaussian."""
    policy = narrow_policy(rng)
    X = rng.normal(size=(policy.dmp.num_params,) * 2)
    sigma_d = X @ X.T / X.shape[0] + np.eye(X.shape[0])
    vias = [ViaPoint(0.4, [1.0, -0.5], 1e-4), ViaPoint(0.8, [0.3], 1e-3, dofs=[1])]
    corrected = policy.condition(vias, deform=torch.tensor(sigma_d),
                                 deform_exploration="posterior")
    mean, H, S = joint_posterior_mean(policy, vias, sigma_d)
    np.testing.assert_allclose(corrected.mean.numpy(), mean, rtol=1e-8,
                               atol=1e-9 * np.abs(mean).max())
    W = policy.covariance_matrix.numpy() + sigma_d
    exact = W - W @ H.T @ np.linalg.solve(H @ W @ H.T + S, H @ W)
    np.testing.assert_allclose(corrected.covariance_matrix.numpy(), exact, rtol=1e-7,
                               atol=1e-9 * np.abs(exact).max())
    # The same mean as keeping Σ, and more exploration than the paper's covariance.
    kept = policy.condition(vias, deform=torch.tensor(sigma_d))
    torch.testing.assert_close(corrected.mean, kept.mean, rtol=1e-9, atol=1e-12)
    extra = corrected.covariance_matrix - kept.covariance_matrix
    assert float(torch.linalg.eigvalsh(extra).min()) > -1e-10 * float(extra.abs().max())
    assert float(extra.trace()) > 0.1 * float(np.trace(sigma_d))
    # Σ_δ = 0 is the paper's conditioning, covariance included.
    zero = policy.condition(vias, deform=torch.zeros(W.shape, dtype=torch.float64),
                            deform_exploration="posterior")
    paper = policy.condition(vias)
    torch.testing.assert_close(zero.covariance_matrix, paper.covariance_matrix, rtol=1e-9,
                               atol=1e-15)
    torch.testing.assert_close(zero.mean, paper.mean, rtol=1e-10, atol=1e-12)


def test_the_deformation_keeps_the_trajectory_where_the_initial_policy_pinned_it(rng):
    """Σ_δ from a prior conditioned on a via-point at t = 0.25: a correction at t = 0.75 moves
    the mean path there, and barely at 0.25."""
    policy = narrow_policy(rng)
    prior = DMPPolicy.from_prior(policy.dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=policy.y0)
    pinned = prior.condition([ViaPoint(0.25, [0.0, 0.0], 1e-8)])
    at = torch.tensor([0.25, 0.75])
    before = policy.mean_trajectory(at)
    target = (before[1] + torch.tensor([0.5, -0.5])).tolist()
    from vptorch.corrections import deform_for
    moved = deform_for(policy, [ViaPoint(0.75, target, 1e-4)], pinned).mean_trajectory(at)
    shift = (moved - before).norm(dim=-1)
    assert shift[1] > 0.3  # most of the way to the correction by the deformation alone
    assert shift[0] < 1e-3 * shift[1]


def test_no_via_points_give_the_priors_own_limits(rng):
    """With nothing taught (a raw unpack error before): nothing to widen for, and no
    deformation seen, so the mean stays; the posterior exploration is then Σ + Σ_δ itself."""
    policy = narrow_policy(rng)
    deformation = DMPPolicy.from_prior(policy.dmp, goal_variance=0.5, weight_variance=3.0,
                                       y0=policy.y0)
    assert widen_for(policy, [], radius=1.0) is policy
    kept = deform_for(policy, [], deformation)
    assert torch.equal(kept.mean, policy.mean)
    torch.testing.assert_close(kept.covariance_matrix, policy.covariance_matrix)
    wide = deform_for(policy, [], deformation, exploration="posterior")
    assert torch.equal(wide.mean, policy.mean)
    torch.testing.assert_close(wide.covariance_matrix, policy.covariance_matrix
                               + deformation.covariance_matrix, rtol=1e-12, atol=1e-14)


def test_bad_deformations_are_named(rng):
    policy = narrow_policy(rng)
    via = [ViaPoint(0.5, [0.0, 0.0], 1e-4)]
    with pytest.raises(ValueError, match=r"deformation must be a covariance of shape \(18, 18\)"):
        policy.condition(via, deform=torch.eye(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        policy.condition(via, deform=-1e3 * torch.eye(18, dtype=torch.float64))
    with pytest.raises(ValueError, match="deformation must be finite"):
        policy.condition(via, deform=torch.full((18, 18), float("nan"), dtype=torch.float64))
    with pytest.raises(TypeError, match="deformation must be a DMPPolicy"):
        policy.condition(via, deform="wide")
    with pytest.raises(ValueError, match="widen= or deform="):
        policy.condition(via, widen=1.0, deform=policy)
    with pytest.raises(ValueError, match="exploration must be 'kept' or 'posterior'"):
        policy.condition(via, deform=policy, deform_exploration="wide")
    with pytest.raises(ValueError, match="deform_exploration applies with deform="):
        policy.condition(via, deform_exploration="posterior")
    with pytest.raises(ValueError, match=r"Σ \+ Σ_δ is not positive definite"):
        policy.condition(via, deform=-1e3 * torch.eye(18, dtype=torch.float64),
                         deform_exploration="posterior")
    task = lambda th: -th.pow(2).sum(-1)  # noqa: E731
    with pytest.raises(ValueError, match="correction_exploration applies with "
                                         "correction_deformation"):
        PolicySearch(policy, task, samples=10, epsilon=0.5, correction_exploration="posterior")
    with pytest.raises(ValueError, match="correction_exploration must be 'kept' or "
                                         "'posterior', got 'wide'"):
        PolicySearch(policy, task, samples=10, epsilon=0.5, correction_deformation=True,
                     correction_exploration="wide")
    with pytest.raises(ValueError, match="correction_deformation"):
        PolicySearch(policy, lambda th: -th.pow(2).sum(-1), samples=10, epsilon=0.5,
                     correction_radius=1.0, correction_deformation=True)


def test_policy_search_deforms_by_its_initial_policy():
    prior, task, late = one_dof_search_problem()
    search = PolicySearch(prior, task, samples=40, epsilon=0.5, seed=0,
                          teacher=ScheduledTeacher({4: late}),
                          fit_options={"min_variance": 1e-8}, correction_deformation=True)
    reference = PolicySearch(prior, task, samples=40, epsilon=0.5, seed=0,
                             fit_options={"min_variance": 1e-8})
    search.run(4, progress=False)
    reference.run(4, progress=False)
    expected = reference.policy.condition(late, deform=prior)
    torch.testing.assert_close(search.policy.mean, expected.mean, rtol=0, atol=0)
    assert search.fingerprint["correction_deformation"] is True
    assert "correction_deformation" not in reference.fingerprint


def test_policy_search_takes_the_deformation_posterior():
    prior, task, late = one_dof_search_problem()
    search = PolicySearch(prior, task, samples=40, epsilon=0.5, seed=0,
                          teacher=ScheduledTeacher({4: late}),
                          fit_options={"min_variance": 1e-8}, correction_deformation=True,
                          correction_exploration="posterior")
    reference = PolicySearch(prior, task, samples=40, epsilon=0.5, seed=0,
                             fit_options={"min_variance": 1e-8})
    search.run(4, progress=False)
    reference.run(4, progress=False)
    expected = reference.policy.condition(late, deform=prior, deform_exploration="posterior")
    torch.testing.assert_close(search.policy.mean, expected.mean, rtol=0, atol=0)
    torch.testing.assert_close(search.policy.covariance_matrix, expected.covariance_matrix,
                               rtol=0, atol=0)
    assert search.fingerprint["correction_exploration"] == "posterior"
    assert "correction_exploration" not in reference.fingerprint
    # corrected() is that same conditioning, for a policy a caller hands it.
    again = search.corrected(reference.policy, late)
    torch.testing.assert_close(again.covariance_matrix, expected.covariance_matrix, rtol=0,
                               atol=0)


def test_the_priors_by_name_set_the_search_they_name():
    from vptorch.corrections import PRIORS, prior_options

    prior, task, late = one_dof_search_problem()
    expected = {"policy": (None, False, "kept"), "widened": (0.5, False, "kept"),
                "deformed": (None, True, "kept"), "deformed-posterior": (None, True, "posterior")}
    assert set(PRIORS) == set(expected)
    for name in PRIORS:
        search = PolicySearch(prior, task, samples=10, epsilon=0.5,
                              **prior_options(name, radius=0.5))
        assert (search.correction_radius, search.correction_deformation,
                search.correction_exploration) == expected[name]
    with pytest.raises(ValueError, match=r"one of \['policy', 'widened'"):
        prior_options("wide")
