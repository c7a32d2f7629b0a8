r"""Kinematics of the 7-DoF arm from its URDF, through pytorch-kinematics.

Notation: q ∈ R⁷ joint angles, p(q) ∈ R³ and R(q) ∈ SO(3) the tool frame (the peg's tip) in
the base frame, J(q) = ∂(p, ω)/∂q ∈ R^{6×7} the geometric Jacobian (linear rows first).

- :meth:`ArmKinematics.forward` and :meth:`jacobian` are batched over leading dimensions.
- :meth:`inverse` is damped least squares, Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e (λ shrinking with
  the error), with the rotation error
  e_ω = log(R* Rᵀ) as a rotation vector (the log map): unlike ½ vee(R − Rᵀ) it does not vanish
  at 180° errors.
- :meth:`tip_moments` propagates a policy's joint-trajectory Gaussian to the tip by the
  Jacobian: mean p(μ_q(t)), covariance J_p Σ_q(t) J_pᵀ.

The URDF is the single source for both this module and MuJoCo (:mod:`vptorch.envs.insertion`).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import torch

from ._checks import as_finite_tensor, as_tensor, check_finite, check_shape
from .cartesian import (
    CartesianFit,
    CartesianViaPoint,
    cartesian_innovation,
    condition_cartesian,
)
from .rotations import rotation_log

__all__ = ["ArmKinematics", "CartesianFit", "CartesianViaPoint", "cartesian_innovation",
           "condition_cartesian", "model_path"]

def model_path(name: str = "arm7.urdf") -> Path:
    """Path of an asset of the package ``vptorch.models`` (the repository's ``models/``)."""
    from importlib.resources import files

    path = Path(str(files("vptorch.models") / name))
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: vptorch.models ships arm7.urdf; is "
                                "vptorch installed (pip install .)?")
    return path


class ArmKinematics:
    """Forward and inverse kinematics of a serial arm from a URDF.

    Parameters
    ----------
    urdf : str or Path, optional
        Default: ``models/arm7.urdf``.
    end_link : str
        The tool frame, default ``"peg_tip"``.
    dtype, device
        Of the chain (float64 by default; see ``../shared/notes/stack.md``: the offsets are
        parsed in float32, so positions carry ~1e-8 m error).
    """

    def __init__(self, urdf=None, end_link: str = "peg_tip", *, dtype=torch.float64,
                 device=None) -> None:
        if urdf is not None and not isinstance(urdf, str | os.PathLike):
            raise TypeError(f"urdf must be a path to a URDF file, got {type(urdf).__name__}")
        if not isinstance(end_link, str):
            raise TypeError(f"end_link must be a link's name (str), got {end_link!r}")
        self.urdf = Path(model_path() if urdf is None else urdf)
        self.end_link = end_link
        text = self.urdf.read_text()
        # pytorch-kinematics warns about MuJoCo's extension block; it is not kinematics.
        text = re.sub(r"<mujoco>.*?</mujoco>", "", text, flags=re.S)
        # Imported here, not at the top: it loads matplotlib and takes ~1 s, which every
        # import of the insertion task (and every train script's --help) would pay.
        import pytorch_kinematics as pk

        try:
            chain = pk.build_serial_chain_from_urdf(text.encode(), end_link)
        except (KeyError, ValueError, AttributeError) as err:
            links = pk.build_chain_from_urdf(text.encode()).get_link_names()
            raise ValueError(f"end_link {end_link!r} is not a link of {self.urdf.name}; its "
                             f"links: {', '.join(links)}") from err
        self.chain = chain.to(dtype=dtype, device=device)
        self.joint_names = self.chain.get_joint_parameter_names()
        self.num_joints = len(self.joint_names)
        limits = self.chain.get_joint_limits()
        self.lower = torch.as_tensor(limits[0], dtype=dtype, device=device)
        self.upper = torch.as_tensor(limits[1], dtype=dtype, device=device)
        self.dtype, self.device = dtype, device
        self._links = {end_link: self}

    def for_link(self, link: str) -> ArmKinematics:
        """The kinematics of the same arm with ``link`` as the tool frame (built once)."""
        if link not in self._links:
            try:
                self._links[link] = ArmKinematics(self.urdf, link, dtype=self.dtype,
                                                  device=self.device)
            except (TypeError, ValueError) as err:
                raise ValueError(f"link {link!r} is not a link of {self.urdf.name}") from err
        return self._links[link]

    def _check_q(self, q) -> torch.Tensor:
        q = as_tensor(q, "q", dtype=self.dtype, device=self.device)
        check_shape(q, "q", [self.num_joints])
        return check_finite(q, "q")

    def forward(self, q):
        """Tool position (…, 3) and rotation (…, 3, 3) for joint angles q (…, 7)."""
        q = self._check_q(q)
        batch = q.shape[:-1]
        matrix = self.chain.forward_kinematics(q.reshape(-1, self.num_joints)).get_matrix()
        matrix = matrix.reshape(*batch, 4, 4)
        return matrix[..., :3, 3], matrix[..., :3, :3]

    def jacobian(self, q) -> torch.Tensor:
        """Geometric Jacobian (…, 6, 7): rows (v_x, v_y, v_z, ω_x, ω_y, ω_z) in the base frame."""
        q = self._check_q(q)
        batch = q.shape[:-1]
        J = self.chain.jacobian(q.reshape(-1, self.num_joints))
        return J.reshape(*batch, 6, self.num_joints)

    def inverse(self, position, rotation=None, q0=None, *, iterations: int = 300,
                damping: float = 0.05, tolerance: float = 1e-5, step: float = 1.0):
        r"""Batched damped-least-squares IK.

        Parameters
        ----------
        position : tensor (…, 3)
            Target tool position.
        rotation : tensor (…, 3, 3), optional
            Target tool orientation; position only if omitted.
        q0 : tensor (…, 7), optional
            Initial guess (default zeros).

        Returns
        -------
        q : tensor (…, 7)
            Within the joint limits: the last iterate, or an earlier one if that was nearer
            (in the error the steps reduce, position and rotation stacked). A target out of
            reach thus gets the nearest pose found, never one farther than ``q0``'s.
        success : tensor (…,) of bool
            Position error ≤ ``tolerance`` m and rotation error ≤ 10·``tolerance`` rad.
        error : tensor (…,)
            The position error of ``q`` in metres.

        The search is local: a target within reach can be missed from a poor ``q0``.
        """
        position = as_finite_tensor(position, "position", dtype=self.dtype)
        check_shape(position, "position", [3])
        batch = position.shape[:-1]
        q = torch.zeros(*batch, self.num_joints, dtype=self.dtype, device=position.device)
        if q0 is not None:
            q = self._check_q(q0).expand_as(q).clone()
        if rotation is not None:
            rotation = as_finite_tensor(rotation, "rotation", dtype=self.dtype)
            check_shape(rotation, "rotation", [3, 3])
        rows = 6 if rotation is not None else 3
        eye = torch.eye(rows, dtype=self.dtype, device=position.device)
        # The nearest iterate so far: out of reach, the steps wander along the joint limits.
        best_q, best = q, torch.full(batch, math.inf, dtype=self.dtype, device=q.device)
        for _ in range(iterations):
            error = self._pose_error(q, position, rotation)
            size = error.norm(dim=-1)
            nearer = size < best
            best_q = torch.where(nearer.unsqueeze(-1), q, best_q)
            best = torch.where(nearer, size, best)
            J = self.jacobian(q)[..., :rows, :]
            # Damping shrinks with the error: robust far from the target and near
            # singularities, (nearly) Gauss–Newton close to it.
            lam = damping * (size / 0.05).clamp(1e-3, 1.0)
            system = J @ J.mT + (lam**2)[..., None, None] * eye
            dq = J.mT @ torch.linalg.solve(system, error.unsqueeze(-1))
            q = torch.minimum(torch.maximum(q + step * dq.squeeze(-1), self.lower), self.upper)
            if bool((size < tolerance * 0.1).all()):
                break
        # The last step's result, unless an earlier iterate was nearer.
        worse = self._pose_error(q, position, rotation).norm(dim=-1) > best
        q = torch.where(worse.unsqueeze(-1), best_q, q)
        p, R = self.forward(q)
        pos_error = (position - p).norm(dim=-1)
        success = pos_error <= tolerance
        if rotation is not None:
            miss = rotation_log(rotation @ R.mT, validate=False).norm(dim=-1)
            success &= miss <= 10 * tolerance
        return q, success, pos_error

    def _pose_error(self, q, position, rotation):
        """(…, 3) or (…, 6): the position error, then log(R* Rᵀ) if a rotation is given
        (the rotation that takes the current frame to the target's)."""
        p, R = self.forward(q)
        error = position - p
        if rotation is None:
            return error
        return torch.cat([error, rotation_log(rotation @ R.mT, validate=False)], -1)

    def tip_moments(self, policy, times):
        r"""Mean (…, T, 3) and covariance (…, T, 3, 3) of the tool path under a joint policy.

        Linearised: p(μ_q(t)) and J_p(μ_q(t)) Σ_q(t) J_p(μ_q(t))ᵀ, with the joint-space moments
        from ``policy.trajectory_moments(times)``.
        """
        mean_q, cov_q = policy.trajectory_moments(times)
        p, _ = self.forward(mean_q)
        J = self.jacobian(mean_q)[..., :3, :]
        return p, J @ cov_q @ J.mT
