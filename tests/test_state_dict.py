"""Saving a learnt policy and loading it elsewhere: state_dict / from_state_dict.

Each round trip goes through a real file with ``torch.load``'s default ``weights_only=True``
(what a user should load a file with), and the rebuilt object is compared with the original
to the last digit: parameters, samples from one seed, paths, densities.
"""

import subprocess
import sys

import pytest
import torch

from vptorch import DMP, DMPPolicy, LinearGaussian, MixturePolicy, PolicySearch, ViaPoint


def through_file(state, tmp_path):
    path = tmp_path / "state.pt"
    torch.save(state, path)
    return torch.load(path, weights_only=True)


def same_policy(a, b, times):
    assert type(a) is type(b) and a.batch_shape == b.batch_shape
    for name in ("mean_matrix", "unbroadcasted_scale_tril", "context", "loc", "y0", "yd0"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and torch.equal(x, y), name
    draws = [p.sample((5,), generator=torch.Generator().manual_seed(3)) for p in (a, b)]
    assert torch.equal(*draws)
    assert torch.equal(a.log_prob(draws[0]), b.log_prob(draws[0]))
    assert torch.equal(a.dmp.positions(draws[0], times, a.y0, a.yd0),
                       b.dmp.positions(draws[0], times, b.y0, b.yd0))


def two_dof_prior(dtype=torch.float64, **dmp_options):
    dmp = DMP(2, 8, **dmp_options)
    return DMPPolicy.from_prior(dmp, goal_variance=10.0, weight_variance=1e3,
                                y0=torch.tensor([0.3, -0.2], dtype=dtype), dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_learnt_policy_round_trips_to_the_last_digit(tmp_path, dtype):
    prior = two_dof_prior(dtype, alpha=20.0, tau=1.25, centers=torch.linspace(1, 0.05, 8))
    times = prior.dmp.time_grid(50, dtype=dtype)

    def task(theta):
        return -(prior.dmp.positions(theta, times, prior.y0) - 0.5).pow(2).sum((-1, -2))

    search = PolicySearch(prior, task, samples=30, epsilon=0.5, seed=0,
                          via_points=[ViaPoint(0.5, [0.4, 0.1], 1e-3)])
    search.run(3, progress=False)
    learnt = search.policy  # correlated after the updates, in the policy's dtype
    loaded = DMPPolicy.from_state_dict(through_file(learnt.state_dict(), tmp_path))
    same_policy(learnt, loaded, times)
    assert repr(loaded.dmp) == repr(learnt.dmp)
    assert torch.equal(loaded.dmp.centers, learnt.dmp.centers)
    assert torch.equal(loaded.dmp.widths, learnt.dmp.widths)
    # The loaded policy conditions as the original does.
    via = ViaPoint(0.8, [0.1, 0.2], 1e-4)
    same_policy(learnt.condition([via]), loaded.condition([via]), times)


def test_contextual_and_expanded_policies_keep_their_batch(tmp_path):
    dmp = DMP(1, 5)
    contexts = torch.tensor([[0.5, 1.0], [1.5, 1.0], [2.0, 1.0]], dtype=torch.float64)
    generator = torch.Generator().manual_seed(0)
    A = torch.randn(dmp.num_params, 2, dtype=torch.float64, generator=generator)
    policy = DMPPolicy(dmp, A, torch.eye(dmp.num_params, dtype=torch.float64),
                       y0=[0.0], context=contexts)
    times = dmp.time_grid(20)
    loaded = DMPPolicy.from_state_dict(through_file(policy.state_dict(), tmp_path))
    same_policy(policy, loaded, times)
    assert loaded.batch_shape == (3,)
    expanded = DMPPolicy.from_state_dict(through_file(policy.expand((4, 3)).state_dict(),
                                                      tmp_path))
    assert expanded.batch_shape == (4, 3)
    same_policy(policy.expand((4, 3)), expanded, times)
    gaussian = LinearGaussian(A, torch.eye(dmp.num_params, dtype=torch.float64),
                              context=contexts[0])
    again = LinearGaussian.from_state_dict(through_file(gaussian.state_dict(), tmp_path))
    assert torch.equal(again.loc, gaussian.loc)
    assert torch.equal(again.covariance_matrix, gaussian.covariance_matrix)


def test_a_mixture_round_trips_with_one_shared_dmp(tmp_path):
    prior = two_dof_prior()
    mixture = MixturePolicy.around_samples(prior, 3, generator=torch.Generator().manual_seed(1))
    mixture = mixture.condition([ViaPoint(0.4, [0.5, 0.5], 1e-2)])  # weights not uniform
    loaded = MixturePolicy.from_state_dict(through_file(mixture.state_dict(), tmp_path))
    assert torch.equal(loaded.logits, mixture.logits)
    assert all(c.dmp is loaded.components[0].dmp for c in loaded.components)
    times = prior.dmp.time_grid(30)
    for a, b in zip(mixture.components, loaded.components, strict=True):
        same_policy(a, b, times)
    draws = [m.sample((6,), generator=torch.Generator().manual_seed(2))
             for m in (mixture, loaded)]
    assert torch.equal(*draws)
    assert torch.equal(mixture.log_prob(draws[0]), loaded.log_prob(draws[0]))
    batched = MixturePolicy.from_state_dict(through_file(mixture.expand((2,)).state_dict(),
                                                         tmp_path))
    assert batched.batch_shape == (2,) and torch.equal(batched.mean, mixture.expand((2,)).mean)


def test_a_saved_policy_loads_in_another_process(tmp_path):
    prior = two_dof_prior().condition([ViaPoint(0.5, [1.0, 0.0], 1e-4)])
    path = tmp_path / "policy.pt"
    torch.save(prior.state_dict(), path)
    code = ("import sys, torch; from vptorch import DMPPolicy; "
            "p = DMPPolicy.from_state_dict(torch.load(sys.argv[1])); "
            "torch.save(p.mean_trajectory(p.dmp.time_grid(40)), sys.argv[2])")
    out = tmp_path / "mean.pt"
    subprocess.run([sys.executable, "-c", code, str(path), str(out)], check=True)
    assert torch.equal(torch.load(out), prior.mean_trajectory(prior.dmp.time_grid(40)))


def test_bad_states_are_named():
    prior = two_dof_prior()
    state = prior.state_dict()
    with pytest.raises(TypeError, match=r"state must be the dict of DMPPolicy.state_dict\(\)"):
        DMPPolicy.from_state_dict([state])
    with pytest.raises(ValueError, match=r"lacks \['y0'\]"):
        DMPPolicy.from_state_dict({k: v for k, v in state.items() if k != "y0"})
    with pytest.raises(ValueError, match=r"unknown entries \['extra'\]"):
        DMPPolicy.from_state_dict({**state, "extra": 1})
    with pytest.raises(ValueError, match="state is a DMPPolicy's, not a MixturePolicy's: use "
                                         "DMPPolicy.from_state_dict"):
        MixturePolicy.from_state_dict(state)
    with pytest.raises(ValueError, match="state is a MixturePolicy's"):
        DMPPolicy.from_state_dict(MixturePolicy(torch.zeros(1), [prior]).state_dict())
    with pytest.raises(ValueError, match=r"state is not a DMP.state_dict\(\): it lacks \['tau'\]"):
        DMP.from_state_dict({k: v for k, v in state["dmp"].items() if k != "tau"})
    with pytest.raises(ValueError, match=r"dmp must have the stored hyper-parameters "
                                         r"\(stored vs given: alpha_z: .*; tau: 1\.0 vs 2\.0\)"):
        DMPPolicy.from_state_dict(state, dmp=DMP(2, 8, tau=2.0))
    with pytest.raises(TypeError, match="dmp must be a vptorch.DMP, got str"):
        DMPPolicy.from_state_dict(state, dmp="DMP(2, 8)")
    with pytest.raises(ValueError, match="scale_tril must have a strictly positive diagonal"):
        DMPPolicy.from_state_dict({**state, "scale_tril": -state["scale_tril"]})
    with pytest.raises(ValueError, match=r"scale_tril must have shape \(..., 17, 17\)"):
        DMPPolicy.from_state_dict({**state, "mean_matrix": state["mean_matrix"][:-1]})
    with pytest.raises(ValueError, match="mean_matrix must have P = 16 rows for DMP"):
        DMPPolicy.from_state_dict({**state, "dmp": {**state["dmp"], "num_basis": 7,
                                                    "centers": state["dmp"]["centers"][:7],
                                                    "widths": state["dmp"]["widths"][:7]}})
    mixture = MixturePolicy(torch.zeros(1), [prior]).state_dict()
    with pytest.raises(ValueError, match=r"state\['components'\] is empty"):
        MixturePolicy.from_state_dict({**mixture, "components": []})
