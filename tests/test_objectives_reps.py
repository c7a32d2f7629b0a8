"""REPSLoss and ContextualREPSLoss in the style of torchrl's own loss tests."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from vptorch import LinearGaussianModule
from vptorch.objectives import ContextualREPSLoss, REPSLoss, creps_weights, weighted_fit


def batch(policy, n=300, seed=0, context=None):
    generator = torch.Generator().manual_seed(seed)
    pi = policy(context)
    theta = pi.sample(() if context is not None else (n,), generator=generator)
    target = torch.linspace(-1, 1, policy.num_params, dtype=theta.dtype)
    reward = -(theta - target).pow(2).sum(-1)
    data = {"action": theta, "reward": reward}
    if context is not None:
        data["context"] = context
    return TensorDict(data, [theta.shape[0]])


def contexts(n, F, seed=0):
    rng = np.random.default_rng(seed)
    return torch.tensor(np.c_[rng.uniform(-1, 1, size=(n, F - 1)), np.ones(n)])


def make(kind):
    if kind == "reps":
        policy = LinearGaussianModule(4)
        return policy, REPSLoss(policy, epsilon=0.5), batch(policy)
    policy = LinearGaussianModule(4, 3)
    return policy, ContextualREPSLoss(policy, epsilon=0.5), batch(policy, context=contexts(300, 3))


@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_outputs_and_metrics(kind):
    _, loss, td = make(kind)
    out = loss(td)
    assert set(out.keys()) >= {"loss_policy", "eta", "kl", "ess", "policy_kl"}
    # A TensorDict iterates over its batch dimension, so .keys() is needed here.
    assert [k for k in out.keys() if k.startswith("loss_")] == ["loss_policy"]  # noqa: SIM118
    assert abs(out["kl"].item() - 0.5) < 1e-6
    assert out["policy_kl"].item() == pytest.approx(0.0, abs=1e-12)
    for key in out.keys():  # noqa: SIM118
        if key != "loss_policy":
            assert not out[key].requires_grad


@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_the_loss_is_the_weighted_nll_and_policy_kl_runs_from_the_new_policy(kind):
    """loss_policy = −Σ_i d_i log π(θ_i | Φ_i) (SciPy's density), and after a step away
    from the sampler, policy_kl = mean KL(π_new ‖ π_sampler) (closed form in NumPy)."""
    from scipy.stats import multivariate_normal

    policy, loss, td = make(kind)
    out = loss(td)
    weights = loss._batch[1].numpy()  # the batch's REPS weights, as the loss computed them
    theta = td["action"].numpy()
    phi = td.get("context", None)
    A = policy.mean_matrix.detach().numpy().copy()  # the parameter moves below
    L = policy.scale_tril.detach().numpy()
    S = L @ L.T
    means = np.tile(A[:, 0], (len(theta), 1)) if phi is None else phi.numpy() @ A.T
    log_p = np.array([multivariate_normal(m, S).logpdf(t) for m, t in zip(means, theta,
                                                                            strict=True)])
    assert out["loss_policy"].item() == pytest.approx(-(weights * log_p).sum(), rel=1e-10)
    with torch.no_grad():  # a step away from the sampler
        policy.mean_matrix.add_(0.3)
        policy.log_diag.add_(0.2)
    moved = loss(td)["policy_kl"].item()
    A1 = policy.mean_matrix.detach().numpy()
    L1 = policy.scale_tril.detach().numpy()
    S1 = L1 @ L1.T
    P = S.shape[0]
    diffs = (np.tile((A1 - A)[:, 0], (len(theta), 1)) if phi is None
             else phi.numpy() @ (A1 - A).T)
    inv = np.linalg.inv(S)
    kl = 0.5 * (np.trace(inv @ S1) - P + np.linalg.slogdet(S)[1] - np.linalg.slogdet(S1)[1]
                + np.einsum("np,pq,nq->n", diffs, inv, diffs))
    assert moved == pytest.approx(kl.mean(), rel=1e-8)


@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_set_keys_renames_every_accepted_key(kind):
    _, loss, td = make(kind)
    expected = loss(td)["loss_policy"]
    renamed = TensorDict({f"my_{k}": v for k, v in td.items()}, td.batch_size)
    loss.set_keys(**{k: f"my_{k}" for k in loss._AcceptedKeys.__dataclass_fields__})
    torch.testing.assert_close(loss(renamed)["loss_policy"], expected)
    with pytest.raises(KeyError):
        loss(td)
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(observation="obs")


@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_gradients_reach_only_the_policy(kind):
    policy, loss, td = make(kind)
    td["action"].requires_grad_(True)
    td["reward"].requires_grad_(True)
    loss(td)["loss_policy"].backward()
    for name, param in policy.named_parameters():
        assert param.grad is not None and torch.isfinite(param.grad).all(), name
        assert param.grad.abs().sum() > 0, name
    assert td["action"].grad is None and td["reward"].grad is None


@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_optimising_the_loss_lands_on_weighted_fit(kind):
    policy, loss, td = make(kind)
    out = loss(td)
    context = td.get("context", None)
    if context is None:
        from vptorch.objectives import reps_weights
        weights, _ = reps_weights(td["reward"], 0.5)
    else:
        weights, _, _ = creps_weights(td["reward"], context, 0.5)
    A, S = weighted_fit(td["action"], weights, context)
    opt = torch.optim.LBFGS(policy.parameters(), max_iter=1000, tolerance_grad=1e-12,
                            tolerance_change=1e-15, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        value = loss(td)["loss_policy"]
        value.backward()
        return value

    for _ in range(5):
        opt.step(closure)
    torch.testing.assert_close(policy.mean_matrix.detach(), A, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(policy.scale_tril @ policy.scale_tril.mT, S, rtol=1e-5, atol=1e-6)
    after = loss(td)
    assert after["loss_policy"] < out["loss_policy"]
    assert after["policy_kl"] > 0  # the fit moved away from the sampling policy


def test_bad_inputs():
    policy = LinearGaussianModule(3)
    with pytest.raises(TypeError, match="LinearGaussianModule"):
        REPSLoss(torch.nn.Linear(2, 2), epsilon=0.5)
    with pytest.raises(ValueError, match="epsilon"):
        REPSLoss(policy, epsilon=-1.0)
    loss = REPSLoss(policy, epsilon=0.5)
    with pytest.raises(ValueError, match="shape"):
        loss(TensorDict({"action": torch.zeros(5, 3), "reward": torch.zeros(4)}, []))
    with pytest.raises(ValueError, match="finite"):
        loss(TensorDict({"action": torch.zeros(2, 3),
                         "reward": torch.tensor([0.0, float("nan")])}, [2]))
    # A NaN action gave a NaN loss_policy without a word (fit_ already refused it).
    for loss_module in (loss, ContextualREPSLoss(LinearGaussianModule(3, 2), epsilon=0.5)):
        with pytest.raises(ValueError, match="'action' must be finite, got NaN or Inf"):
            loss_module(TensorDict({"action": torch.tensor([[0.0, float("nan"), 0.0]] * 2),
                                    "reward": torch.tensor([0.0, 1.0]),
                                    "context": torch.tensor([[0.3, 1.0], [0.6, 1.0]])}, [2]))
    closs = ContextualREPSLoss(LinearGaussianModule(3, 2), epsilon=0.5)
    with pytest.raises(ValueError, match="context"):
        closs(TensorDict({"action": torch.zeros(4, 3), "reward": torch.zeros(4),
                          "context": torch.ones(4, 3)}, [4]))


def test_missing_keys_name_where_they_were_looked_for():
    loss = REPSLoss(LinearGaussianModule(3), epsilon=0.5)
    with pytest.raises(KeyError, match=r"needs the key 'reward' or \('next', 'reward'\) \(its "
                                       r"reward key\).*set_keys\(reward=\.\.\.\)"):
        loss(TensorDict({"action": torch.zeros(5, 3)}, [5]))
    with pytest.raises(KeyError, match=r"needs the key 'action' \(its action key\)"):
        loss(TensorDict({"reward": torch.zeros(5)}, [5]))


def test_a_fit_too_few_episodes_support_is_named_and_changes_nothing():
    policy = LinearGaussianModule(4)
    policy.set(mean_matrix=torch.ones(4, 1, dtype=torch.float64))
    before = [p.detach().clone() for p in policy.parameters()]
    loss = REPSLoss(policy, epsilon=0.5)
    few = batch(policy, n=3)  # 3 episodes, 4 parameters: a singular weighted scatter
    with pytest.raises(ValueError, match=r"not positive definite \(4 parameters, 3 episodes, "
                                         r"effective sample size .*min_variance=\.\.\."):
        loss.fit_(few)
    for old, new in zip(before, policy.parameters(), strict=True):
        assert torch.equal(old, new)  # the mean too: set() checks Σ before writing A
    loss.fit_(few, min_variance=1e-6)  # the hint works
    assert not torch.equal(before[0], policy.mean_matrix)


def test_module_parameterisation():
    module = LinearGaussianModule(3, 2, mean_matrix=torch.ones(3, 2),
                                  covariance_matrix=torch.diag(torch.tensor([1.0, 4.0, 9.0])))
    pi = module(torch.tensor([[0.5, 1.0]]))
    torch.testing.assert_close(pi.mean, torch.full((1, 3), 1.5))
    torch.testing.assert_close(pi.covariance_matrix[0], torch.diag(torch.tensor([1.0, 4.0, 9.0])))
    # Any parameter values give a valid factor: lower triangular, positive diagonal.
    with torch.no_grad():
        module.log_diag.copy_(torch.tensor([-3.0, 0.0, 2.0]))
        module.tril_offdiag.copy_(torch.randn(3, 3, generator=torch.Generator().manual_seed(0)))
    L = module.scale_tril
    assert torch.equal(L, L.tril()) and torch.all(L.diagonal() > 0)
    assert torch.linalg.cholesky_ex(module(torch.ones(2)).covariance_matrix).info == 0
    with pytest.raises(ValueError, match="covariance_matrix"):
        module.set(covariance_matrix=-torch.eye(3))
    with pytest.raises(ValueError, match="mean_matrix"):
        module.set(mean_matrix=torch.ones(3))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_losses_in_each_dtype_match_the_closed_form_m_step(kind, dtype):
    """A module in float32 or float64: the loss keeps its dtype, and one minimisation
    reaches weighted_fit's closed form (to the dtype's accuracy)."""
    F = 1 if kind == "reps" else 3
    policy = LinearGaussianModule(4, F, dtype=dtype)
    loss_type = REPSLoss if kind == "reps" else ContextualREPSLoss
    loss = loss_type(policy, epsilon=0.5)
    td = batch(policy, context=None if F == 1 else contexts(300, F).to(dtype))
    out = loss(td)
    assert out["loss_policy"].dtype == dtype
    if F == 1:
        weights, _ = __import__("vptorch").objectives.reps_weights(td["reward"], 0.5)
    else:
        weights, _, _ = creps_weights(td["reward"], td["context"], 0.5)
    A, S = weighted_fit(td["action"], weights, None if F == 1 else td["context"])
    policy.set(mean_matrix=A, covariance_matrix=S)
    out = loss(td)
    out["loss_policy"].backward()
    grad = max(p.grad.abs().max().item() for p in policy.parameters())
    assert grad < (1e-3 if dtype == torch.float32 else 1e-8)  # the fit is the minimiser


@pytest.mark.parametrize("kind", ["reps", "creps"])
def test_each_new_batch_of_the_same_shape_is_weighted_anew(kind):
    """A Collector's batches all have one shape: the second batch's metrics and fit are its
    own (creps_weights / weighted_fit on its episodes), not the first's, and its policy_kl
    runs from the policy that sampled it (the fitted one)."""
    from vptorch.objectives import reps_weights

    policy, loss, first = make(kind)
    loss.fit_(first)
    context = first.get("context", None)
    second = batch(policy, seed=1, context=context)
    assert second["action"].shape == first["action"].shape
    out = loss(second)
    theta, rewards = second["action"], second["reward"]
    if context is None:
        weights, eta = reps_weights(rewards, 0.5)
    else:
        weights, eta, _ = creps_weights(rewards, context, 0.5)
    torch.testing.assert_close(out["eta"], eta, rtol=1e-12, atol=0)
    assert out["policy_kl"].item() == pytest.approx(0.0, abs=1e-12)  # the sampler: unchanged
    loss.fit_(second)
    mean_matrix, covariance = weighted_fit(theta, weights, context)
    torch.testing.assert_close(policy.mean_matrix.detach(), mean_matrix, rtol=1e-10, atol=1e-12)
    L = policy.scale_tril.detach()
    torch.testing.assert_close(L @ L.mT, covariance, rtol=1e-8, atol=1e-12)
