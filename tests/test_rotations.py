"""SO(3) helpers against SciPy's rotations and an exact evaluation in 50-digit arithmetic."""

import mpmath
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from vptorch.rotations import as_rotation, right_jacobian_inverse, rotation_log


def test_right_jacobian_inverse_against_scipy():
    """log(exp(e) exp(δ)) ≈ e + J_r⁻¹(e) δ, by scipy's rotations."""
    g = np.random.default_rng(5)
    for angle in (1e-6, 0.3, 2.0, 3.0):
        e = g.normal(size=3)
        e *= angle / np.linalg.norm(e)
        J = right_jacobian_inverse(torch.tensor(e)).numpy()
        h = 1e-6
        for j in range(3):
            d = np.zeros(3)
            d[j] = h
            plus = (Rotation.from_rotvec(e) * Rotation.from_rotvec(d)).as_rotvec()
            minus = (Rotation.from_rotvec(e) * Rotation.from_rotvec(-d)).as_rotvec()
            np.testing.assert_allclose((plus - minus) / (2 * h), J[:, j], atol=1e-6)


def exact_right_jacobian_inverse(e):
    """J_r⁻¹(e) = I + ½ [e]× + (1/φ² − (1 + cos φ) / (2 φ sin φ)) [e]×², in 50 digits."""
    mpmath.mp.dps = 50
    v = [mpmath.mpf(float(x)) for x in e]
    phi = mpmath.sqrt(sum(x * x for x in v))
    c = 1 / phi**2 - (1 + mpmath.cos(phi)) / (2 * phi * mpmath.sin(phi))
    skew = mpmath.matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    J = mpmath.eye(3) + skew / 2 + c * skew * skew
    return np.array(J.tolist(), dtype=float)


@pytest.mark.parametrize("angle", [1e-7, 1e-5, 9.9e-5, 1.01e-4, 1e-2, 1.0, 3.1])
def test_right_jacobian_inverse_is_exact_on_both_sides_of_its_series(angle):
    """Below φ = 1e-4 the coefficient is a series (the closed form cancels there); on both
    sides J_r⁻¹ equals the 50-digit closed form to rounding. Finite differences (above)
    cannot see the series: its term is ~φ² / 12."""
    e = np.random.default_rng(7).normal(size=3)
    e *= angle / np.linalg.norm(e)
    J = right_jacobian_inverse(torch.tensor(e, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(J, exact_right_jacobian_inverse(e), rtol=0, atol=4e-16)


def test_rotation_log_is_the_principal_one_as_scipy_computes_it():
    """Angles in [0, π] for every rotation, where pytorch_kinematics alone gives 2π − φ
    about the opposite axis for angles above ~π/2."""
    rotations = Rotation.random(2000, random_state=0)
    logs = rotation_log(torch.tensor(rotations.as_matrix()))
    np.testing.assert_allclose(logs.numpy(), rotations.as_rotvec(), atol=1e-9)
    assert float(logs.norm(dim=-1).max()) > 3.0  # the test reaches the hard half


def test_orientations_are_validated_by_name():
    quaternion = Rotation.from_euler("xyz", [0.3, -0.2, 1.0])
    wxyz = np.roll(quaternion.as_quat(), 1)
    R = as_rotation(torch.tensor(wxyz), torch.float64)
    np.testing.assert_allclose(R.numpy(), quaternion.as_matrix(), atol=1e-15)
    with pytest.raises(ValueError, match="quaternion .* must have norm 1, got 2"):
        as_rotation(torch.tensor(2 * wxyz), torch.float64)
    with pytest.raises(ValueError, match=r"rotation matrix \(3, 3\) or a quaternion"):
        as_rotation(torch.ones(2, 2), torch.float64)
    with pytest.raises(ValueError, match="orthonormal, det"):
        as_rotation(-torch.eye(3), torch.float64)


def test_rotation_log_refuses_what_is_no_rotation():
    """Of 2 I, a reflection or a NaN it returned a rotation vector, a number that looked
    like an answer; products of rotations pass in float32 as in float64."""
    rotations = torch.tensor(Rotation.random(50, random_state=1).as_matrix())
    for dtype in (torch.float32, torch.float64):
        R = rotations.to(dtype)
        product = R @ R.flip(0).mT @ R  # three factors' rounding
        np.testing.assert_allclose(rotation_log(product).double().numpy(),
                                   Rotation.from_matrix(product.double().numpy()).as_rotvec(),
                                   atol=1e-5 if dtype == torch.float32 else 1e-12)
    assert rotation_log(torch.empty(0, 3, 3, dtype=torch.float64)).shape == (0, 3)
    chain = torch.eye(3, dtype=torch.float32)  # 200 float32 rotations in a row: |R Rᵀ − I| 1.2e-6, ten ε
    for step in torch.tensor(Rotation.random(200, random_state=2).as_matrix()).float():
        chain = chain @ step
    assert float((chain @ chain.T - torch.eye(3, dtype=torch.float32)).abs().max()) > 1e-6
    rotation_log(chain)  # a float32 rotation to its dtype's rounding
    reflection = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))
    nan = torch.eye(3, dtype=torch.float64)
    nan[0, 1] = float("nan")
    for bad, what in ((2 * torch.eye(3, dtype=torch.float64), r"reaches 3 \(tolerance 1e-06\)"),
                      (torch.stack([rotations[0], reflection]), "smallest det is -1"),
                      (rotations[0] + 1e-5, r"reaches [0-9.]+e-05 \(tolerance"), (nan, "reaches nan")):
        with pytest.raises(ValueError, match=rf"R must hold rotation matrices \(orthonormal, "
                                             rf"det \+1\).*{what}"):
            rotation_log(bad)
    with pytest.raises(ValueError, match=r"R must have shape \(…, 3, 3\), got \(3, 4\)"):
        rotation_log(torch.zeros(3, 4))
    with pytest.raises(TypeError, match="R must be a floating tensor .* got ndarray"):
        rotation_log(np.eye(3))
    with pytest.raises(TypeError, match="got Tensor of dtype torch.int64"):
        rotation_log(torch.eye(3, dtype=torch.int64))
