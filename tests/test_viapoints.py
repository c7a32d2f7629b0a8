"""Conditioning against the dense joint Gaussian of (θ, y*) and against one-by-one updates."""

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_sample_moments

from vptorch import (
    DMP,
    DMPPolicy,
    MixturePolicy,
    ViaPoint,
    condition_gaussian,
    observation_model,
)


def random_policy(rng, dmp, F=1, context=None):
    P = dmp.num_params
    A = torch.tensor(rng.normal(size=(P, F)) * 5)
    X = rng.normal(size=(P, P))
    cov = torch.tensor(X @ X.T + np.eye(P))
    y0 = torch.tensor(rng.normal(size=dmp.num_dofs))
    yd0 = torch.tensor(rng.normal(size=dmp.num_dofs))
    return DMPPolicy(dmp, A, cov, y0=y0, yd0=yd0, context=context)


def dense_posterior(policy, via_points, context):
    """Condition the joint Gaussian of (θ, y*) by the textbook formula, in NumPy.

    The observation rows are built from ``DMP.linear_map`` (the dense map), independently of
    the stacking in ``observation_model``.
    """
    dmp = policy.dmp
    A = policy.mean_matrix.numpy()
    S = policy.covariance_matrix.numpy()
    if S.ndim == 3:
        S = S[0]
    mu = A @ context
    rows, c, y, noise = [], [], [], []
    for v in via_points:
        M, off = dmp.linear_map(torch.tensor([v.time]), policy.y0, policy.yd0, v.derivative)
        dofs = range(dmp.num_dofs) if v.dofs is None else v.dofs
        target = v.position.numpy() if v.is_contextual else None
        for i, d in enumerate(dofs):
            rows.append(M[0, d].numpy())
            c.append(off[0, d].item())
            y.append(target[i] @ context if target is not None else v.position[i].item())
            noise.append(v.variance[i].item())
    H, c, y = np.array(rows), np.array(c), np.array(y)
    joint_cov = H @ S @ H.T + np.diag(noise)  # Cov(y*), with Cov(θ, y*) = S Hᵀ
    gain = np.linalg.solve(joint_cov, H @ S).T
    return mu + gain @ (y - H @ mu - c), S - gain @ H @ S


def check_against_dense(policy, via_points, context, rtol=1e-8):
    posterior = policy.condition(via_points)
    mean_ref, cov_ref = dense_posterior(policy, via_points, context)
    at = posterior.with_context(torch.tensor(context))
    np.testing.assert_allclose(at.mean.numpy(), mean_ref, rtol=rtol, atol=rtol * np.abs(mean_ref).max())
    np.testing.assert_allclose(at.covariance_matrix.numpy(), cov_ref, rtol=rtol,
                               atol=rtol * np.abs(cov_ref).max())
    return posterior


def test_fixed_via_points_match_dense(rng):
    dmp = DMP(2, 5)
    policy = random_policy(rng, dmp)
    vias = [ViaPoint(0.3, [1.0, -1.0], 0.01), ViaPoint(0.8, [2.0, 0.5], [0.1, 0.02])]
    check_against_dense(policy, vias, np.ones(1))


def test_partial_dofs_and_velocity_via_points_match_dense(rng):
    dmp = DMP(3, 4)
    policy = random_policy(rng, dmp)
    vias = [
        ViaPoint(0.25, [0.7], 1e-3, dofs=[2]),
        ViaPoint(0.5, [1.0, -3.0], 1e-2, dofs=[0, 2], derivative=1),
        ViaPoint(0.9, [4.0], 1e-2, dofs=[1], derivative=2),
        ViaPoint(1.0, [0.1, 0.2, 0.3], 1e-4),
    ]
    check_against_dense(policy, vias, np.ones(1))


def test_contextual_via_point_models_match_dense_per_context(rng):
    dmp = DMP(2, 4)
    F = 3
    policy = random_policy(rng, dmp, F=F, context=torch.tensor([0.5, -0.2, 1.0]))
    B1 = rng.normal(size=(2, F))
    B2 = rng.normal(size=(1, F))
    vias = [ViaPoint(0.4, B1, 0.01), ViaPoint(0.7, B2, 0.05, dofs=[1]),
            ViaPoint(0.9, [1.0, 2.0], 0.1)]
    posterior = None
    for context in ([0.5, -0.2, 1.0], [1.3, 0.7, 1.0], [-2.0, 0.0, 1.0]):
        posterior = check_against_dense(policy, vias, np.array(context))
    # The mean matrix is context-free: one posterior serves every context.
    assert posterior.mean_matrix.shape == (dmp.num_params, F)


def independent_dofs_policy(rng, dmp, F=1, context=None, batch=()):
    """A prior with random covariances per DoF and none between DoFs (block diagonal)."""
    W = dmp.num_basis + 1
    blocks = []
    for _ in range(dmp.num_dofs):
        X = rng.normal(size=(W, W))
        blocks.append(torch.tensor(X @ X.T + np.eye(W)))
    A = torch.tensor(rng.normal(size=batch + (dmp.num_params, F)) * 5)
    y0 = torch.tensor(rng.normal(size=dmp.num_dofs))
    yd0 = torch.tensor(rng.normal(size=dmp.num_dofs))
    return DMPPolicy(dmp, A, torch.block_diag(*blocks), y0=y0, yd0=yd0, context=context)


def test_independent_dofs_split_matches_dense(rng):
    """All-DoF via-points on a block-diagonal prior take the per-DoF route: same posterior."""
    dmp = DMP(3, 5)
    policy = independent_dofs_policy(rng, dmp)
    assert policy._dofs_independent and not random_policy(rng, dmp)._dofs_independent
    vias = [ViaPoint(0.2, rng.normal(size=3), 1e-3), ViaPoint(0.6, rng.normal(size=3), 1e-6),
            ViaPoint(0.6, rng.normal(size=3), [0.1, 0.2, 0.3], derivative=1),
            ViaPoint(0.9, rng.normal(size=3), 1e-2, derivative=2)]
    posterior = check_against_dense(policy, vias, np.ones(1))
    assert posterior._dofs_independent  # the posterior is block diagonal again
    W = dmp.num_basis + 1
    assert torch.count_nonzero(posterior.scale_tril[W:, :W]) == 0


def test_independent_dofs_split_with_contexts_and_batches(rng):
    dmp = DMP(2, 4)
    F = 3
    policy = independent_dofs_policy(rng, dmp, F=F, context=torch.tensor([0.5, -0.2, 1.0]))
    vias = [ViaPoint(0.4, rng.normal(size=(2, F)), 0.01), ViaPoint(0.9, [1.0, 2.0], 0.1)]
    for context in ([0.5, -0.2, 1.0], [1.3, 0.7, 1.0]):
        check_against_dense(policy, vias, np.array(context))
    # A batch of prior means: each batch member is conditioned as on its own.
    batched = independent_dofs_policy(rng, dmp, batch=(3,))
    posterior = batched.condition(vias[1:])
    for b in range(3):
        single = DMPPolicy(dmp, batched.mean_matrix[b], batched.covariance_matrix[b],
                           y0=batched.y0, yd0=batched.yd0).condition(vias[1:])
        torch.testing.assert_close(posterior.mean[b], single.mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(posterior.scale_tril[b], single.scale_tril,
                                   rtol=1e-12, atol=1e-12)


def test_conditioning_gradcheck(rng):
    """Gradients of the posterior reach the via-point targets, the prior mean and its factor,
    on the per-DoF route and on the joint one."""
    dmp = DMP(2, 3)
    P, W = dmp.num_params, dmp.num_basis + 1
    y0 = torch.tensor(rng.normal(size=2))

    def posterior(target, mean_matrix, factor):
        L = factor.tril() + 2 * torch.eye(P)
        policy = DMPPolicy(dmp, mean_matrix, scale_tril=L, y0=y0)
        vias = [ViaPoint(0.3, target, 1e-2), ViaPoint(0.7, target.flip(0) * 2, 1e-3)]
        out = policy.condition(vias)
        return out.mean, out.scale_tril

    target = torch.tensor(rng.normal(size=2), requires_grad=True)
    mean_matrix = torch.tensor(rng.normal(size=(P, 1)), requires_grad=True)
    block = torch.tensor(rng.normal(size=(P, P)) * 0.3)
    block[W:, :W] = 0.0
    # A constant block-diagonal prior takes the per-DoF route.
    assert torch.autograd.gradcheck(lambda t, a: posterior(t, a, block), (target, mean_matrix))
    prior = DMPPolicy(dmp, mean_matrix.detach(), scale_tril=block.tril() + 2 * torch.eye(P), y0=y0)
    variance = torch.tensor([0.05, 0.2], requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda v: prior.condition([ViaPoint(0.4, [1.0, 2.0], v), ViaPoint(0.8, [0.5, -1.0], 0.1)]).mean,
        (variance,),
    )
    # Differentiating in L: the joint update, so that the zero blocks get their gradient too.
    for factor in (block, torch.tensor(rng.normal(size=(P, P)) * 0.3)):
        factor = factor.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(posterior, (target, mean_matrix, factor))


def test_joint_equals_one_by_one(rng):
    dmp = DMP(2, 8)
    policy = random_policy(rng, dmp)
    vias = [ViaPoint(t, rng.normal(size=2), 0.01 + t) for t in np.linspace(0.05, 1.0, 9)]
    joint = policy.condition(vias)
    sequential = policy
    for v in vias:
        sequential = sequential.condition(v)
    torch.testing.assert_close(joint.mean, sequential.mean, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(joint.covariance_matrix, sequential.covariance_matrix,
                               rtol=1e-9, atol=1e-12)


def test_via_point_is_reached_and_variance_shrinks():
    dmp = DMP(2, 20)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    target = torch.tensor([0.8, -0.4])
    posterior = prior.condition(ViaPoint(0.5, target, 1e-6))
    mean, cov = posterior.trajectory_moments(torch.tensor([0.5]))
    torch.testing.assert_close(mean[0], target, atol=1e-5, rtol=0)
    assert torch.all(torch.linalg.eigvalsh(cov[0]) < 1e-5)
    prior_cov = prior.trajectory_moments(torch.tensor([0.5]))[1]
    assert torch.all(torch.diagonal(cov[0]) < torch.diagonal(prior_cov[0]))


def test_a_via_point_at_the_start_says_it_cannot_move_the_policy():
    """y(0) = y0 and ẏ(0) = ẏ0 for every θ (the closed form's rows are 0 there), so the
    posterior is the prior; the acceleration at t = 0 does depend on θ."""
    dmp = DMP(2, 5)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.tensor([0.1, -0.2], dtype=torch.float64))
    for derivative in (0, 1):
        with pytest.warns(RuntimeWarning, match=r"via_points \[1\] at t = 0 cannot move the "
                                                 r"policy"):
            posterior = prior.condition([ViaPoint(0.5, [0.3, 0.3], 1e-2),
                                         ViaPoint(0.0, [1.0, 1.0], 1e-4, derivative=derivative)])
        alone = prior.condition([ViaPoint(0.5, [0.3, 0.3], 1e-2)])
        torch.testing.assert_close(posterior.mean, alone.mean, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(posterior.covariance_matrix, alone.covariance_matrix,
                                   rtol=1e-12, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        moved = prior.condition([ViaPoint(0.0, [1.0, 1.0], 1e-4, derivative=2)])
    assert not torch.allclose(moved.mean, prior.mean)


def start_warnings(call):
    """The t = 0 warnings ``call()`` gives: (file name, the via-points named) of each."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")  # repeats too, which the default filter would hide
        call()
    marker = " at t = 0 cannot move the policy"
    return [(Path(w.filename).name, str(w.message).split(marker)[0]) for w in caught
            if marker in str(w.message)]


def test_a_via_point_at_the_start_is_warned_of_once_at_the_callers_line():
    """Each step below the call warned again (a mixture once per component), from inside the
    library, and numbered the via-points of its own sub-list (the fixed-time ones)."""
    dmp = DMP(2, 5)
    y0 = torch.tensor([0.1, -0.2], dtype=torch.float64)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0, y0=y0)
    later = ViaPoint(0.5, [0.3, 0.3], 1e-2)
    unsure = ViaPoint(0.5, [0.3, 0.3], 1e-2, time_std=0.1)
    start = ViaPoint(0.0, y0, 1e-4)
    mixture = MixturePolicy(torch.zeros(2), [prior, prior.condition([later])])
    calls = {
        "fixed": lambda: prior.condition([later, start]),
        "uncertain first": lambda: prior.condition([unsure, start]),
        "widened": lambda: prior.condition([later, start], widen=2.0),
        "deformed": lambda: prior.condition([later, start], deform=prior),
        "mixture": lambda: mixture.condition([unsure, start]),
        "batched mixture with fallback": lambda: mixture.expand((3,)).condition(
            [unsure, start], fallback=prior, drop_fallback_below=0.5),
    }
    calls["the observation model"] = lambda: observation_model(dmp, [later, start], y0)
    for name, call in calls.items():
        assert start_warnings(call) == [(Path(__file__).name, "via_points [1]")], name
    velocity = ViaPoint(0.0, [0.0, 0.0], 1e-4, derivative=1)  # ẏ(0) = ẏ0 whatever θ too
    assert start_warnings(lambda: prior.condition([later, velocity])) == [
        (Path(__file__).name, "via_points [1]")]
    assert start_warnings(lambda: mixture.condition([later, unsure])) == []


def test_a_policy_without_contexts_moved_off_its_context_is_not_conditioned():
    """F = 1 was not checked: at Φ = (2,) the via-point went into A's one column and the mean
    passed through twice the via-point (0.6 for 0.3). Now refused as for F > 1."""
    dmp = DMP(2, 3)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.zeros(2, dtype=torch.float64))
    via = ViaPoint(0.5, [0.3, 0.3], 1e-4)
    at_one = prior.condition([via]).mean_trajectory(torch.tensor([0.5], dtype=torch.float64))
    torch.testing.assert_close(at_one, torch.full((1, 2), 0.3, dtype=torch.float64),
                               rtol=0, atol=1e-4)  # σ_y = 1e-4 against a prior of 10
    for context in ([2.0], [[1.0], [2.0]]):
        moved = prior.with_context(torch.tensor(context, dtype=torch.float64))
        for call in (lambda p: p.condition([via]),
                     lambda p: p.condition([ViaPoint(0.5, [0.3, 0.3], 1e-4, time_std=0.1)]),
                     lambda p: p.condition([via], widen=1.0)):
            with pytest.raises(ValueError, match=r"last feature to be the constant 1; .* "
                                                 r"last feature \[(1.0, )?2.0\]"):
                call(moved)
    moved = prior.with_context(torch.tensor([2.0], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"last feature to be the constant 1; .* \[2.0\]"):
        MixturePolicy(torch.zeros(2), [moved, moved]).condition([via])
    # F = 2 at Φ = (1, 2): the first feature is 1, the last is not.
    contextual = DMPPolicy(dmp, torch.zeros(dmp.num_params, 2, dtype=torch.float64),
                           prior.covariance_matrix, y0=prior.y0,
                           context=torch.tensor([1.0, 2.0], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"last feature to be the constant 1; .* \[2.0\]"):
        contextual.condition([via])


def test_condition_gaussian_names_inputs_that_do_not_fit():
    """The public low-level update gave a raw matmul error, or NaN for noise <= 0 or NaN H."""
    P = 4
    A, L = torch.zeros(P, 1, dtype=torch.float64), torch.eye(P, dtype=torch.float64)
    H, c = torch.ones(2, P, dtype=torch.float64), torch.zeros(2, dtype=torch.float64)
    B, noise = torch.zeros(2, 1, dtype=torch.float64), torch.ones(2, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"condition_gaussian needs .* H \(R, P\)"):
        condition_gaussian(A, L, torch.ones(2, P + 1, dtype=torch.float64), c, B, noise)
    for bad in (torch.zeros(2), -torch.ones(2)):
        with pytest.raises(ValueError, match="noise must be > 0"):
            condition_gaussian(A, L, H, c, B, bad.to(torch.float64))
    with pytest.raises(ValueError, match="H must be finite"):
        condition_gaussian(A, L, H * float("nan"), c, B, noise)
    mean, _ = condition_gaussian(A, L, H, c, B + 1, noise)  # a fitting problem still runs
    assert bool(torch.isfinite(mean).all())


def test_trajectory_moments_against_samples():
    dmp = DMP(2, 6)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.tensor([0.2, -0.1]))
    policy = prior.condition([ViaPoint(0.5, [0.3, 0.3], 1e-3)])
    times = torch.linspace(0, 1, 6)
    mean, cov = policy.trajectory_moments(times)
    samples = policy.sample_trajectories(times, (100_000,), generator=torch.Generator().manual_seed(1))
    assert_sample_moments(samples, mean, cov)


@pytest.mark.filterwarnings("ignore:via_points .* at t = 0 cannot move the policy")
def test_tiny_variance_and_ten_thousand_sequential_via_points(rng):
    dmp = DMP(2, 6)
    policy = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    times = np.linspace(0.0, 1.0, 50)
    for i in range(10_000):
        via = ViaPoint(times[i % 50], rng.normal(size=2) * 0.1, 1e-10)
        policy = policy.condition(via)
    L = policy.scale_tril
    assert torch.isfinite(L).all() and torch.isfinite(policy.mean).all()
    assert torch.all(L.diagonal() > 0)
    cov = policy.covariance_matrix
    # Σ = L Lᵀ is symmetric up to the GEMM's rounding: exactly with some of MKL's kernels,
    # within an ulp of its entries with others (its AVX2 path on an AMD EPYC: 2e-19 of 1e-3).
    torch.testing.assert_close(cov, cov.mT, rtol=0,
                               atol=4 * torch.finfo(cov.dtype).eps * float(cov.abs().max()))
    # Positive definite: a Cholesky factorisation of Σ_H itself succeeds.
    assert torch.linalg.cholesky_ex(cov).info == 0
    # The many contradicting targets at each time are averaged: the mean path sits between them.
    mean, _ = policy.trajectory_moments(torch.tensor(times))
    assert mean.abs().max() < 0.1


def test_tiny_variance_joint_stays_positive_definite():
    dmp = DMP(2, 60)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    ts = np.linspace(0.02, 1.0, 50)
    vias = [ViaPoint(t, [np.sin(6 * t), np.cos(3 * t)], 1e-10) for t in ts]
    posterior = prior.condition(vias)
    assert torch.linalg.cholesky_ex(posterior.covariance_matrix).info == 0
    mean, _ = posterior.trajectory_moments(torch.tensor(ts))
    # Within 10 standard deviations sqrt(σ_y) = 1e-5 of every target.
    np.testing.assert_allclose(mean.numpy(), np.stack([np.sin(6 * ts), np.cos(3 * ts)], 1), atol=1e-4)


def test_batched_start_state_gives_batched_posterior(rng):
    """Three start states at once: each posterior equals its own dense conditioning."""
    dmp = DMP(2, 3)
    P = dmp.num_params
    starts = torch.tensor(rng.normal(size=(3, 2)))
    vias = [ViaPoint(0.5, [1.0, -1.0], 0.1), ViaPoint(0.8, [0.3], 0.05, dofs=[1])]
    batched = DMPPolicy(dmp, torch.zeros(P, 1), torch.eye(P), y0=starts).condition(vias)
    assert batched.mean.shape == (3, P) and batched.covariance_matrix.shape == (3, P, P)
    for b in range(3):
        single = DMPPolicy(dmp, torch.zeros(P, 1), torch.eye(P), y0=starts[b])
        mean_ref, cov_ref = dense_posterior(single, vias, np.ones(1))
        np.testing.assert_allclose(batched.mean[b].numpy(), mean_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(batched.covariance_matrix[b].numpy(), cov_ref, rtol=1e-9,
                                   atol=1e-12)
    assert not torch.allclose(batched.mean[0], batched.mean[1])  # the start state matters


def core_devices():
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", core_devices())
@pytest.mark.parametrize("dtype, rtol", [(torch.float32, 2e-4), (torch.float64, 1e-9)])
def test_conditioning_in_each_dtype_and_device_matches_dense_float64(dtype, rtol, device, rng):
    """The posterior keeps the prior's dtype and device, and matches the float64 dense
    reference to a tolerance of the dtype (moderate variances: float32 has 7 digits)."""
    dmp = DMP(2, 5)
    P = dmp.num_params
    X = rng.normal(size=(P, P))
    prior64 = DMPPolicy(dmp, torch.tensor(rng.normal(size=(P, 1))), torch.tensor(X @ X.T / P)
                        + torch.eye(P), y0=torch.tensor([0.2, -0.1]))
    vias = [ViaPoint(t, rng.normal(size=2), 0.05) for t in (0.3, 0.6, 0.9)]
    prior = DMPPolicy(dmp, prior64.mean_matrix.to(dtype=dtype, device=device),
                      prior64.covariance_matrix.to(dtype=dtype, device=device),
                      y0=prior64.y0.to(dtype=dtype, device=device))
    posterior = prior.condition(vias)
    assert posterior.loc.dtype == dtype and posterior.loc.device.type == device
    mean_ref, cov_ref = dense_posterior(prior64, vias, np.ones(1))
    np.testing.assert_allclose(posterior.mean.double().cpu().numpy(), mean_ref, rtol=rtol,
                               atol=rtol * np.abs(mean_ref).max())
    np.testing.assert_allclose(posterior.covariance_matrix.double().cpu().numpy(), cov_ref,
                               rtol=rtol, atol=rtol * np.abs(cov_ref).max())
    mean_t, cov_t = posterior.trajectory_moments(torch.tensor([0.3, 0.6], device=device))
    assert mean_t.dtype == cov_t.dtype == dtype and mean_t.device.type == device


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(time=-0.1, position=[1.0], variance=1.0), "time"),
        (dict(time=float("nan"), position=[1.0], variance=1.0), "time"),
        (dict(time=0.5, position=[1.0], variance=0.0), "variance"),
        (dict(time=0.5, position=[1.0], variance=-1.0), "variance"),
        (dict(time=0.5, position=[1.0], variance=float("inf")), "variance"),
        (dict(time=0.5, position=[1.0, 2.0], variance=[1.0, 1.0, 1.0]), "variance"),
        (dict(time=0.5, position=[float("nan")], variance=1.0), "position"),
        (dict(time=0.5, position=[[[1.0]]], variance=1.0), "position"),
        (dict(time=0.5, position=[1.0, 2.0], variance=1.0, dofs=[0]), "dofs"),
        (dict(time=0.5, position=[1.0, 2.0], variance=1.0, dofs=[1, 1]), "dofs"),
        (dict(time=0.5, position=[1.0], variance=1.0, derivative=3), "derivative"),
        # True was taken as 1, a velocity via-point.
        (dict(time=0.5, position=[1.0], variance=1.0, derivative=True),
         "derivative must be 0, 1 or 2, got True"),
    ],
)
def test_bad_via_points(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ViaPoint(**kwargs)


@pytest.mark.parametrize("dofs", [1, 1.0, [1.0], [True], "1", [None]])
def test_dofs_that_are_not_a_sequence_of_ints_are_named(dofs):
    with pytest.raises(TypeError, match="dofs must be a sequence of int DoF indices"):
        ViaPoint(0.5, [1.0], 1.0, dofs=dofs)


def test_dofs_take_integers_of_any_kind():
    for dofs in ([1], (1,), [np.int64(1)], torch.tensor([1])):
        assert ViaPoint(0.5, [1.0], 1.0, dofs=dofs).dofs == [1]


def test_via_points_inconsistent_with_policy():
    dmp = DMP(2, 3)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(2))
    with pytest.raises(ValueError, match="outside the movement"):
        prior.condition([ViaPoint(1.5, [1.0, 1.0], 0.1)])
    with pytest.raises(ValueError, match="dofs"):
        prior.condition([ViaPoint(0.5, [1.0], 0.1, dofs=[2])])
    with pytest.raises(ValueError, match="D = 2"):
        prior.condition([ViaPoint(0.5, [1.0, 1.0, 1.0], 0.1)])
    with pytest.raises(ValueError, match="feature columns"):
        prior.condition([ViaPoint(0.5, np.ones((2, 3)), 0.1)])
    # A teacher with nothing to say changes nothing (the same policy object, not a copy).
    assert prior.condition([]) is prior
    assert prior.condition(()) is prior
    with pytest.raises(TypeError, match="via_points"):
        prior.condition([(0.5, [1.0, 1.0])])
    for bad in (3, None, 0.5, "via"):  # not a sequence at all
        with pytest.raises(TypeError, match="via_points must be a sequence of ViaPoint"):
            prior.condition(bad)
    with pytest.raises(TypeError, match="via_points"):
        observation_model(dmp, [(0.5, 1.0)], torch.zeros(2))
    for features in (0, -1, 1.5):  # 0 gave targets of shape (R, 0): no model at all
        with pytest.raises(ValueError, match="num_features must be an integer >= 1"):
            observation_model(dmp, good_one := [ViaPoint(0.5, [0.1, 0.2], 0.1)],
                              torch.zeros(2), num_features=features)
    assert observation_model(dmp, good_one, torch.zeros(2), num_features=3)[2].shape == (2, 3)
    # Among good ones, the bad item is found and named by its index.
    good = [ViaPoint(t, [0.1, 0.2], 0.1) for t in (0.2, 0.4)]
    with pytest.raises(ValueError, match=r"via_points\[2\] observes 3 DoFs"):
        prior.condition(good + [ViaPoint(0.5, [1.0, 1.0, 1.0], 0.1)])
    with pytest.raises(ValueError, match=r"via_points\[2\]\.dofs = \[5\]"):
        prior.condition(good + [ViaPoint(0.5, [1.0], 0.1, dofs=[5])])
    with pytest.raises(TypeError, match="got tuple"):
        prior.condition([good[0], (0.5, [1.0, 1.0]), good[1]])
    with pytest.raises(ValueError, match=r"via_points\[1\]\.time = 2.0"):
        prior.condition([good[0], ViaPoint(2.0, [1.0, 1.0], 0.1), good[1]])


def test_gradcheck_with_fewer_observed_rows_than_context_features(rng):
    """One contextual via-point on one DoF (R = 1 < F = 5) is differentiable too, and the
    differentiable route gives the same posterior as the fast one."""
    dmp = DMP(2, 3)
    P, F = dmp.num_params, 5
    context = torch.tensor(np.append(rng.uniform(size=F - 1), 1.0))
    A = torch.tensor(rng.normal(size=(P, F)), requires_grad=True)
    B = torch.tensor(rng.normal(size=(1, F)))

    def posterior(A):
        policy = DMPPolicy(dmp, A, 2 * torch.eye(P), y0=torch.zeros(2), context=context)
        out = policy.condition([ViaPoint(0.5, B, 0.1, dofs=[1])])
        return out.mean, out.scale_tril

    assert torch.autograd.gradcheck(posterior, (A,))
    with torch.no_grad():
        fast = posterior(A)
    for a, b in zip(fast, posterior(A), strict=True):
        torch.testing.assert_close(a, b.detach(), rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- near-exact via-points
def exact_posterior(mean_matrix, L, H, offset, targets, noise, digits=60):
    """Eqs. (20)–(21) in ``digits``-digit arithmetic (mpmath): (A_H, Σ_H) as float64."""
    import mpmath

    with mpmath.workdps(digits):
        def mp(t):
            return mpmath.matrix(t.tolist())

        S = mp(L) * mp(L).T
        Hm = mp(H)
        noise_m = mpmath.diag([mpmath.mpf(float(x)) for x in noise])
        gain = S * Hm.T * mpmath.inverse(Hm * S * Hm.T + noise_m)
        residual = mp(targets) - mp(offset[:, None]) * mpmath.matrix(
            [[0] * (targets.shape[1] - 1) + [1]])
        mean = mp(mean_matrix) + gain * (residual - Hm * mp(mean_matrix))
        cov = S - gain * Hm * S
        return (np.array(mean.tolist(), dtype=float), np.array(cov.tolist(), dtype=float))


def random_problem(rows=3, P=12, F=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(P, P, generator=g, dtype=torch.float64)
    L = torch.linalg.cholesky(X @ X.T + torch.eye(P, dtype=torch.float64)) * 10
    H = torch.randn(rows, P, generator=g, dtype=torch.float64)
    A = torch.randn(P, F, generator=g, dtype=torch.float64)
    offset = torch.randn(rows, generator=g, dtype=torch.float64)
    targets = torch.randn(rows, F, generator=g, dtype=torch.float64) * 10
    return A, L, H, offset, targets


def assert_exact(result, exact, rtol):
    mean, tril = result
    mean_ref, cov_ref = exact
    assert np.abs(mean.numpy() - mean_ref).max() <= rtol * np.abs(mean_ref).max()
    cov = (tril @ tril.mT).numpy()
    assert np.abs(cov - cov_ref).max() <= rtol * np.abs(cov_ref).max()
    assert torch.all(tril.diagonal() > 0) and torch.equal(tril, tril.tril())


# Signal-to-noise ratios from 1e2 to 1e304. The information form alone lost digits as
# ε √SNR: 1e-5 relative at σ = 1e-18, every digit at 1e-40 (measured before this test).
@pytest.mark.parametrize("variance", [1e2, 1e-2, 1e-6, 1e-14, 1e-24, 1e-80, 1e-300])
def test_near_exact_via_points_match_60_digit_arithmetic(variance):
    A, L, H, offset, targets = random_problem()
    noise = torch.full((3,), variance, dtype=torch.float64)
    exact = exact_posterior(A, L, H, offset, targets, noise)
    assert_exact(condition_gaussian(A, L, H, offset, targets, noise), exact, rtol=1e-13)


def test_contradicting_near_exact_via_points_are_averaged_exactly():
    # The same row twice with targets 1 apart, σ = 1e-300: the posterior is the one row at
    # half the variance through the mean target (the likelihoods multiply).
    A, L, H, offset, targets = random_problem()
    H2, offset2 = torch.cat([H, H[:1]]), torch.cat([offset, offset[:1]])
    targets2 = torch.cat([targets, targets[:1] + 1.0])
    for variance in (1e-10, 1e-40, 1e-300):
        noise = torch.full((4,), variance, dtype=torch.float64)
        exact = exact_posterior(A, L, H2, offset2, targets2, noise, digits=700)
        assert_exact(condition_gaussian(A, L, H2, offset2, targets2, noise), exact, rtol=1e-13)


@pytest.mark.parametrize("rows, P, noise", [
    (10, 4, torch.logspace(-20, -19, 10)),  # every direction pinned: a weighted fit
    (30, 12, torch.logspace(-12, -11, 30)),
    (21, 12, torch.tensor([1e-30] + [1.0] * 20)),  # one near-exact row among loose ones
    (8, 12, torch.tensor([1e-30] * 3 + [1e-2] * 5)),
    (10, 4, torch.tensor([1e-20] * 6 + [1e-1] * 4)),  # the near-exact rows pin every direction
    (15, 12, torch.tensor([1e-20] * 12 + [1e-2] * 3)),
    (10, 4, torch.tensor([1e-30] * 5 + [1e-9] * 5)),
])
def test_many_rows_of_mixed_exactness_match_exact_arithmetic(rows, P, noise):
    A, L, H, offset, targets = random_problem(rows=rows, P=P, F=1, seed=3)
    noise = noise.to(torch.float64)
    exact = exact_posterior(A, L, H, offset, targets, noise, digits=120)
    assert_exact(condition_gaussian(A, L, H, offset, targets, noise), exact, rtol=1e-13)


@pytest.mark.parametrize("near_exact", [10, 3])
def test_near_exact_rows_on_some_parameters_only_match_exact_arithmetic(near_exact):
    # Via-points on one DoF of a correlated joint update: the near-exact rows touch 4 of 8
    # parameters (10 of them pin those 4; 3 do not), two loose rows touch all.
    rows = near_exact + 2
    A, L, H, offset, targets = random_problem(rows=rows, P=8, F=1, seed=3)
    H = H.clone()
    H[:near_exact, 4:] = 0
    noise = torch.tensor([1e-20] * near_exact + [1e-2] * 2, dtype=torch.float64)
    exact = exact_posterior(A, L, H, offset, targets, noise, digits=150)
    assert_exact(condition_gaussian(A, L, H, offset, targets, noise), exact, rtol=1e-13)


def test_a_near_exact_via_point_per_dof_equals_the_joint_update_and_exact_arithmetic():
    dmp = DMP(2, 5)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.tensor([0.1, -0.2], dtype=torch.float64))
    vias = [ViaPoint(0.5, [1.0, 1.0], 1e-300), ViaPoint(0.8, [0.5, 2.0], 1e-280)]
    H, c, B, noise = observation_model(dmp, vias, prior.y0)
    exact = exact_posterior(prior.mean_matrix, prior.scale_tril, H, c, B, noise)
    split = prior.condition(vias)  # D independent updates (the prior has no DoF correlation)
    assert_exact((split.mean_matrix, split.scale_tril), exact, rtol=1e-13)
    # In information form alone, |θ| reached 3.2e8 (exact: 972): it hit the targets, wrongly.
    joint = condition_gaussian(prior.mean_matrix, prior.scale_tril, H, c, B, noise)
    assert_exact(joint, exact, rtol=1e-13)
    times = torch.tensor([0.5, 0.8], dtype=torch.float64)
    torch.testing.assert_close(split.mean_trajectory(times),
                               torch.tensor([[1.0, 1.0], [0.5, 2.0]], dtype=torch.float64))


def test_the_covariance_form_has_gradients():
    A, L, H, offset, targets = random_problem(rows=2, P=4, F=1, seed=5)
    noise = torch.full((2,), 1e-12, dtype=torch.float64)

    def posterior(mean_matrix, tril):
        mean, new_tril = condition_gaussian(mean_matrix, tril.tril(), H, offset, targets, noise)
        return mean, new_tril

    assert torch.autograd.gradcheck(posterior, (A.clone().requires_grad_(),
                                                (L / 10).clone().requires_grad_()))


def test_the_benchmarks_fifty_via_points_match_50_digit_arithmetic():
    # The information form's regime (SNR 5e6): exact to rounding, although the float64
    # one-shot Kalman solve of benchmarks/bench_dmp.py differs from it by 4e-6.
    dmp = DMP(2, 60)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5,
                                 y0=torch.zeros(2, dtype=torch.float64))
    ts = np.linspace(0.02, 1.0, 50)
    vias = [ViaPoint(t, [np.sin(6 * t), np.cos(3 * t)], 1e-4) for t in ts]
    H, c, B, noise = observation_model(dmp, vias, prior.y0)
    posterior = prior.condition(vias)
    W = dmp.num_basis + 1
    for j in range(2):  # the prior has no correlation between DoFs: each DoF on its own
        rows, block = slice(j, None, 2), slice(j * W, (j + 1) * W)
        exact = exact_posterior(prior.mean_matrix[block], prior.scale_tril[block, block],
                                H[rows, block], c[rows], B[rows], noise[rows], digits=50)
        assert_exact((posterior.mean_matrix[block], posterior.scale_tril[block, block]),
                     exact, rtol=1e-13)
    assert not posterior.scale_tril[W:, :W].any()


@pytest.mark.parametrize("variance", [1e2, 1e-2, 1e-6, 1e-14])
def test_near_exact_via_points_in_float32_keep_float32_accuracy(variance):
    # float32 switches to the covariance form at SNR 1e4: the information form alone was off
    # by 7e-5 at 1e6 and 5.5 (every digit) at 1e18.
    A, L, H, offset, targets = random_problem()
    noise = torch.full((3,), variance, dtype=torch.float64)
    exact = exact_posterior(A, L, H, offset, targets, noise)
    mean, tril = condition_gaussian(A.float(), L.float(), H.float(), offset.float(),
                                    targets.float(), noise.float())
    assert mean.dtype == tril.dtype == torch.float32
    assert_exact((mean.double(), tril.double()), exact, rtol=2e-6)


def test_a_near_exact_row_repeated_more_often_than_parameters_is_one_row():
    # 13 copies of one row (σ = 1e-30, targets spread by 1) on 12 parameters: one direction
    # pinned at the mean target, eleven free; counted as 13 rows it would look like a fit.
    A, L, H, offset, targets = random_problem(rows=1, P=12, F=1, seed=8)
    H13, offset13 = H.expand(13, 12).contiguous(), offset.expand(13).contiguous()
    targets13 = targets + torch.arange(13, dtype=torch.float64)[:, None]
    noise = torch.full((13,), 1e-30, dtype=torch.float64)
    exact = exact_posterior(A, L, H13, offset13, targets13, noise, digits=150)
    assert_exact(condition_gaussian(A, L, H13, offset13, targets13, noise), exact, rtol=1e-13)


def test_a_loose_row_repeated_beside_a_near_exact_one_counts_both_copies():
    """The covariance form merges repeated rows (summed precision) before its array
    algorithm; a loose row given twice (σ = 0.1, targets 1 apart) next to a near-exact one
    (σ = 1e-30, which selects that form) must count as two observations. Only near-exact
    repeats were tested, where the merged variance does not matter (a mutant that halved
    it survived)."""
    A, L, H, offset, targets = random_problem(rows=2, P=12, F=1, seed=5)
    H3, offset3 = torch.cat([H, H[1:]]), torch.cat([offset, offset[1:]])
    targets3 = torch.cat([targets, targets[1:] + 1.0])
    noise = torch.tensor([1e-30, 1e-1, 1e-1], dtype=torch.float64)
    exact = exact_posterior(A, L, H3, offset3, targets3, noise, digits=120)
    assert_exact(condition_gaussian(A, L, H3, offset3, targets3, noise), exact, rtol=1e-13)


def test_fixed_and_uncertain_via_points_in_one_call_condition_on_both():
    """In any order, one call equals the fixed ones first and then the uncertain one (the
    likelihoods multiply), and the fixed one is reached (σ = 1e-3)."""
    dmp = DMP(2, 10)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=100.0,
                                 y0=torch.zeros(2))
    fixed = ViaPoint(0.3, [0.5, -0.2], 1e-6)
    unsure = ViaPoint(0.7, [0.1, 0.4], 1e-4, time_std=0.05)
    one_by_one = prior.condition([fixed]).condition([unsure])
    for order in ([fixed, unsure], [unsure, fixed]):
        both = prior.condition(order)
        torch.testing.assert_close(both.mean_matrix, one_by_one.mean_matrix, rtol=1e-12,
                                   atol=1e-12)
        torch.testing.assert_close(both.covariance_matrix, one_by_one.covariance_matrix,
                                   rtol=1e-12, atol=1e-12)
        reached = both.mean_trajectory(torch.tensor([0.3]))[0]
        assert float((reached - torch.tensor([0.5, -0.2])).abs().max()) < 1e-2


@pytest.mark.parametrize("derivative", [0, 1, 2])
def test_trajectory_moments_of_each_derivative_against_autograd(rng, derivative):
    """Cov y^(k)(t) = J Σ Jᵀ with J = ∂y^(k)(t)/∂θ by autograd through the DMP's map."""
    dmp = DMP(2, 5)
    policy = random_policy(rng, dmp)
    times = torch.tensor([0.1, 0.45, 0.8])
    mean, cov = policy.trajectory_moments(times, derivative)

    def path(theta):
        return dmp.trajectory(theta, times, policy.y0, policy.yd0, derivative)

    J = torch.autograd.functional.jacobian(path, policy.loc)  # (T, D, P)
    expected = torch.einsum("tip,pq,tjq->tij", J, policy.covariance_matrix, J)
    torch.testing.assert_close(cov, expected, rtol=1e-10, atol=1e-10 * float(expected.abs().max()))
    torch.testing.assert_close(mean, path(policy.loc), rtol=0, atol=0)


def test_from_prior_puts_the_goal_mean_where_the_movement_ends():
    """The DMP's goal g is θ_j's first entry: the mean path of from_prior(goal_mean=g)
    is Eq. (1)'s solution (DOP853, conftest.ode_solve) with that goal and no forcing."""
    from conftest import ode_solve

    dmp = DMP(2, 6)
    y0, goal = torch.tensor([0.2, -0.1]), torch.tensor([1.0, 0.5])
    prior = DMPPolicy.from_prior(dmp, goal_variance=0.01, weight_variance=400.0, y0=y0,
                                 goal_mean=goal)
    times = dmp.time_grid(20)
    theta = torch.zeros(2, 7)
    theta[:, 0] = goal
    reference, _, _ = ode_solve(dmp, theta.reshape(-1), times, y0, torch.zeros(2))
    np.testing.assert_allclose(prior.mean_trajectory(times).numpy(), reference, rtol=1e-8,
                               atol=1e-9)
