"""LinearGaussian against scipy.stats and its own sample moments."""

import numpy as np
import pytest
import torch
from conftest import assert_sample_moments
from scipy import stats
from torch.distributions import MultivariateNormal, kl_divergence

from vptorch import LinearGaussian


def random_spd(rng, P):
    X = rng.normal(size=(P, P))
    return X @ X.T + P * np.eye(P)


# A registry of parameter sets every generic test runs over (torch.distributions' habit).
EXAMPLES = [
    dict(P=3, F=1, batch=()),
    dict(P=4, F=3, batch=(5,)),
    dict(P=2, F=2, batch=(2, 3)),
]


def make(example, rng):
    P, F, batch = example["P"], example["F"], example["batch"]
    A = torch.tensor(rng.normal(size=(P, F)))
    cov = torch.tensor(random_spd(rng, P))
    if F == 1 and not batch:
        return LinearGaussian(A, cov, validate_args=True), A, cov, torch.ones(1)
    context = torch.tensor(rng.normal(size=batch + (F,)))
    context[..., -1] = 1.0
    return LinearGaussian(A, cov, context=context, validate_args=True), A, cov, context


@pytest.mark.parametrize("example", EXAMPLES)
def test_shapes_and_moments(example, rng):
    pi, A, cov, context = make(example, rng)
    assert pi.batch_shape == example["batch"] and pi.event_shape == (example["P"],)
    torch.testing.assert_close(pi.mean, (context @ A.T).expand(pi.batch_shape + (example["P"],)))
    torch.testing.assert_close(pi.covariance_matrix, cov.expand(pi.batch_shape + cov.shape))
    torch.testing.assert_close(pi.variance, torch.diagonal(cov).expand_as(pi.mean))


@pytest.mark.parametrize("example", EXAMPLES)
def test_log_prob_and_entropy_match_scipy(example, rng):
    pi, A, cov, context = make(example, rng)
    x = pi.sample((4,))
    lp = pi.log_prob(x)
    mean = pi.mean.expand(x.shape)
    for index in np.ndindex(*x.shape[:-1]):
        ref = stats.multivariate_normal(mean[index].numpy(), cov.numpy()).logpdf(x[index].numpy())
        assert abs(lp[index].item() - ref) < 1e-10
    ref_entropy = stats.multivariate_normal(np.zeros(example["P"]), cov.numpy()).entropy()
    torch.testing.assert_close(pi.entropy(), torch.full(pi.batch_shape, ref_entropy))


def test_sample_moments_with_fixed_seed(rng):
    pi, A, cov, _ = make(EXAMPLES[0], rng)
    generator = torch.Generator().manual_seed(3)
    x = pi.sample((200_000,), generator=generator)
    assert_sample_moments(x, pi.mean, cov)
    again = pi.sample((200_000,), generator=torch.Generator().manual_seed(3))
    assert torch.equal(x, again)


def test_rsample_is_reparameterised():
    A = torch.randn(3, 1, requires_grad=True)
    L = torch.eye(3).requires_grad_()
    eps_check = torch.autograd.gradcheck(
        lambda a, s: LinearGaussian(a, scale_tril=s.tril() + 2 * torch.eye(3)).rsample(
            (2,), generator=torch.Generator().manual_seed(0)),
        (A, L),
    )
    assert eps_check


def test_with_context_and_expand(rng):
    pi, A, cov, _ = make(EXAMPLES[1], rng)
    other = torch.tensor(rng.normal(size=(7, 3)))
    moved = pi.with_context(other)
    assert moved.batch_shape == (7,)
    torch.testing.assert_close(moved.mean, other @ A.T)
    expanded = LinearGaussian(A[:, :1], cov).expand((2, 3))
    assert expanded.batch_shape == (2, 3) and expanded.sample().shape == (2, 3, 4)
    torch.testing.assert_close(expanded.log_prob(torch.zeros(4)),
                               LinearGaussian(A[:, :1], cov).log_prob(torch.zeros(4)).expand(2, 3))
    # The factor as given stays one (P, P), shared by the batch; scale_tril is broadcast.
    L = torch.linalg.cholesky(cov)
    assert expanded.scale_tril.shape == (2, 3, 4, 4)
    assert expanded.unbroadcasted_scale_tril.shape == (4, 4)
    torch.testing.assert_close(expanded.unbroadcasted_scale_tril, L, rtol=1e-12, atol=0)
    # A batch grows as torch's expand allows (new leading sizes, 1 → n), else it is named.
    assert moved.expand((5, 7)).batch_shape == (5, 7)
    for bad in ((3,), (7, 2), ()):
        with pytest.raises(ValueError, match=r"cannot expand a distribution of batch shape "
                                             r"\(7,\)"):
            moved.expand(bad)


def test_kl_divergence_against_closed_form(rng):
    P = 4
    p = LinearGaussian(torch.tensor(rng.normal(size=(P, 1))), torch.tensor(random_spd(rng, P)))
    q = LinearGaussian(torch.tensor(rng.normal(size=(P, 1))), torch.tensor(random_spd(rng, P)))
    S0, S1 = p.covariance_matrix.numpy(), q.covariance_matrix.numpy()
    m0, m1 = p.mean.numpy(), q.mean.numpy()
    d = m1 - m0
    ref = 0.5 * (np.trace(np.linalg.solve(S1, S0)) + d @ np.linalg.solve(S1, d) - P
                 + np.log(np.linalg.det(S1) / np.linalg.det(S0)))
    assert abs(kl_divergence(p, q).item() - ref) < 1e-10
    mvn = MultivariateNormal(q.mean, q.covariance_matrix)
    assert abs(kl_divergence(p, mvn).item() - ref) < 1e-10
    assert abs(kl_divergence(MultivariateNormal(p.mean, p.covariance_matrix), q).item() - ref) < 1e-10


def test_bad_parameters():
    A = torch.zeros(3, 1)
    with pytest.raises(ValueError, match="covariance_matrix must be positive definite"):
        LinearGaussian(A, torch.diag(torch.tensor([1.0, -1.0, 1.0])))
    with pytest.raises(ValueError, match="covariance_matrix must be symmetric"):
        LinearGaussian(A, torch.eye(3) + torch.triu(torch.ones(3, 3), 1))
    with pytest.raises(ValueError, match="covariance_matrix"):
        LinearGaussian(A, torch.eye(4))
    with pytest.raises(ValueError, match="covariance_matrix must be finite"):
        LinearGaussian(A, torch.eye(3) * float("nan"))
    with pytest.raises(ValueError, match="mean_matrix must be finite"):
        LinearGaussian(A * float("inf"), torch.eye(3))
    with pytest.raises(ValueError, match="mean_matrix must have shape"):
        LinearGaussian(torch.zeros(3), torch.eye(3))
    # F = 0 was a mean of 0 whatever the context, silently; P = 0 a raw torch error.
    for empty in (torch.zeros(3, 0), torch.zeros(0, 1)):
        with pytest.raises(ValueError, match=r"with P, F >= 1, got \((3, 0|0, 1)\)"):
            LinearGaussian(empty, torch.eye(empty.shape[0]), context=torch.zeros(empty.shape[1]))
    with pytest.raises(ValueError, match="scale_tril must have a strictly positive diagonal"):
        LinearGaussian(A, scale_tril=torch.zeros(3, 3))
    with pytest.raises(ValueError, match="exactly one"):
        LinearGaussian(A)
    with pytest.raises(ValueError, match="context"):
        LinearGaussian(torch.zeros(3, 2), torch.eye(3))
    with pytest.raises(ValueError, match="context"):
        LinearGaussian(torch.zeros(3, 2), torch.eye(3), context=torch.ones(3))
    pi = LinearGaussian(A, torch.eye(3), validate_args=True)
    with pytest.raises(ValueError):
        pi.log_prob(torch.zeros(2))


def test_upper_triangular_scale_tril_is_an_error_not_a_dropped_upper_part():
    """The old code took tril() of it: Σ = I for an upper U, silently."""
    U = torch.tensor([[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match="lower triangular"):
        LinearGaussian(torch.zeros(2, 1), scale_tril=U)


@pytest.mark.parametrize("dtype, asymmetry", [(torch.float64, 5e-9), (torch.float32, 2e-6)])
def test_symmetry_check_scales_with_the_dtype(dtype, asymmetry):
    """A covariance whose asymmetry is rounding for its dtype is accepted, as torch does."""
    S = torch.tensor([[2.0, 0.3], [0.3 + asymmetry, 1.0]], dtype=dtype)
    pi = LinearGaussian(torch.zeros(2, 1, dtype=dtype), S)
    torch.testing.assert_close(pi.covariance_matrix, 0.5 * (S + S.mT), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="symmetric"):
        LinearGaussian(torch.zeros(2, 1, dtype=dtype), S + torch.tensor([[0, 0], [0.1, 0]],
                                                                        dtype=dtype))


@pytest.mark.parametrize("scale", [1e8, 1e-8])
def test_symmetry_is_judged_relative_to_the_matrix(scale):
    """The tolerance is relative to the largest entry, whatever the units: a 1e8-sized
    covariance with 1e-9 relative asymmetry (0.1 absolute) is symmetric, a 1e-8-sized one
    with 1e-3 relative asymmetry (1e-11 absolute) is not."""
    S = scale * torch.tensor([[2.0, 0.3], [0.3, 1.0]], dtype=torch.float64)
    rounding, real = S.clone(), S.clone()
    rounding[1, 0] *= 1 + 1e-9
    real[1, 0] *= 1 + 1e-2
    LinearGaussian(torch.zeros(2, 1, dtype=torch.float64), rounding)
    with pytest.raises(ValueError, match="symmetric"):
        LinearGaussian(torch.zeros(2, 1, dtype=torch.float64), real)


def test_derived_distributions_keep_validate_args():
    """with_parameters, with_context and expand build their distribution without
    __init__: each keeps the value checks of log_prob that validate_args asked for."""
    A = torch.zeros(3, 2, dtype=torch.float64)
    pi = LinearGaussian(A, torch.eye(3, dtype=torch.float64), context=torch.ones(2),
                        validate_args=True)
    derived = [pi.with_parameters(A + 1, pi.unbroadcasted_scale_tril),
               pi.with_context(torch.ones(4, 2)), pi.expand((5,))]
    for d in derived:
        with pytest.raises(ValueError):
            d.log_prob(torch.full((3,), float("nan"), dtype=torch.float64))
    loose = LinearGaussian(A, torch.eye(3, dtype=torch.float64), context=torch.ones(2),
                           validate_args=False).with_context(torch.ones(2))
    assert bool(torch.isnan(loose.log_prob(torch.full((3,), float("nan"),
                                                      dtype=torch.float64))))


def test_a_modules_scale_tril_follows_an_optimiser_step():
    """The factor :meth:`set` wrote is returned exactly only while the parameters are those
    it wrote; after an optimiser's step, L is rebuilt from them (checked by hand)."""
    from vptorch import LinearGaussianModule

    S = torch.tensor([[2.0, 0.3], [0.3, 1.0]], dtype=torch.float64)
    module = LinearGaussianModule(2, covariance_matrix=S)
    with torch.no_grad():
        torch.testing.assert_close(module.scale_tril, torch.linalg.cholesky(S), rtol=0,
                                   atol=1e-15)
    optimiser = torch.optim.SGD(module.parameters(), lr=0.1)
    loss = -module().log_prob(torch.tensor([1.0, -2.0], dtype=torch.float64))
    loss.backward()
    optimiser.step()
    with torch.no_grad():
        by_hand = torch.diag(module.log_diag.exp())
        by_hand[1, 0] = module.tril_offdiag[1, 0]
        assert not torch.allclose(by_hand, torch.linalg.cholesky(S))
        torch.testing.assert_close(module.scale_tril, by_hand, rtol=0, atol=0)


def core_devices():
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", core_devices())
@pytest.mark.parametrize("dtype, rtol", [(torch.float32, 1e-4), (torch.float64, 1e-10)])
def test_log_prob_entropy_and_kl_in_each_dtype_and_device_match_scipy(dtype, rtol, device,
                                                                       rng):
    P, F = 4, 2
    A = rng.normal(size=(P, F))
    X = rng.normal(size=(P, P))
    S = X @ X.T + P * np.eye(P)
    phi = np.array([0.3, 1.0])
    pi = LinearGaussian(torch.tensor(A, dtype=dtype, device=device),
                        torch.tensor(S, dtype=dtype, device=device),
                        context=torch.tensor(phi, dtype=dtype, device=device))
    theta = rng.normal(size=(5, P))
    got = pi.log_prob(torch.tensor(theta, dtype=dtype, device=device))
    assert got.dtype == dtype and got.device.type == device
    ref = stats.multivariate_normal(A @ phi, S).logpdf(theta)
    np.testing.assert_allclose(got.double().cpu().numpy(), ref, rtol=rtol)
    assert pi.entropy().item() == pytest.approx(stats.multivariate_normal(A @ phi, S).entropy(),
                                                rel=rtol)
    sample = pi.sample((3,), generator=torch.Generator(device=device).manual_seed(0))
    assert sample.dtype == dtype and sample.device.type == device
    other = LinearGaussian(torch.zeros(P, F, dtype=dtype, device=device),
                           torch.eye(P, dtype=dtype, device=device),
                           context=pi.context)
    Sinv = np.eye(P)
    m = A @ phi
    kl_ref = 0.5 * (np.trace(Sinv @ S) + m @ m - P - np.linalg.slogdet(S)[1])
    assert kl_divergence(pi, other).item() == pytest.approx(kl_ref, rel=rtol)


def test_an_empty_batch_has_an_empty_log_density_with_validation_on():
    """torch's support check reshapes an empty value ambiguously (pytorch/pytorch#194548):
    log_prob of (0, P) raised a raw RuntimeError, for torch's MultivariateNormal too. The
    densities of a batch with one more row, cut to none, are the reference."""
    from vptorch import DMP, DMPPolicy, MixturePolicy

    dmp = DMP(2, 3)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.zeros(2, dtype=torch.float64))
    policy = DMPPolicy(dmp, prior.mean_matrix, prior.covariance_matrix, y0=prior.y0,
                       validate_args=True)
    mixture = MixturePolicy(torch.zeros(2), [policy, policy], validate_args=True)
    plain = LinearGaussian(torch.zeros(3, 1), torch.eye(3), validate_args=True)
    for distribution, P in ((policy, 8), (mixture, 8), (plain, 3)):
        one = distribution.log_prob(torch.zeros(1, P, dtype=torch.float64))
        none = distribution.log_prob(torch.zeros(0, P, dtype=torch.float64))
        assert none.shape == (0,) and none.dtype == one.dtype
        assert torch.equal(none, one[:0])
        with pytest.raises(ValueError, match="event_shape"):  # the shape checks still apply
            distribution.log_prob(torch.zeros(0, P + 1, dtype=torch.float64))
    with pytest.raises(ValueError, match="support"):  # and the support check, with entries
        policy.log_prob(torch.full((1, 8), float("nan"), dtype=torch.float64))


def test_a_generator_that_is_not_one_is_named_wherever_it_enters():
    from vptorch import DMP, DMPPolicy, LinearGaussianModule, MixturePolicy

    dmp = DMP(2, 3)
    policy = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0,
                                  y0=torch.zeros(2, dtype=torch.float64))
    mixture = MixturePolicy(torch.zeros(2), [policy, policy])
    message = r"generator must be a torch.Generator or None, got int"
    for draw in (lambda g: policy.sample((2,), generator=g),
                 lambda g: policy.rsample((2,), generator=g),
                 lambda g: policy.sample_trajectories(dmp.time_grid(3), (2,), generator=g),
                 lambda g: mixture.sample((2,), generator=g),
                 lambda g: LinearGaussianModule(3).as_actor(generator=g)):
        with pytest.raises(TypeError, match=message):
            draw(0)
        draw(torch.Generator().manual_seed(0))  # a real one passes


def test_policies_and_modules_name_bad_arguments():
    from vptorch import DMP, DMPPolicy, LinearGaussianModule

    dmp = DMP(2, 3)  # P = 8
    with pytest.raises(ValueError, match=r"mean_matrix must have P = 8 rows"):
        DMPPolicy(dmp, torch.zeros(5, 1), torch.eye(5), y0=torch.zeros(2))
    for not_a_dmp in (3, "DMP(2, 3)", None):  # "'int' object has no attribute 'num_params'"
        with pytest.raises(TypeError, match="dmp must be a vptorch.DMP, got"):
            DMPPolicy(not_a_dmp, torch.zeros(8, 1), torch.eye(8), y0=torch.zeros(2))
        with pytest.raises(TypeError, match="dmp must be a vptorch.DMP, got"):
            DMPPolicy.from_prior(not_a_dmp, goal_variance=1.0, weight_variance=1.0,
                                 y0=torch.zeros(2))
    with pytest.raises(ValueError, match="goal_variance"):
        DMPPolicy.from_prior(dmp, goal_variance=-1.0, weight_variance=1.0, y0=torch.zeros(2))
    with pytest.raises(ValueError, match=r"goal_mean must have shape \(2,\)"):
        DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(2),
                             goal_mean=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="num_features must be an integer >= 1"):
        DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(2),
                             num_features=0)
    with pytest.raises(ValueError, match=r"y0 must have shape \(\.\.\., 2\)"):
        DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(3))
    with pytest.raises(ValueError, match=r"num_features=2 needs context: .*\(\.\.\., 2\)"):
        DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(2),
                             num_features=2)
    policy = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0,
                                  y0=torch.zeros(2), num_features=2,
                                  context=torch.tensor([0.5, 1.0]))
    with pytest.raises(ValueError, match=r"context must have shape \(\.\.\., 2\)"):
        policy.with_context(torch.ones(3))
    with pytest.raises(ValueError, match="context must be finite"):
        policy.with_context(torch.tensor([float("nan"), 1.0]))
    with pytest.raises(TypeError, match="sample_shape must be a sequence of ints"):
        policy.sample(150)
    with pytest.raises(TypeError, match="sample_shape must be a sequence of ints"):
        policy.rsample((1.5,))
    with pytest.raises(ValueError, match="sample_shape must have non-negative sizes"):
        policy.sample((-1,))
    with pytest.raises(TypeError, match="batch_shape must be a sequence of ints"):
        policy.expand(4)
    with pytest.raises(ValueError, match="times must be finite, got a number beyond float"):
        policy.mean_trajectory(10**400)
    assert policy.sample(torch.Size([3])).shape == (3, 8)
    assert policy.sample([2, 3]).shape == (2, 3, 8)
    for bad in (2.7, 0, True):
        with pytest.raises(ValueError, match="num_params must be an integer >= 1"):
            LinearGaussianModule(bad)
    with pytest.raises(ValueError, match="num_features must be an integer >= 1"):
        LinearGaussianModule(3, 1.5)
