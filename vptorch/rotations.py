r"""Rotations SO(3): the log map, the inverse right Jacobian, orientations as users give them.

Notation as in :mod:`vptorch.cartesian`: a rotation R (3, 3), its rotation vector
e = log(R) ∈ R³ of angle φ = ‖e‖ ∈ [0, π], and [e]× the skew matrix with [e]× v = e × v.
"""

from __future__ import annotations

import torch

from ._checks import as_finite_tensor

__all__ = ["as_rotation", "right_jacobian_inverse", "rotation_log"]


def rotation_log(R: torch.Tensor, *, validate: bool = True) -> torch.Tensor:
    """log(R) as rotation vectors (…, 3) of angle in [0, π], for rotations R (…, 3, 3).

    pytorch_kinematics' ``matrix_to_axis_angle`` alone returns, for 38 % of random
    rotations (angles above about π/2), the angle 2π − φ about the opposite axis: its
    quaternion may come out with w < 0. The same rotation, but not the geodesic error the
    posterior's density and J_r⁻¹ are written for; the quaternion with w ≥ 0 gives it.

    ``validate`` checks that R is a batch of rotations (orthonormal to 1e-6, or 100 ε of
    its dtype, and det +1; one host sync): of another matrix the quaternion is meaningless
    and the "log" a number that looks like an answer. The library's own callers, whose R
    are products of rotations, pass ``False``.
    """
    if validate:
        _check_rotations(R)
    import pytorch_kinematics as pk  # on first use: ~1 s (it loads matplotlib)

    return pk.quaternion_to_axis_angle(pk.standardize_quaternion(pk.matrix_to_quaternion(R)))


def _check_rotations(R, name: str = "R", tolerance: float | None = None,
                     what: str = "hold rotation matrices") -> None:
    """A ``TypeError`` or ``ValueError`` naming ``name`` unless ``R`` is a real tensor
    (…, 3, 3) of rotations: orthonormal to ``tolerance`` (default 1e-6, or 100 ε of the
    dtype), det +1; the message says ``name`` must ``what``."""
    if not isinstance(R, torch.Tensor) or not R.is_floating_point():
        raise TypeError(f"{name} must be a floating tensor of rotation matrices (…, 3, 3), "
                        f"got {type(R).__name__}" + (f" of dtype {R.dtype}"
                                                     if isinstance(R, torch.Tensor) else ""))
    if R.dim() < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (…, 3, 3), got {tuple(R.shape)}")
    if not R.numel():
        return
    R = R.detach()
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    worst, det = torch.stack([(R @ R.mT - eye).abs().amax(),
                              torch.linalg.det(R).amin()]).tolist()
    if tolerance is None:
        tolerance = max(1e-6, 100 * torch.finfo(R.dtype).eps)
    if not (worst <= tolerance and det > 0):  # NaN fails both
        raise ValueError(f"{name} must {what} (orthonormal, det +1): "
                         f"|R Rᵀ − I| reaches {worst:.3g} (tolerance {tolerance:.3g}), the "
                         f"smallest det is {det:.3g}")


def right_jacobian_inverse(e: torch.Tensor) -> torch.Tensor:
    r"""J_r⁻¹(e) (…, 3, 3) of SO(3) at rotation vectors e (…, 3).

    J_r⁻¹(e) = I + ½ [e]× + (1/φ² − (1 + cos φ) / (2 φ sin φ)) [e]×², φ = ‖e‖, with the
    series 1/12 + φ²/720 of the last coefficient near φ = 0.
    """
    phi = e.norm(dim=-1, keepdim=True).unsqueeze(-1)  # (…, 1, 1)
    zero = torch.zeros_like(e[..., 0])
    x, y, z = e.unbind(-1)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).unflatten(-1, (3, 3))
    small = phi < 1e-4
    safe = torch.where(small, torch.ones_like(phi), phi)
    exact = 1 / safe**2 - (1 + torch.cos(safe)) / (2 * safe * torch.sin(safe))
    coefficient = torch.where(small, 1 / 12 + phi**2 / 720, exact)
    eye = torch.eye(3, dtype=e.dtype, device=e.device)
    return eye + 0.5 * skew + coefficient * (skew @ skew)


def as_rotation(orientation, dtype) -> torch.Tensor:
    """R (3, 3) from a rotation matrix or a unit quaternion (w, x, y, z), validated."""
    R = as_finite_tensor(orientation, "orientation", dtype=dtype)
    if R.shape == (4,):
        norm = R.norm()
        if abs(float(norm) - 1.0) > 1e-6:
            raise ValueError(f"orientation as a quaternion (w, x, y, z) must have norm 1, got "
                             f"{float(norm):.6g}")
        import pytorch_kinematics as pk

        return pk.quaternion_to_matrix(R / norm)
    if R.shape != (3, 3):
        raise ValueError(f"orientation must be a rotation matrix (3, 3) or a quaternion "
                         f"(w, x, y, z), got shape {tuple(R.shape)}")
    _check_rotations(R, "orientation", tolerance=1e-6,  # as given: 1e-6 in any dtype
                     what="be a rotation matrix")
    return R
