"""Kinematics from the URDF: pytorch-kinematics against MuJoCo, finite differences, IK."""

import mujoco
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from vptorch.kinematics import ArmKinematics, model_path


@pytest.fixture(scope="module")
def kin():
    return ArmKinematics()


@pytest.fixture(scope="module")
def mj():
    model = mujoco.MjSpec.from_file(str(model_path("arm7.urdf"))).compile()
    return model, mujoco.MjData(model)


def random_q(kin, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return kin.lower + (kin.upper - kin.lower) * torch.rand(n, 7, generator=g, dtype=torch.float64)


def test_forward_kinematics_equals_mujoco(kin, mj):
    model, data = mj
    tip = model.body("peg_tip").id
    q = random_q(kin, 20)
    p, R = kin.forward(q)
    for i in range(len(q)):
        data.qpos[:] = q[i].numpy()
        mujoco.mj_kinematics(model, data)
        # Offsets are parsed in float32 by pytorch-kinematics: ~1e-8 m, so 1e-6 m here.
        np.testing.assert_allclose(p[i].numpy(), data.xpos[tip], atol=1e-6)
        np.testing.assert_allclose(R[i].numpy(), data.xmat[tip].reshape(3, 3), atol=1e-6)


def test_jacobian_against_finite_differences(kin):
    q = random_q(kin, 3, seed=1)
    J = kin.jacobian(q)
    h = 1e-6
    for j in range(7):
        dq = torch.zeros(7, dtype=torch.float64)
        dq[j] = h
        p_plus, R_plus = kin.forward(q + dq)
        p_minus, R_minus = kin.forward(q - dq)
        torch.testing.assert_close(J[:, :3, j], (p_plus - p_minus) / (2 * h), atol=1e-6, rtol=0)
        # Angular rows: ω with skew(ω) = Ṙ Rᵀ.
        _, R = kin.forward(q)
        W = ((R_plus - R_minus) / (2 * h)) @ R.mT
        omega = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], -1)
        torch.testing.assert_close(J[:, 3:, j], omega, atol=1e-6, rtol=0)


def test_ik_reaches_reachable_poses_and_reports_unreachable(kin):
    q_true = random_q(kin, 6, seed=2) * 0.6  # well inside the limits
    p, R = kin.forward(q_true)
    q, ok, error = kin.inverse(p, R, q0=q_true + 0.2)
    assert ok.all() and (error < 1e-5).all()
    p2, R2 = kin.forward(q)
    torch.testing.assert_close(p2, p, atol=1e-5, rtol=0)
    torch.testing.assert_close(R2, R, atol=1e-4, rtol=0)
    assert torch.all(q >= kin.lower) and torch.all(q <= kin.upper)
    q, ok, error = kin.inverse(torch.tensor([2.5, 0.0, 0.5]))  # beyond the arm's reach
    assert not ok.any() and error.item() > 1.0


def test_ik_out_of_reach_returns_its_nearest_iterate_never_worse_than_its_start(kin):
    """Beyond reach the damped steps wander along the joint limits: from a start 1.97 m
    from (3, 0, 0.5) the last iterate was 2.88 m away. The IK returns its nearest one."""
    target = torch.tensor([3.0, 0.0, 0.5], dtype=torch.float64)
    starts = random_q(kin, 8, seed=5)
    start_errors = (kin.forward(starts)[0] - target).norm(dim=-1)
    q, ok, error = kin.inverse(target.expand(8, 3), q0=starts, tolerance=1e-3)
    assert not ok.any()
    assert (error <= start_errors).all()
    torch.testing.assert_close(error, (kin.forward(q)[0] - target).norm(dim=-1))  # q's own
    # With an orientation the nearest is in the combined error the steps reduce.
    _, R = kin.forward(starts)
    start_pose = torch.cat([target - kin.forward(starts)[0], torch.zeros(8, 3)], -1)
    q, _, _ = kin.inverse(target.expand(8, 3), R, q0=starts, tolerance=1e-3)
    p_end, R_end = kin.forward(q)
    rotation = torch.stack([torch.from_numpy(Rotation.from_matrix(
        (R[i] @ R_end[i].mT).numpy()).as_rotvec()) for i in range(8)])
    end_pose = torch.cat([target - p_end, rotation], -1)
    assert (end_pose.norm(dim=-1) <= start_pose.norm(dim=-1) * (1 + 1e-12)).all()


def test_ik_handles_a_180_degree_rotation_error(kin):
    q0 = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0], dtype=torch.float64)
    p, R = kin.forward(q0)
    flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))  # 180° about z
    q, ok, _ = kin.inverse(p, R @ flip, q0=q0)
    assert ok


def test_ik_success_needs_the_orientation_too(kin, mj):
    """A start at the target's position but a quarter turn off its orientation, cut to one
    short step: the position is met, the orientation is not (MuJoCo's rotation of the
    result, compared by SciPy), and success says no; without the rotation it says yes."""
    model, data = mj
    tip = model.body("peg_tip").id
    q0 = random_q(kin, 1, seed=3)[0]
    p, R = kin.forward(q0)
    turned = torch.tensor(Rotation.from_euler("x", 90, degrees=True).as_matrix()) @ R
    q, ok, error = kin.inverse(p, turned, q0=q0, iterations=1, step=1e-3, tolerance=1e-2)
    data.qpos[:] = q.numpy()
    mujoco.mj_kinematics(model, data)
    reached = Rotation.from_matrix(data.xmat[tip].reshape(3, 3))
    off = (Rotation.from_matrix(turned.numpy()) * reached.inv()).magnitude()
    assert float(error) <= 1e-2 and off > 1.0 and not bool(ok)
    _, ok, _ = kin.inverse(p, q0=q0, iterations=1, step=1e-3, tolerance=1e-2)
    assert bool(ok)


def test_bad_inputs(kin):
    with pytest.raises(ValueError, match="q"):
        kin.forward(torch.zeros(6))
    with pytest.raises(ValueError, match="q"):
        kin.forward(torch.full((7,), float("nan")))
    with pytest.raises(ValueError, match="position"):
        kin.inverse(torch.zeros(2))
    with pytest.raises(ValueError, match="end_link 'hand' is not a link of arm7.urdf; its "
                                         "links: base, .*peg_tip"):
        ArmKinematics(end_link="hand")
    with pytest.raises(TypeError, match="end_link must be a link's name"):
        ArmKinematics(end_link=None)
    with pytest.raises(TypeError, match="urdf must be a path"):
        ArmKinematics(torch.zeros(3))
    with pytest.raises(ValueError, match="link 'hand' is not a link"):
        kin.for_link("hand")


def test_tip_moments_match_monte_carlo_for_a_narrow_policy(kin):
    from vptorch import DMP, DMPPolicy

    dmp = DMP(7, 3)
    rest = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0], dtype=torch.float64)
    policy = DMPPolicy.from_prior(dmp, goal_variance=1e-4, weight_variance=1e-2, y0=rest,
                                  goal_mean=rest + 0.3)
    times = torch.tensor([0.3, 0.7, 1.0], dtype=torch.float64)
    mean, cov = kin.tip_moments(policy, times)
    q = policy.sample_trajectories(times, (20_000,), generator=torch.Generator().manual_seed(0))
    p, _ = kin.forward(q)  # (n, T, 3)
    # First-order propagation: exact up to curvature terms ~ σ_q², here ~1e-4 of σ_p.
    std = cov.diagonal(dim1=-2, dim2=-1).sqrt()
    assert torch.all((p.mean(0) - mean).abs() < 0.05 * std.max() + 5 * std / 20_000**0.5)
    emp = torch.einsum("nti,ntj->tij", p - p.mean(0), p - p.mean(0)) / (len(p) - 1)
    torch.testing.assert_close(emp, cov, rtol=0.05, atol=0.05 * float(cov.abs().max()))
