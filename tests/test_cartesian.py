"""Cartesian via-points, each checked against an independent computation.

References: MuJoCo's own kinematics for where the tool is; Monte Carlo through the real
forward kinematics for the tip covariance; the posterior objective differentiated by
autograd (its gradient vanishes at the mode); SVD null spaces and eigenvalues in NumPy;
scipy's rotations for the SO(3) Jacobian; torch.autograd.gradcheck for gradients.
"""

import re
import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from conftest import arm_mujoco, mujoco_tip
from scipy.spatial.transform import Rotation

from vptorch import DMP, DMPPolicy, ViaPoint
from vptorch.corrections import deform_for, widen_for
from vptorch.envs.insertion import PEG_DOWN
from vptorch.kinematics import (
    ArmKinematics,
    CartesianViaPoint,
    cartesian_innovation,
    condition_cartesian,
)

REST = torch.tensor([-1.3, 0.35, 0.0, -1.3, 0.0, 0.6, 0.0])
HOLE = torch.tensor([0.55, 0.0, 0.33])  # 3 cm over the insertion task's lid, 1.2 m away


@pytest.fixture(scope="module")
def kin():
    return ArmKinematics()


@pytest.fixture(scope="module")
def prior():
    """The insertion task's prior: 7 joints x (goal + 6 weights)."""
    return DMPPolicy.from_prior(DMP(7, 6), goal_variance=0.5, weight_variance=100.0, y0=REST)


@pytest.fixture(scope="module")
def mj():
    return arm_mujoco()


def joints_at(policy, t):
    return policy.mean_trajectory(torch.tensor([t]))[0]


@pytest.mark.parametrize("orientation", [None, PEG_DOWN], ids=["position", "pose"])
def test_tight_via_point_is_reached_as_mujoco_measures_it(kin, prior, mj, orientation):
    via = CartesianViaPoint(0.5, HOLE, 1e-8, kin, orientation=orientation,
                            orientation_variance=None if orientation is None else 1e-8)
    posterior, fit = condition_cartesian(prior, [via])
    # Position first, then the pose: ~11 linearisations each, and the peg-down pose is
    # followed both ways round (it is π from the position-only mode): 15 + 2 x 25 at most.
    assert fit.converged and fit.iterations <= (15 if orientation is None else 65)
    q = joints_at(posterior, 0.5)
    p, R = mujoco_tip(mj, q.numpy())
    assert np.linalg.norm(p - HOLE.numpy()) < 1e-3  # within 1 mm, by MuJoCo
    assert float(fit.position_error[0]) < 1e-3
    assert bool(((q >= kin.lower) & (q <= kin.upper)).all())
    if orientation is not None:
        angle = Rotation.from_matrix(np.asarray(PEG_DOWN) @ R.T).magnitude()
        assert angle < 1e-3



@pytest.mark.parametrize("target", [[0.55, 0.0, 0.33], [0.4, 0.4, 0.5], [0.3, -0.5, 0.2],
                                    [0.6, 0.2, 0.6]])
def test_far_targets_are_reached_in_a_dozen_linearisations(kin, prior, mj, target):
    """1.0–1.2 m from the prior's path at σ = 0.1 mm: 11–14 linearisations here (the second-
    order correction the wrong way round needs 12–22)."""
    posterior, fit = condition_cartesian(prior, [CartesianViaPoint(0.5, target, 1e-8, kin)])
    assert fit.converged and fit.iterations <= 16
    p, _ = mujoco_tip(mj, joints_at(posterior, 0.5).numpy())
    assert np.linalg.norm(p - np.array(target)) < 1e-6

@pytest.mark.parametrize("tolerance, relative", [(1e-6, 1e-3), (1e-10, 1e-6)])
def test_posterior_mean_is_a_stationary_point_of_the_posterior(kin, prior, tolerance, relative):
    """∇f = 0 at the mode, f written out here: ½‖L⁻¹(θ − μ)‖² + ½‖p* − FK(q(θ))‖²/σ²."""
    sigma2 = 1e-4
    posterior, fit = condition_cartesian(prior, [CartesianViaPoint(0.5, HOLE, sigma2, kin)],
                                         tolerance=tolerance, max_iterations=40)
    assert fit.converged
    theta = posterior.loc.clone().requires_grad_(True)
    q = prior.dmp.positions(theta, torch.tensor([0.5]), REST)[0]
    p, _ = kin.forward(q)
    white = torch.linalg.solve_triangular(prior.scale_tril, (theta - prior.loc)[:, None],
                                          upper=False)
    prior_term = 0.5 * white.square().sum()
    via_term = 0.5 * (HOLE - p).square().sum() / sigma2
    (g_prior,) = torch.autograd.grad(prior_term, theta, retain_graph=True)
    (g_via,) = torch.autograd.grad(via_term, theta)
    # The two pulls balance: their sum is small against either (each ~4 here).
    assert (g_prior + g_via).norm() < relative * g_prior.norm()


def test_position_only_leaves_the_null_space_at_the_prior(kin, prior):
    """Σ_q(t) = s I for this prior: on null(J_p) the posterior equals the prior to 1e-9."""
    posterior, fit = condition_cartesian(prior, [CartesianViaPoint(0.5, HOLE, 1e-6, kin)])
    t = torch.tensor([0.5])
    _, prior_cov = prior.trajectory_moments(t)
    _, post_cov = posterior.trajectory_moments(t)
    prior_cov, post_cov = prior_cov[0].numpy(), post_cov[0].numpy()
    s = prior_cov[0, 0]
    np.testing.assert_allclose(prior_cov, s * np.eye(7), atol=1e-12)
    J = fit.jacobian[0, :3].numpy()
    null = np.linalg.svd(J)[2][3:].T  # (7, 4): orthonormal basis of J's null space
    np.testing.assert_allclose(null.T @ post_cov @ null, null.T @ prior_cov @ null,
                               rtol=0, atol=1e-9 * s)
    # And along J the variance collapses to about σ² (in tip space).
    tip_cov = J @ post_cov @ J.T
    assert np.linalg.eigvalsh(tip_cov).max() < 2e-6


def test_interlacing_four_directions_keep_the_prior_variance(kin):
    """A rank-3 update: λ_k(posterior) ≥ λ_{k+3}(prior), for a prior with correlations."""
    g = torch.Generator().manual_seed(3)
    dmp = DMP(7, 6)
    A = torch.randn(dmp.num_params, dmp.num_params, generator=g) * 0.3
    L = torch.linalg.cholesky(A @ A.T + 0.5 * torch.eye(dmp.num_params))
    policy = DMPPolicy(dmp, torch.zeros(dmp.num_params, 1), scale_tril=L, y0=REST)
    posterior, _ = condition_cartesian(policy, [CartesianViaPoint(0.5, HOLE, 1e-6, kin)])
    t = torch.tensor([0.5])
    prior_eig = np.sort(np.linalg.eigvalsh(policy.trajectory_moments(t)[1][0].numpy()))[::-1]
    post_eig = np.sort(np.linalg.eigvalsh(posterior.trajectory_moments(t)[1][0].numpy()))[::-1]
    assert np.all(post_eig[:4] >= prior_eig[3:] * (1 - 1e-9))
    assert np.all(post_eig <= prior_eig * (1 + 1e-9))  # conditioning never adds variance
    assert post_eig[-3:].max() < 1e-3 * prior_eig[-1]  # three directions pinned


def test_tip_moments_match_monte_carlo_through_the_real_kinematics(kin):
    """Where the linearisation holds (a prior ~0.05 rad wide), to 5 %."""
    dmp = DMP(7, 6)
    bent = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0])
    narrow = DMPPolicy.from_prior(dmp, goal_variance=1e-3, weight_variance=0.2, y0=bent,
                                  goal_mean=bent)
    t = torch.tensor([0.5])
    start, _ = kin.tip_moments(narrow, t)
    target = start[0] + torch.tensor([0.01, -0.01, 0.005])
    posterior, fit = condition_cartesian(narrow, [CartesianViaPoint(0.5, target, 1e-5, kin)])
    assert fit.converged
    for policy in (narrow, posterior):
        mean, cov = kin.tip_moments(policy, t)
        theta = policy.sample((20000,), generator=torch.Generator().manual_seed(4))
        tips, _ = kin.forward(dmp.positions(theta, t, policy.y0)[:, 0])
        mc_cov = np.cov(tips.numpy().T)
        rel = np.linalg.norm(cov[0].numpy() - mc_cov) / np.linalg.norm(mc_cov)
        assert rel < 0.05, rel
        # FK of the mean vs the mean of FK: they differ by the curvature's bias (second
        # order in the spread), well under a tenth of the spread here.
        np.testing.assert_allclose(mean[0].numpy(), tips.mean(0).numpy(),
                                   atol=0.1 * np.sqrt(np.trace(mc_cov)))


def test_gradients_flow_to_the_target(kin):
    dmp = DMP(7, 3)
    policy = DMPPolicy.from_prior(dmp, goal_variance=0.5, weight_variance=10.0, y0=REST)

    def posterior_mean(target):
        via = CartesianViaPoint(0.5, target, 1e-4, kin)
        return condition_cartesian(policy, [via], warn=False, tolerance=1e-10,
                                   max_iterations=40)[0].loc

    target = HOLE.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(posterior_mean, (target,), eps=1e-6, atol=1e-5, rtol=1e-3)


def test_joint_and_cartesian_via_points_condition_together(kin, prior):
    joint = ViaPoint(0.2, torch.zeros(7), 1e-3)
    cartesian = CartesianViaPoint(0.5, HOLE, 1e-6, kin)
    together = prior.condition([cartesian, joint])
    reference, _ = condition_cartesian(prior.condition([joint]), [cartesian])
    torch.testing.assert_close(together.mean_matrix, reference.mean_matrix, rtol=0, atol=0)
    torch.testing.assert_close(together.scale_tril, reference.scale_tril, rtol=0, atol=0)


def test_a_cartesian_via_point_at_the_start_is_warned_of_once_at_the_callers_line(kin, prior):
    """It was untested: through DMPPolicy.condition it named the Cartesian list's index, and
    called directly its stack level pointed inside the library."""
    tip = kin.forward(prior.y0)[0]  # where the start state puts the tool
    joint = ViaPoint(0.2, torch.zeros(7), 1e-3)
    at_start = CartesianViaPoint(0.0, tip, 1e-6, kin)
    marker = " at t = 0 cannot move the policy"

    def named(call):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # repeats too, which the default filter hides
            call()
        return [(Path(w.filename).name, str(w.message).split(marker)[0]) for w in caught
                if marker in str(w.message)]

    here = Path(__file__).name
    assert named(lambda: prior.condition([joint, at_start])) == [(here, "via_points [1]")]
    assert named(lambda: condition_cartesian(prior, [at_start])) == [(here, "via_points [0]")]


def test_several_via_points_are_reached_jointly(kin, prior, mj):
    """Two points 1.1-1.2 m from the prior's path: Gauss-Newton alone stalls, LM gets there."""
    targets = [HOLE + torch.tensor([0.0, 0.0, 0.15]), HOLE]
    vias = [CartesianViaPoint(t, p, 1e-8, kin) for t, p in zip((0.4, 0.7), targets,
                                                                  strict=True)]
    posterior, fit = condition_cartesian(prior, vias)
    assert fit.converged
    for via in vias:
        p, _ = mujoco_tip(mj, joints_at(posterior, via.time).numpy())
        assert np.linalg.norm(p - via.position.numpy()) < 1e-3


def test_unreachable_point_warns_with_the_residual_and_stays_finite(kin, prior):
    far = CartesianViaPoint(0.5, [3.0, 0.0, 0.5], 1e-6, kin)  # the arm reaches ~1.4 m
    with pytest.warns(RuntimeWarning, match=r"out of the arm's reach|not converged") as caught:
        posterior, fit = condition_cartesian(prior, [far])
    assert bool(torch.isfinite(posterior.mean_matrix).all())
    assert bool(torch.isfinite(posterior.scale_tril).all())
    assert float(fit.position_error[0]) > 1.0
    # The warning says how near the IK from the posterior's pose gets: no farther than that
    # pose's own tool (the IK keeps its nearest iterate), which the mean tool's miss is.
    said = [str(w.message) for w in caught if "out of the arm's reach" in str(w.message)]
    nearest = float(re.search(r"no nearer than ([0-9.e+-]+) m", said[0]).group(1))
    assert 1.0 < nearest <= float(f"{float(fit.position_error[0]):.3g}")  # as rounded


def test_weights_300_orders_apart_leave_the_fallback_finite(kin, prior, mj):
    """A point out of reach, and one position given twice with σ² = 1e-300 and 1e300 m²:
    the inverse σ span 1e-150 to 1e150, and a Levenberg–Marquardt step left float range
    ("q must be finite" from inside scipy, a 400 in the arm's studio). The fallback now
    keeps the best point Gauss–Newton found."""
    vias = [CartesianViaPoint(0.5, [100.0, 0.0, 0.3], 1e-6, kin),
            CartesianViaPoint(0.5, HOLE, 1e-300, kin), CartesianViaPoint(0.5, HOLE, 1e300, kin)]
    with pytest.warns(RuntimeWarning) as caught:
        posterior, fit = condition_cartesian(prior, vias)
    said = " ".join(str(w.message) for w in caught)
    assert "not converged" in said and "via-point 0 at [100.0, 0.0, 0.3] is out of" in said
    assert bool(torch.isfinite(posterior.mean_matrix).all())
    assert bool(torch.isfinite(posterior.scale_tril).all())
    tip, _ = mujoco_tip(mj, joints_at(posterior, 0.5).numpy())
    assert np.linalg.norm(tip - HOLE.numpy()) < 1e-6  # the near-exact point, met


@pytest.fixture(scope="module")
def out_of_reach(kin, prior, mj):
    """A point 3 m away (the arm reaches ~1.4 m), and the mode of f for it written out with
    MuJoCo's kinematics, found by SciPy's trust-region reflective least squares (not the
    library's MINPACK Levenberg–Marquardt) from the prior's mean."""
    from scipy.optimize import least_squares

    via = CartesianViaPoint(0.5, [3.0, 0.0, 0.5], 1e-6, kin)
    L, mu = prior.scale_tril.numpy(), prior.loc.numpy()
    f = mujoco_objective(mj, prior, via, 1e-6)

    def whitened_residuals(u):
        return np.concatenate([u, mujoco_residual(mj, prior, via, mu + L @ u) / 1e-3])

    u = least_squares(whitened_residuals, np.zeros(mu.size), method="trf").x
    return via, f, f(mu + L @ u)


@pytest.mark.parametrize("max_iterations", [1, 2])
def test_an_unconverged_fit_still_ends_at_the_best_compromise(prior, mj, out_of_reach,
                                                              max_iterations):
    """Out of reach, with the iterations cut short: the mean is the mode of f to 1e-3, and
    no worse than the Gauss–Newton point of its last linearisation, which no line search
    tried. (Runs used to be compared at those points while the mean was centred at the last
    accepted one: out of reach, that kept a run at 2.6 times the mode's f.)"""
    via, f, mode = out_of_reach
    with pytest.warns(RuntimeWarning) as caught:
        posterior, fit = condition_cartesian(prior, [via], max_iterations=max_iterations)
    assert not fit.converged and any("not converged" in str(w.message) for w in caught)
    best = f(posterior.loc.numpy())
    assert best <= mode * (1 + 1e-3)
    # The Gauss–Newton point of the fit's last linearisation (at q_k, with J_k: the prior
    # conditioned on H θ = H θ_k + r(θ_k), H = J_k M, in NumPy) is no better.
    L, mu = prior.scale_tril.numpy(), prior.loc.numpy()
    cov = L @ L.T
    M, c = prior.dmp.linear_map(torch.tensor([via.time]), prior.y0)  # q(t*) = M θ + c
    q, J = fit.configuration[0].numpy(), fit.jacobian[0, :3].numpy()
    H = J @ M[0].numpy()
    p, _ = mujoco_tip(mj, q)
    target = J @ (q - c[0].numpy()) + (via.position.numpy() - p)
    gain = cov @ H.T @ np.linalg.inv(H @ cov @ H.T + 1e-6 * np.eye(3))
    newton = f(mu + gain @ (target - H @ mu))
    assert best <= newton * (1 + 1e-9)


def test_reachable_point_does_not_warn(kin, prior):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        prior.condition(CartesianViaPoint(0.5, HOLE, 1e-6, kin))


def test_quaternion_and_matrix_orientations_agree(kin):
    quaternion = Rotation.from_matrix(np.asarray(PEG_DOWN)).as_quat()  # (x, y, z, w)
    wxyz = np.roll(quaternion, 1)
    a = CartesianViaPoint(0.5, HOLE, 1e-4, kin, orientation=wxyz)
    b = CartesianViaPoint(0.5, HOLE, 1e-4, kin, orientation=PEG_DOWN)
    torch.testing.assert_close(a.orientation, b.orientation, atol=1e-12, rtol=0)


@pytest.mark.parametrize("kwargs, match", [
    ({"position": [1.0, 2.0]}, "position must have shape"),
    ({"position": [1.0, float("nan"), 0.0]}, "position"),
    ({"variance": 0.0}, "variance must be > 0"),
    ({"variance": [1.0, 1.0]}, "variance must be a scalar"),
    ({"orientation": np.eye(3) * 2}, "rotation matrix"),
    ({"orientation": [1.0, 1.0, 0.0, 0.0]}, "norm 1"),
    ({"orientation": [1.0, 0.0]}, "orientation must be"),
    ({"orientation_variance": 1e-3}, "needs an orientation"),
    ({"time": -0.1}, "time"),
    ({"link": "no_such_link"}, "link 'no_such_link'"),
])
def test_bad_arguments_are_named(kin, kwargs, match):
    args = {"time": 0.5, "position": HOLE, "variance": 1e-4}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        CartesianViaPoint(args.pop("time"), args.pop("position"), args.pop("variance"), kin,
                          **args)


def test_bad_uses_are_refused(kin, prior):
    via = CartesianViaPoint(0.5, HOLE, 1e-4, kin)
    with pytest.raises(TypeError, match="kinematics must be"):
        CartesianViaPoint(0.5, HOLE, 1e-4, "arm")
    with pytest.raises(ValueError, match="outside the movement"):
        prior.condition(CartesianViaPoint(2.0, HOLE, 1e-4, kin))
    with pytest.raises(ValueError, match="one correction prior"):
        prior.condition([via], widen=1.0, deform=prior)
    with pytest.raises(ValueError, match="deform_exploration"):
        prior.condition([via], deform_exploration="posterior")
    with pytest.raises(ValueError, match="joints"):
        small = DMPPolicy.from_prior(DMP(2, 4), goal_variance=1.0, weight_variance=1.0,
                                     y0=torch.zeros(2))
        small.condition(via)
    with pytest.raises(ValueError, match="unbatched"):
        prior.expand((2,)).condition(via)
    with pytest.raises(ValueError, match="max_iterations"):
        condition_cartesian(prior, [via], max_iterations=0)
    P = prior.dmp.num_params
    contextual = DMPPolicy(prior.dmp, torch.zeros(P, 2, dtype=torch.float64),
                           prior.covariance_matrix, y0=REST, context=torch.tensor([0.5, 2.0]))
    for call in (lambda: condition_cartesian(contextual, [via]),
                 lambda: cartesian_innovation(contextual, [via])):
        with pytest.raises(ValueError, match="last feature to be the constant 1"):
            call()


def test_another_link_as_the_tool(kin, prior, mj):
    via = CartesianViaPoint(0.5, HOLE + torch.tensor([0.0, 0.0, 0.2]), 1e-8, kin, link="link7")
    posterior = prior.condition(via)
    model, data = mj
    data.qpos[:] = joints_at(posterior, 0.5).numpy()
    mujoco.mj_kinematics(model, data)
    np.testing.assert_allclose(data.body("link7").xpos, via.position.numpy(), atol=1e-3)


def mujoco_residual(mj, policy, via, theta):
    """r = y* − f(θ) by MuJoCo's kinematics and SciPy's rotations: position, then log(R* Rᵀ)."""
    q = policy.dmp.positions(torch.as_tensor(theta), torch.tensor([via.time]), policy.y0)[0]
    p, R = mujoco_tip(mj, q)
    parts = [via.position.numpy() - p]
    if via.orientation is not None:
        parts.append(Rotation.from_matrix(via.orientation.numpy() @ R.T).as_rotvec())
    return np.concatenate(parts)


def mujoco_objective(mj, policy, via, noise):
    """f(θ) = ½ ‖L⁻¹(θ − μ)‖² + ½ Σ_i r_i² / σ_i², r by :func:`mujoco_residual` and ``noise``
    σ² per row (a scalar, or one per row): the posterior's negative log density, up to a
    constant."""
    L, mu = policy.scale_tril.numpy(), policy.loc.numpy()

    def f(theta):
        white = np.linalg.solve(L, theta - mu)
        r = mujoco_residual(mj, policy, via, theta)
        return 0.5 * (white @ white + (r**2 / noise).sum())

    return f


@pytest.mark.parametrize("orientation", [None, PEG_DOWN], ids=["position", "pose"])
def test_innovation_is_the_linearisation_at_the_mean(kin, prior, mj, orientation):
    """H, r against MuJoCo's forward kinematics differentiated by central differences."""
    policy = prior.condition(ViaPoint(0.3, REST + 0.2, 1e-2))  # a mean away from the prior's
    via = CartesianViaPoint(0.6, HOLE, 1e-4, kin, orientation=orientation)
    H, r, S = cartesian_innovation(policy, [via])
    mu = policy.loc.numpy()
    np.testing.assert_allclose(r.numpy(), mujoco_residual(mj, policy, via, mu), atol=1e-7)  # MJCF vs URDF: nm
    step = 1e-6
    fd = np.stack([(mujoco_residual(mj, policy, via, mu - step * e)
                    - mujoco_residual(mj, policy, via, mu + step * e)) / (2 * step)
                   for e in np.eye(mu.size)], -1)  # −∂r/∂θ
    np.testing.assert_allclose(H.numpy(), fd, atol=1e-6 * np.abs(fd).max())
    np.testing.assert_array_equal(S.numpy(), via.noise.numpy())


def test_a_pose_mode_is_stationary_with_each_rows_own_variance(kin, prior, mj):
    """∇f = 0 at the mode of a pose via-point whose position is loose (σ² = 1e-4 m²) and
    orientation tight (σ_ω² = 1e-6 rad²), f written out with MuJoCo's kinematics and
    SciPy's rotation log, its gradient by central differences; and the fit's errors are
    MuJoCo's distance and SciPy's angle at the posterior mean."""
    variance, orientation_variance = 1e-4, 1e-6
    via = CartesianViaPoint(0.5, HOLE, variance, kin, orientation=PEG_DOWN,
                            orientation_variance=orientation_variance)
    posterior, fit = condition_cartesian(prior, [via], tolerance=1e-10, max_iterations=60)
    assert fit.converged
    noise = np.array([variance] * 3 + [orientation_variance] * 3)
    L, mu = prior.scale_tril.numpy(), prior.loc.numpy()
    f = mujoco_objective(mj, prior, via, noise)

    mode, step = posterior.loc.numpy(), 1e-6
    grad = np.array([(f(mode + step * e) - f(mode - step * e)) / (2 * step)
                     for e in np.eye(mode.size)])
    pull = np.linalg.solve(L.T, np.linalg.solve(L, mode - mu))  # the prior's gradient
    assert np.linalg.norm(grad) < 1e-3 * np.linalg.norm(pull)
    r = mujoco_residual(mj, prior, via, mode)
    np.testing.assert_allclose(float(fit.position_error[0]), np.linalg.norm(r[:3]),
                               rtol=0, atol=2e-8)  # MJCF vs URDF: nm
    np.testing.assert_allclose(float(fit.orientation_error[0]), np.linalg.norm(r[3:]),
                               rtol=0, atol=2e-8)
    assert np.linalg.norm(r[:3]) > 1e-4  # the loose position is not pinned: z counts too


def linear_distance(H, r, S, cov):
    """rᵀ (H Σ Hᵀ + S)⁻¹ r, in NumPy."""
    H, r, S, cov = (x.numpy() for x in (H, r, S, cov))
    return float(r @ np.linalg.solve(H @ cov @ H.T + np.diag(S), r))


def test_widening_puts_a_cartesian_correction_at_the_radius(kin, prior):
    """A converged (narrow) policy, a correction 10 cm off its path: widened by the
    linearisation at the mean to ρ² R exactly, and the widened posterior gets closer."""
    narrow = prior.with_parameters(prior.mean_matrix, prior.scale_tril * 1e-3)
    mean_tip, _ = kin.forward(joints_at(narrow, 0.5))
    via = CartesianViaPoint(0.5, mean_tip + torch.tensor([0.0, 0.1, 0.0]), 1e-4, kin)
    H, r, S = cartesian_innovation(narrow, [via])
    assert linear_distance(H, r, S, narrow.covariance_matrix) > 3 * 4
    widened = widen_for(narrow, [via], 2.0)
    assert linear_distance(H, r, S, widened.covariance_matrix) == pytest.approx(4 * 3, rel=1e-6)
    np.testing.assert_array_equal(widened.mean.numpy(), narrow.mean.numpy())

    def miss(policy):
        tip, _ = kin.forward(joints_at(policy, 0.5))
        return float((tip - via.position).norm())

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the plain one warns: out of reach
        plain = narrow.condition(via)
    assert miss(narrow.condition(via, widen=2.0)) < 0.2 * miss(plain)


@pytest.mark.parametrize("exploration", ["kept", "posterior"])
def test_deformation_of_a_cartesian_correction(kin, prior, exploration):
    """δ̂ = Σ_δ Hᵀ (H (Σ + Σ_δ) Hᵀ + S)⁻¹ r of the linearisation, in NumPy."""
    taught = prior.condition(CartesianViaPoint(0.5, HOLE, 1e-4, kin))  # over the box
    narrow = taught.with_parameters(taught.mean_matrix, taught.scale_tril * 1e-2)
    via = CartesianViaPoint(0.5, HOLE + torch.tensor([0.05, 0.0, 0.03]), 1e-4, kin)
    H, r, S = (x.numpy() for x in cartesian_innovation(narrow, [via]))
    cov, cov_d = narrow.covariance_matrix.numpy(), prior.covariance_matrix.numpy()
    deformed = deform_for(narrow, [via], prior, exploration=exploration)
    if exploration == "kept":
        shift = cov_d @ H.T @ np.linalg.solve(H @ (cov + cov_d) @ H.T + np.diag(S), r)
        np.testing.assert_allclose(deformed.mean.numpy(), narrow.mean.numpy() + shift,
                                   rtol=1e-9, atol=1e-9 * np.abs(shift).max())
        np.testing.assert_allclose(deformed.covariance_matrix.numpy(), cov, rtol=1e-12)
    else:
        np.testing.assert_array_equal(deformed.mean.numpy(), narrow.mean.numpy())
        np.testing.assert_allclose(deformed.covariance_matrix.numpy(), cov + cov_d,
                                   rtol=1e-9, atol=1e-12)
    posterior = narrow.condition(via, deform=prior, deform_exploration=exploration)
    tip, _ = kin.forward(joints_at(posterior, 0.5))
    assert float((tip - via.position).norm()) < 0.01  # 1 cm of a 6 cm correction


def test_a_pose_half_a_turn_away_is_reached_the_better_way_round(kin, prior, mj):
    """From the position-only mode the peg-down pose is ~π away: both ways round are
    followed and the mode of the lower posterior f kept, f evaluated here by MuJoCo and
    SciPy: f(θ) = −log p(θ) + ½ Σ r(θ)² / σ² (+ const)."""
    via = CartesianViaPoint(0.5, HOLE, 1e-3, kin, orientation=PEG_DOWN,
                            orientation_variance=1e-2)
    position_only, _ = condition_cartesian(prior, [CartesianViaPoint(0.5, HOLE, 1e-3, kin)])
    q = joints_at(position_only, 0.5).numpy()
    _, R = mujoco_tip(mj, q)
    assert Rotation.from_matrix(np.asarray(PEG_DOWN) @ R.T).magnitude() > np.pi - 0.25

    def f(policy):
        theta = policy.loc
        r = mujoco_residual(mj, prior, via, theta.numpy())
        return float(-prior.log_prob(theta)) + 0.5 * float((r**2 / via.noise.numpy()).sum())

    chosen, fit = condition_cartesian(prior, [via])
    assert fit.converged
    # The other way round ends in the mirror-image arm (the hole lies on the arm's plane of
    # symmetry): start there, through a joint via-point at the mirrored configuration.
    mirror = joints_at(chosen, 0.5) * torch.tensor([-1.0, 1, -1, 1, -1, 1, -1])
    starts = [chosen.loc, prior.condition(ViaPoint(0.5, mirror, 1e-6)).loc]
    branches = [condition_cartesian(prior, [via], start=start)[0] for start in starts]
    ends = [joints_at(b, 0.5) for b in branches]
    assert float((ends[0] - ends[1]).abs().max()) > 0.5  # two different arm configurations
    assert f(chosen) == pytest.approx(min(map(f, branches)), abs=1e-6)
    assert f(branches[1]) > f(chosen) + 0.01  # ... and the kept one is the better


def test_the_same_pose_twice_at_one_time_is_the_pose_at_half_the_variance(kin, prior):
    """Dependent rows (two via-points at one time) through both ways round: as one via-point
    of half the variance, which the joint Gaussian of two equal observations is."""
    twice = CartesianViaPoint(0.5, HOLE, 1e-3, kin, orientation=PEG_DOWN,
                              orientation_variance=1e-2)
    once = CartesianViaPoint(0.5, HOLE, 5e-4, kin, orientation=PEG_DOWN,
                             orientation_variance=5e-3)
    posterior, fit = condition_cartesian(prior, [twice, twice])
    single, single_fit = condition_cartesian(prior, [once])
    assert fit.converged and single_fit.converged
    torch.testing.assert_close(joints_at(posterior, 0.5), joints_at(single, 0.5), rtol=0,
                               atol=1e-5)
