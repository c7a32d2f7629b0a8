"""The closed form against a tight-tolerance ODE solve, gradients, validation."""

import math

import numpy as np
import pytest
import torch
from conftest import ode_solve

from vptorch import DMP

HYPER = [
    dict(num_dofs=2, num_basis=6),
    dict(num_dofs=2, num_basis=60),  # the letter task's DMP
    dict(num_dofs=3, num_basis=10, alpha=40.0, beta=7.0, tau=1.7, duration=0.8),
    dict(num_dofs=1, num_basis=1, alpha=10.0, alpha_z=2.0, tau=0.5, duration=3.0),
]


@pytest.mark.parametrize("hyper", HYPER)
@pytest.mark.parametrize("scale", [1.0, 1e3])
def test_closed_form_matches_ode(hyper, scale, rng):
    dmp = DMP(**hyper)
    theta = rng.normal(size=dmp.num_params) * scale
    y0 = rng.normal(size=dmp.num_dofs)
    yd0 = rng.normal(size=dmp.num_dofs) * 3
    # Irregular times, including the start, the end and well past the phase's decay.
    end = dmp.duration
    times = np.array([0.0, 0.0137, 0.21 * end, 0.5 * end, 0.833 * end, end, 1.5 * end, 2.5 * end])
    y_ref, v_ref, a_ref = ode_solve(dmp, theta, times, y0, yd0)
    th = torch.tensor(theta)
    t = torch.tensor(times)
    for derivative, ref in enumerate((y_ref, v_ref, a_ref)):
        got = dmp.trajectory(th, t, torch.tensor(y0), torch.tensor(yd0), derivative).numpy()
        err = np.abs(got - ref).max() / np.abs(ref).max()
        # Measured at most 1.8e-14 (the letters' 60 basis functions, θ of scale 1e3); panels
        # 16 times longer than the DMP's rule leave 2.5e-10 there, which 1e-9 let through.
        assert err <= 1e-12, (derivative, err)


def test_linear_map_is_block_diagonal_and_affine(rng):
    dmp = DMP(3, 5)
    times = torch.linspace(0, 1, 7)
    y0 = torch.tensor(rng.normal(size=3))
    M, c = dmp.linear_map(times, y0)
    assert M.shape == (7, 3, dmp.num_params) and c.shape == (7, 3)
    block = dmp.basis_map(times)
    for d in range(3):
        cols = slice(d * 6, (d + 1) * 6)
        torch.testing.assert_close(M[:, d, cols], block)
        others = torch.ones(dmp.num_params, dtype=torch.bool)
        others[cols] = False
        assert torch.all(M[:, d, others] == 0)
    theta = torch.tensor(rng.normal(size=(4, dmp.num_params)))
    torch.testing.assert_close(dmp.positions(theta, times, y0),
                               torch.einsum("tdp,np->ntd", M, theta) + c)


def test_goal_is_reached_and_start_state_respected():
    dmp = DMP(2, 8)
    theta = torch.zeros(dmp.num_params)
    theta[0], theta[9] = 1.5, -2.0  # goals; no forcing
    y0 = torch.tensor([0.3, 0.1])
    y = dmp.positions(theta, torch.tensor([0.0, 10.0]), y0)
    torch.testing.assert_close(y[0], y0)
    torch.testing.assert_close(y[1], torch.tensor([1.5, -2.0]), atol=1e-9, rtol=0)


def test_batched_shapes_and_cache():
    dmp = DMP(2, 4)
    times = torch.linspace(0, 1, 11)
    theta = torch.randn(5, 3, dmp.num_params)
    y0 = torch.zeros(3, 2)
    assert dmp.positions(theta, times, y0).shape == (5, 3, 11, 2)
    dmp.positions(theta, times, y0)
    assert len(dmp._cache) == 1  # the same grid is computed once
    assert dmp.positions(theta.float(), times.float(), y0.float()).dtype == torch.float32


def test_gradcheck_theta_and_start_state():
    dmp = DMP(2, 4)
    times = torch.tensor([0.1, 0.4, 0.9])
    theta = torch.randn(dmp.num_params, requires_grad=True)
    y0 = torch.randn(2, requires_grad=True)
    yd0 = torch.randn(2, requires_grad=True)
    for derivative in (0, 1, 2):
        assert torch.autograd.gradcheck(
            lambda th, a, b, k=derivative: dmp.trajectory(th, times, a, b, k),
            (theta, y0, yd0),
        )


def test_the_phase_basis_grid_and_derivative_refuse_what_the_model_does_not_define():
    """phase(-1) was 100 (the phase past its start), basis(NaN) NaN, time_grid(3, int64)
    the times [0, 0, 1] and time_grid(2.5) two steps; derivative=True was velocity."""
    dmp = DMP(2, 5)
    for method in (dmp.phase, dmp.basis):
        with pytest.raises(ValueError, match="times must be >= 0"):
            method(torch.tensor([0.5, -1.0]))
        with pytest.raises(ValueError, match="times must be finite"):
            method(torch.tensor([[float("nan")]]))
    # Where they are defined, of any shape: Eq. (9), and the basis's goal column αβ.
    times = torch.tensor([[0.0, 0.3], [1.0, 2.0]], dtype=torch.float64)
    assert torch.equal(dmp.phase(times), torch.exp(-dmp.tau * dmp.alpha_z * times))
    assert dmp.basis(times).shape == (2, 2, 6)
    assert torch.all(dmp.basis(times)[..., 0] == dmp.alpha * dmp.beta)
    for steps in (0, 2.5, True, "3"):
        with pytest.raises(ValueError, match="num_steps must be an integer >= 1"):
            dmp.time_grid(steps)
    for dtype in (torch.int64, torch.bool, "float64"):
        with pytest.raises(TypeError, match="dtype must be a floating torch dtype"):
            dmp.time_grid(3, dtype=dtype)
    assert dmp.time_grid(3.0, dtype=torch.float32).tolist() == [0.0, 0.5, 1.0]
    with pytest.raises(ValueError, match="derivative must be 0, 1 or 2, got True"):
        dmp.trajectory(torch.zeros(dmp.num_params), times[0], torch.zeros(2), derivative=True)


def test_defaults():
    dmp = DMP(1, 10, duration=2.0)
    assert dmp.beta == dmp.alpha / 4
    assert math.isclose(float(dmp.phase(torch.tensor(2.0))), 0.01, rel_tol=1e-12)
    assert dmp.centers[0] == 1.0 and torch.all(dmp.centers[1:] < dmp.centers[:-1])
    assert torch.all(dmp.widths > 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(num_dofs=0, num_basis=3), "num_dofs"),
        (dict(num_dofs=2, num_basis=0), "num_basis"),
        (dict(num_dofs=2, num_basis=3, alpha=-1.0), "alpha"),
        (dict(num_dofs=2, num_basis=3, tau=float("nan")), "tau"),
        (dict(num_dofs=2, num_basis=3, duration=0.0), "duration"),
        (dict(num_dofs=2, num_basis=3, widths=[1.0, -1.0, 1.0]), "widths"),
        (dict(num_dofs=2, num_basis=3, centers=[1.0, 0.5]), "centers"),
    ],
)
def test_bad_hyper_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DMP(**kwargs)


def test_bad_inputs():
    dmp = DMP(2, 3)
    good = torch.zeros(dmp.num_params)
    times = torch.linspace(0, 1, 3)
    with pytest.raises(ValueError, match="theta"):
        dmp.positions(torch.zeros(5), times, torch.zeros(2))
    with pytest.raises(ValueError, match="theta"):
        dmp.positions(good * float("nan"), times, torch.zeros(2))
    with pytest.raises(ValueError, match="times"):
        dmp.positions(good, torch.tensor([-0.1, 0.5]), torch.zeros(2))
    with pytest.raises(ValueError, match="times"):
        dmp.positions(good, torch.tensor([[0.1]]), torch.zeros(2))
    with pytest.raises(ValueError, match="y0"):
        dmp.positions(good, times, torch.zeros(3))
    with pytest.raises(ValueError, match="derivative"):
        dmp.trajectory(good, times, torch.zeros(2), derivative=3)
    with pytest.raises(ValueError, match="times"):
        dmp.basis_map(torch.tensor([float("inf")]))


def test_recent_grid_is_recognised_only_while_unchanged():
    dmp = DMP(1, 3)
    times = torch.linspace(0, 1, 5)
    theta = torch.randn(dmp.num_params)
    first = dmp.positions(theta, times, torch.zeros(1))
    times.mul_(0.5)  # modified in place: the version counter changes, the grid must too
    second = dmp.positions(theta, times, torch.zeros(1))
    fresh = DMP(1, 3).positions(theta, times.clone(), torch.zeros(1))
    torch.testing.assert_close(second, fresh, rtol=0, atol=0)
    assert not torch.equal(first, second)
    with pytest.raises(ValueError, match="times"):
        dmp.positions(theta, torch.tensor([-1.0]), torch.zeros(1))


def test_recent_start_state_is_recognised_only_while_unchanged():
    dmp = DMP(2, 3)
    times = torch.linspace(0, 1, 5)
    theta = torch.randn(dmp.num_params)
    y0, yd0 = torch.zeros(2), torch.ones(2)
    dmp.positions(theta, times, y0)
    y0.add_(1.0)  # in place: must not reuse the remembered start state
    reference = DMP(2, 3)
    torch.testing.assert_close(dmp.positions(theta, times, y0),
                               reference.positions(theta, times, y0.clone()), rtol=0, atol=0)
    with_velocity = dmp.positions(theta, times, y0, yd0)
    torch.testing.assert_close(with_velocity,
                               reference.positions(theta, times, y0.clone(), yd0.clone()),
                               rtol=0, atol=0)
    at_rest = dmp.positions(theta, times, y0)  # yd0 dropped again: back to rest
    torch.testing.assert_close(at_rest, reference.positions(theta, times, y0.clone()),
                               rtol=0, atol=0)
    with pytest.raises(ValueError, match="y0"):
        dmp.positions(theta, times, torch.tensor([float("nan"), 0.0]))


def test_broadcast_start_state_follows_the_batch_the_start_and_the_dtype():
    # positions keeps the start state broadcast to the last batch: a new batch shape, a start
    # changed in place or another dtype must each be seen (a stale copy is off by O(1)).
    dmp, fresh = DMP(2, 3), DMP(2, 3)
    times = torch.linspace(0, 1, 7, dtype=torch.float64)
    y0 = torch.tensor([0.5, -1.0], dtype=torch.float64)
    generator = torch.Generator().manual_seed(0)
    for batch in [(4,), (3,), (2, 3), (4,)]:
        theta = torch.randn(*batch, dmp.num_params, dtype=torch.float64, generator=generator)
        got = dmp.positions(theta, times, y0)
        one_by_one = torch.stack([fresh.positions(t, times, y0.clone())
                                  for t in theta.reshape(-1, dmp.num_params)])
        torch.testing.assert_close(got, one_by_one.reshape(got.shape), rtol=1e-12, atol=1e-12)
    y0.add_(2.0)
    torch.testing.assert_close(dmp.positions(theta, times, y0),
                               fresh.positions(theta, times, y0.clone()), rtol=1e-12, atol=1e-12)
    single = dmp.positions(theta.float(), times, y0)
    assert single.dtype == torch.float32
    torch.testing.assert_close(single, fresh.positions(theta, times, y0).float())
    # A start that needs a gradient is not kept, and its gradient is the closed form's.
    start = y0.clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda s: dmp.positions(theta, times, s), (start,))
    # A batch of starts broadcasts with θ's batch, or is named (it was a raw torch error).
    starts = torch.randn(3, 2, dtype=torch.float64, generator=generator)
    theta = torch.randn(3, dmp.num_params, dtype=torch.float64, generator=generator)
    each = torch.stack([fresh.positions(t, times, s) for t, s in zip(theta, starts,
                                                                     strict=True)])
    torch.testing.assert_close(dmp.positions(theta, times, starts), each, rtol=1e-12,
                               atol=1e-12)
    with pytest.raises(ValueError, match=r"start state's batch shape \(2,\) does not "
                                         r"broadcast with theta's batch shape \(3,\)"):
        dmp.positions(theta, times, starts[:2])


def test_dmp_pickles_after_use():
    import pickle

    dmp = DMP(2, 3)
    times, theta, y0 = torch.linspace(0, 1, 5), torch.randn(8), torch.zeros(2)
    expected = dmp.positions(theta, times, y0)
    clone = pickle.loads(pickle.dumps(dmp))
    torch.testing.assert_close(clone.positions(theta, times, y0), expected, rtol=0, atol=0)


def test_finite_check_is_exact_when_the_sum_overflows():
    dmp = DMP(1, 3)
    huge = torch.full((dmp.num_params,), 1e308)  # finite, but the entries' sum is Inf
    assert dmp.check_theta(huge) is huge
    for bad in (float("inf"), float("-inf"), float("nan")):
        theta = huge.clone()
        theta[2] = bad
        with pytest.raises(ValueError, match="theta must be finite"):
            dmp.check_theta(theta)


def test_hyper_parameters_are_read_only_so_no_cache_goes_stale():
    """After ``dmp.tau = 2`` the old code returned the τ = 1 trajectories from its cache."""
    dmp = DMP(1, 5)
    times = torch.linspace(0, 1, 7)
    dmp.positions(torch.ones(dmp.num_params), times, torch.zeros(1))  # fills the cache
    for name in ("alpha", "beta", "tau", "alpha_z", "duration", "num_dofs", "num_basis",
                 "centers", "widths"):
        with pytest.raises(AttributeError, match=f"DMP.{name} is read-only"):
            setattr(dmp, name, 2.0)
    dmp.centers[0] = 5.0  # a copy: the DMP's own centres stay as they were
    assert dmp.centers[0] == 1.0
    # A new DMP with the other gain gives the other trajectory (checked against the ODE).
    fast = DMP(1, 5, tau=2.0)
    theta = torch.ones(fast.num_params)
    ode, _, _ = ode_solve(fast, theta.numpy(), times.numpy(), [0.0], [0.0])
    np.testing.assert_allclose(fast.positions(theta, times, torch.zeros(1)).numpy(), ode,
                               rtol=1e-8, atol=1e-10)


def test_nan_theta_is_refused_even_after_torchrl_turns_validation_off():
    """torchrl.modules sets torch.distributions' validate_args default to False on import;
    the DMP's own checks must not depend on it."""
    import torchrl.modules  # noqa: F401

    dmp = DMP(1, 3)
    with pytest.raises(ValueError, match="theta must be finite"):
        dmp.positions(torch.full((dmp.num_params,), float("nan")), torch.tensor([0.5]),
                      torch.zeros(1))


def core_devices():
    return ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", core_devices())
@pytest.mark.parametrize("dtype, rtol", [(torch.float32, 1e-5), (torch.float64, 1e-9)])
def test_maps_in_each_dtype_and_device_match_the_ode(dtype, rtol, device, rng):
    """Positions, velocities and the dense map follow θ's dtype and device and match the
    float64 ODE solve to the dtype's accuracy."""
    dmp = DMP(2, 8)
    theta64 = rng.normal(size=dmp.num_params) * 20
    times = np.linspace(0, 1, 9)
    y_ode, yd_ode, _ = ode_solve(dmp, theta64, times, [0.5, -0.2], [0.0, 0.0])
    theta = torch.tensor(theta64, dtype=dtype, device=device)
    t = torch.tensor(times, dtype=dtype, device=device)
    y0 = torch.tensor([0.5, -0.2], dtype=dtype, device=device)
    for got, ref in ((dmp.positions(theta, t, y0), y_ode), (dmp.velocities(theta, t, y0), yd_ode)):
        assert got.dtype == dtype and got.device.type == device
        np.testing.assert_allclose(got.double().cpu().numpy(), ref, rtol=rtol,
                                   atol=rtol * np.abs(ref).max())
    M, c = dmp.linear_map(t, y0)
    assert M.dtype == c.dtype == dtype and M.device.type == device
    np.testing.assert_allclose((M @ theta + c).double().cpu().numpy(), y_ode, rtol=rtol,
                               atol=rtol * np.abs(y_ode).max())


def test_the_time_grid_spans_the_whole_movement():
    """num_steps times from 0 to the duration, both ends included, evenly spaced."""
    dmp = DMP(1, 3, duration=2.5)
    grid = dmp.time_grid(6)
    np.testing.assert_array_equal(grid.numpy(), np.linspace(0.0, 2.5, 6))
    assert grid[0] == 0.0 and grid[-1] == 2.5


@pytest.mark.parametrize("change", [
    {}, {"alpha_z": 4.6051702 + 7e-7}, {"tau": 1.0 + 1e-12}, {"alpha": 25.0 + 1e-9},
    {"duration": 1.2}, {"centers": "nudged"}, {"widths": "nudged"}])
def test_dmps_differ_exactly_where_their_maps_do(change):
    """``differences`` names what makes two DMPs compute other maps; the repr, which mixtures
    compared, rounds α_z to 6 digits and shows no centres or widths, so a component with
    another DMP (maps 3e-10 apart at α_z + 7e-7) was mixed in without a word."""
    base = DMP(2, 5, alpha_z=4.6051702)
    options = {"alpha_z": 4.6051702} | change
    for name in ("centers", "widths"):
        if options.get(name) == "nudged":
            values = getattr(base, name)
            values[2] = values[2] * (1 + 1e-9)
            options[name] = values
    other = DMP(2, 5, **options)
    times = torch.linspace(0.0, 1.0, 31, dtype=torch.float64)
    y0 = torch.tensor([0.3, -0.2], dtype=torch.float64)
    same_maps = all(torch.equal(a, b) for k in (0, 1, 2) for a, b in zip(
        base.linear_map(times, y0, derivative=k), other.linear_map(times, y0, derivative=k),
        strict=True))
    found = base.differences(other)
    assert (found == []) == same_maps  # the second derivation: the maps themselves
    names = [f.split(":")[0] for f in found]
    # β defaults to α / 4, and the default centres and widths follow α_z and τ.
    assert set(change) <= set(names) <= set(options) | {"beta", "centers", "widths"}
    assert repr(base) == repr(other) or names  # what the repr could not tell


def test_dmp_differences_name_shapes_and_refuse_a_non_dmp():
    assert DMP(1, 4).differences(DMP(2, 5)) == [
        "num_dofs: 1 vs 2", "num_basis: 4 vs 5", "centers: 4 vs 5 entries",
        "widths: 4 vs 5 entries"]
    with pytest.raises(TypeError, match="other must be a DMP, got int"):
        DMP(1, 4).differences(3)
