r"""Soft via-points and exact Gaussian conditioning on them (Eqs. 17–21, 25–28).

A via-point (t*, y*, σ_y) is the likelihood N(y*; M_{t*} θ + c_{t*}, σ_y I) (Eq. 25). A fixed
point is the via-point model B = (0 … 0 y*), a contextual one predicts y* = B Φ. Stacking R
observed rows H (R, P), offsets c (R,), targets B (R, F) and noise variances S = diag(σ), the
posterior of the prior N(A Φ, Σ) is N(A_H Φ, Σ_H) for every context Φ:

.. math::

    Σ_H = Σ - Σ Hᵀ (S + H Σ Hᵀ)^{-1} H Σ                                   \quad (20)
    A_H = Σ_H (Hᵀ S^{-1} (B - c e_Fᵀ) + Σ^{-1} A)                            \quad (26)–(28)

Implementation, square-root information form: with Σ = L Lᵀ and G = S^{-1/2} H L,
Σ_H = L (I + GᵀG)^{-1} Lᵀ. A QL factorisation [I; G] = Q L_q gives I + GᵀG = L_qᵀ L_q, so
L_H = L L_q^{-1} is the posterior's Cholesky factor directly (lower triangular, positive
diagonal, Σ_H = L_H L_Hᵀ positive definite by construction) and
A_H = A + L_H L_q^{-ᵀ} Gᵀ S^{-1/2} (B - c e_Fᵀ - H A). Only triangular solves and one QR; no
matrix is inverted, and nothing squares the condition number, which is what keeps tiny σ_y
and thousands of via-points finite and positive definite.

Conditioning on several via-points at once equals conditioning on them one by one (the
likelihoods multiply). Contradicting via-points (two targets at one time and DoF) are not an
error: the posterior mean is their precision-weighted compromise and the variance still
shrinks as if both were right, so the policy becomes confident about a point neither teacher
gave; give such corrections a larger σ_y.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ._checks import as_tensor, check_finite, check_positive

__all__ = ["ViaPoint", "condition_gaussian", "observation_model"]


class ViaPoint:
    r"""A soft via-point: the trajectory should pass y* at time t* with variance σ_y.

    Parameters
    ----------
    time : float
        t* in seconds, within [0, duration] of the DMP it is used with.
    position : array_like of shape (d,) or (d, F)
        A fixed target y* (d,), or a linear via-point model B (d, F) predicting y* = B Φ.
    variance : float or array_like of shape (d,)
        σ_y > 0, per observed DoF if a vector.
    dofs : sequence of int, optional
        Which d DoFs are observed (default: all, in order).
    derivative : {0, 1, 2}
        Observe the position (0), velocity (1) or acceleration (2).
    """

    def __init__(self, time, position, variance, dofs: Sequence[int] | None = None,
                 derivative: int = 0) -> None:
        self.time = check_positive(time, "time", allow_zero=True)
        position = as_tensor(position, "position")
        if position.dim() not in (1, 2) or position.shape[0] == 0:
            raise ValueError(
                f"position must have shape (d,) or (d, F) with d >= 1, got {tuple(position.shape)}"
            )
        self.position = check_finite(position, "position")
        d = position.shape[0]
        variance = as_tensor(variance, "variance", dtype=position.dtype)
        if variance.dim() == 0:
            variance = variance.expand(d)
        if variance.shape != (d,):
            raise ValueError(
                f"variance must be a scalar or of shape ({d},), got {tuple(variance.shape)}"
            )
        check_finite(variance, "variance")
        if bool((variance <= 0).any()):
            raise ValueError("variance must be > 0 (σ_y of the soft via-point)")
        self.variance = variance
        if dofs is not None:
            dofs = [int(j) for j in dofs]
            if len(dofs) != d:
                raise ValueError(f"dofs must list {d} DoFs to match position, got {len(dofs)}")
            if len(set(dofs)) != d or min(dofs) < 0:
                raise ValueError(f"dofs must be distinct non-negative indices, got {dofs}")
        self.dofs = dofs
        if derivative not in (0, 1, 2):
            raise ValueError(f"derivative must be 0, 1 or 2, got {derivative!r}")
        self.derivative = int(derivative)

    @property
    def is_contextual(self) -> bool:
        """Whether the target is a linear model B (d, F) of the context features."""
        return self.position.dim() == 2

    def target_model(self, num_features: int) -> torch.Tensor:
        """B of shape (d, F): y* = B Φ; a fixed point y* becomes B = (0 … 0 y*)."""
        if self.is_contextual:
            if self.position.shape[1] != num_features:
                raise ValueError(
                    f"position (a via-point model) has {self.position.shape[1]} feature columns, "
                    f"the policy has F = {num_features}"
                )
            return self.position
        model = self.position.new_zeros(self.position.shape[0], num_features)
        model[:, -1] = self.position  # Φ's last entry is 1
        return model

    def __repr__(self) -> str:
        return (f"ViaPoint(time={self.time}, position={self.position.tolist()}, "
                f"variance={self.variance.tolist()}, dofs={self.dofs}, "
                f"derivative={self.derivative})")


def observation_model(dmp, via_points: Sequence[ViaPoint], y0, yd0=None, *, num_features: int = 1,
                      dtype=torch.float64, device=None):
    r"""Stack via-points into one linear-Gaussian observation of θ.

    Parameters
    ----------
    dmp : DMP
    via_points : sequence of ViaPoint
    y0, yd0 : tensors of shape (…, D)
        The start state (``yd0`` defaults to rest).
    num_features : int
        F of the policy's context features.

    Returns
    -------
    H : tensor (R, P)
        Rows of M_{t*} for every observed DoF (Eq. 17).
    offset : tensor (…, R)
        c_{t*} of Eq. (24) for each row.
    targets : tensor (R, F)
        The rows of the via-point models B.
    noise : tensor (R,)
        σ_y of each row.
    """
    if isinstance(via_points, ViaPoint):
        via_points = [via_points]
    via_points = list(via_points)
    if not via_points or not all(isinstance(v, ViaPoint) for v in via_points):
        raise TypeError("via_points must be a non-empty sequence of ViaPoint")
    D, width = dmp.num_dofs, dmp.num_basis + 1
    rows, dofs_all, times_all = [], [], []
    for i, via in enumerate(via_points):
        if via.time > dmp.duration * (1 + 1e-12):
            raise ValueError(
                f"via_points[{i}].time = {via.time} is outside the movement [0, {dmp.duration}]"
            )
        dofs = list(range(D)) if via.dofs is None else via.dofs
        if len(dofs) != via.position.shape[0]:
            raise ValueError(
                f"via_points[{i}] observes {via.position.shape[0]} DoFs but dofs is not given "
                f"and the DMP has D = {D}"
            )
        if max(dofs) >= D:
            raise ValueError(f"via_points[{i}].dofs = {dofs} must be < D = {D}")
        rows += [(i, via.derivative)] * len(dofs)
        dofs_all += dofs
        times_all.append(via.time)

    times = torch.tensor(times_all, dtype=torch.float64, device=device)
    R = len(rows)
    block = torch.empty(R, width, dtype=torch.float64, device=device)
    via_index = torch.tensor([r[0] for r in rows], device=device)
    dof_index = torch.tensor(dofs_all, device=device)
    derivatives = torch.tensor([r[1] for r in rows], device=device)
    parts = []
    for k in sorted({r[1] for r in rows}):
        select = (derivatives == k).nonzero().squeeze(-1)
        # One map per derivative over the distinct via-point times: cached by the DMP.
        unique_times, where = torch.unique(times[via_index[select]], return_inverse=True)
        block[select] = dmp.basis_map(unique_times, derivative=k)[where]
        c = dmp.offset(unique_times, y0, yd0, derivative=k)  # (…, T_k, D)
        parts.append((select, c[..., where, dof_index[select]]))
    batch = torch.broadcast_shapes(*(c.shape[:-1] for _, c in parts))
    offset = parts[0][1].new_zeros(batch + (R,))
    for select, c in parts:
        offset[..., select] = c
    H = block.new_zeros(R, D, width)
    H[torch.arange(R, device=device), dof_index] = block
    if any(v.is_contextual for v in via_points):
        targets = torch.cat([v.target_model(num_features).to(torch.float64) for v in via_points])
    else:  # fixed points: B = (0 … 0 y*) without a matrix per via-point
        targets = torch.zeros(R, num_features, dtype=torch.float64)
        targets[:, -1] = torch.cat([v.position for v in via_points]).to(torch.float64)
    noise = torch.cat([v.variance for v in via_points]).to(torch.float64)
    return (H.reshape(R, D * width).to(dtype), offset.to(dtype),
            targets.to(dtype=dtype, device=device), noise.to(dtype=dtype, device=device))


def condition_gaussian(mean_matrix: torch.Tensor, scale_tril: torch.Tensor, H: torch.Tensor,
                       offset: torch.Tensor, targets: torch.Tensor, noise: torch.Tensor):
    r"""Posterior (A_H, L_H) of N(A Φ, L Lᵀ) given targets B Φ = H θ + c + N(0, diag(noise)).

    Parameters
    ----------
    mean_matrix : tensor (…, P, F)
    scale_tril : tensor (…, P, P)
    H : tensor (R, P)
    offset : tensor (…, R)
    targets : tensor (R, F)
    noise : tensor (R,), > 0

    Returns
    -------
    mean_matrix : tensor (…, P, F)
        A_H of Eqs. (21), (26)–(28).
    scale_tril : tensor (…, P, P)
        Cholesky factor of Σ_H, Eq. (20).
    """
    P = scale_tril.shape[-1]
    inv_std = noise.rsqrt()
    G = inv_std.unsqueeze(-1) * (H @ scale_tril)  # S^{-1/2} H L, (…, R, P)
    eye = torch.eye(P, dtype=G.dtype, device=G.device).expand(G.shape[:-2] + (P, P))
    stacked = torch.cat([eye, G], dim=-2)  # [I; G], (…, P + R, P)
    # QL from QR of the column-reversed matrix: [I; G] J = Q U  ⇒  [I; G] = (Q J)(J U J).
    upper = torch.linalg.qr(stacked.flip(-1), mode="r").R
    upper = upper * upper.diagonal(dim1=-2, dim2=-1).sign().unsqueeze(-1)  # positive diagonal
    lower = upper.flip(-2, -1)  # L_q with I + GᵀG = L_qᵀ L_q
    # Eq. (20) in square-root form: L_H = L L_q^{-1}.
    posterior_tril = torch.linalg.solve_triangular(lower, scale_tril, upper=False, left=False)
    # Eqs. (26)–(28): innovation of the via-point models, (B − c e_Fᵀ) − H A, whitened.
    offset_model = torch.nn.functional.pad(offset.unsqueeze(-1), (targets.shape[-1] - 1, 0))
    residual = targets - offset_model - H @ mean_matrix
    gain_input = G.mT @ (inv_std.unsqueeze(-1) * residual)  # Gᵀ S^{-1/2} (…), (…, P, F)
    correction = torch.linalg.solve_triangular(lower.mT, gain_input, upper=True)
    return mean_matrix + posterior_tril @ correction, posterior_tril.contiguous()
