r"""Gaussian conditioning in square-root covariance form, for near-exact observations.

The same posterior as :func:`vptorch.viapoints.condition_gaussian` (Eqs. 20–21, 26–28), by
the array algorithm of the square-root covariance (Kalman) filter (Morf & Kailath 1975;
Kailath, Sayed & Hassibi, *Linear Estimation*, Sec. 12.3). With Σ = L Lᵀ and S = diag(σ),
an orthogonal Θ triangularises the pre-array

.. math::

    \begin{bmatrix} S^{1/2} & H L \\ 0 & L \end{bmatrix} Θ
    = \begin{bmatrix} R_e^{1/2} & 0 \\ \bar K & L_H \end{bmatrix},
    \qquad R_e = S + H Σ Hᵀ, \quad \bar K = Σ Hᵀ R_e^{-ᵀ/2},

(a QR factorisation of its transpose), so L_H is the posterior's Cholesky factor and
A_H = A + K̄ R_e^{-1/2} (B − c e_Fᵀ − H A).

Why a second form: where near-exact rows pin some directions of θ and leave others to the
prior, the information form's triangular factor has condition number √(1 + max SNR),
SNR = (H Σ Hᵀ)_rr / σ_r a row's signal-to-noise ratio, so its error grows as ε √SNR
(measured against 60-digit arithmetic: 3e-12 at SNR 1e10, 1e-5 at 1e22, wrong at 1e40).
This form works with R_e, which a tiny σ leaves well conditioned, and stays at rounding
there for every SNR. It is not the exact one where the near-exact rows pin every direction
they touch: L_H is exact only to ε ‖L‖, which is then all of it, and the information form
is used (:func:`vptorch.viapoints.condition_gaussian` chooses). Its cost is (R + P)³ rather
than (R + P) P², so rows go in chunks of at most P (in sequence equals jointly).

Rows with the same H (one time, DoF and derivative, given twice) are merged first into one
row of the summed precision and the precision-weighted target, which is exact (the
likelihoods multiply) and keeps R_e from being singular to rounding when σ is tiny and the
targets contradict.
"""

from __future__ import annotations

import torch

__all__ = ["condition_covariance_form"]


def condition_covariance_form(mean_matrix: torch.Tensor, scale_tril: torch.Tensor,
                              H: torch.Tensor, residual: torch.Tensor, noise: torch.Tensor):
    r"""Posterior (A_H, L_H) of N(A Φ, L Lᵀ) given B Φ − c e_Fᵀ = H θ + N(0, diag(noise)).

    Parameters
    ----------
    mean_matrix : tensor (…, P, F)
    scale_tril : tensor (…, P, P)
    H : tensor (R, P)
    residual : tensor (…, R, F)
        B − c e_Fᵀ: the targets less the start state's offsets.
    noise : tensor (…, R), > 0

    Returns
    -------
    mean_matrix : tensor (…, P, F)
    scale_tril : tensor (…, P, P), lower triangular with a positive diagonal
    """
    H, residual, noise = _merge_repeated_rows(H, residual, noise)
    P = scale_tril.shape[-1]
    for start in range(0, H.shape[0], P):  # (R + P)² pre-arrays with R <= P
        rows = slice(start, start + P)
        mean_matrix, scale_tril = _update(mean_matrix, scale_tril, H[rows],
                                          residual[..., rows, :], noise[..., rows])
    return mean_matrix, scale_tril


def _update(mean_matrix, scale_tril, H, residual, noise):
    """One array-algorithm update on the rows ``H`` (R, P)."""
    R, P = H.shape
    HL = H @ scale_tril  # (…, R, P)
    batch = torch.broadcast_shapes(HL.shape[:-2], mean_matrix.shape[:-2],
                                   residual.shape[:-2], noise.shape[:-1])
    like = dict(dtype=scale_tril.dtype, device=scale_tril.device)
    top = torch.cat([torch.diag_embed(noise.sqrt()).expand(batch + (R, R)),
                     HL.expand(batch + (R, P))], -1)
    bottom = torch.cat([torch.zeros(batch + (P, R), **like),
                        scale_tril.expand(batch + (P, P))], -1)
    pre_t = torch.cat([top, bottom], -2).mT  # the pre-array's transpose, (…, R + P, R + P)
    if torch.is_grad_enabled() and pre_t.requires_grad:
        upper = torch.linalg.qr(pre_t).R  # geqrf has no derivative
    else:
        upper = torch.geqrf(pre_t)[0].triu()
    post = upper.mT  # [R_e^{1/2}, 0; K̄, L_H], each lower triangular block as in the array
    root, gain, tril = post[..., :R, :R], post[..., R:, :R], post[..., R:, R:]
    innovation = residual - H @ mean_matrix  # (…, R, F)
    # A column's sign in [R_e^{1/2}; K̄] cancels in K̄ R_e^{-1/2}; L_H's is made positive.
    mean = mean_matrix + gain @ torch.linalg.solve_triangular(root, innovation, upper=False)
    sign = tril.diagonal(dim1=-2, dim2=-1).sign().unsqueeze(-2)
    return mean, tril * sign


def _merge_repeated_rows(H, residual, noise):
    """Rows of equal H merged into one: summed precision, precision-weighted residual."""
    unique, inverse = torch.unique(H, dim=0, return_inverse=True)
    if unique.shape[0] == H.shape[0]:
        return H, residual, noise
    precision = noise.reciprocal()
    batch = torch.broadcast_shapes(residual.shape[:-2], noise.shape[:-1])
    n, F = unique.shape[0], residual.shape[-1]
    merged_precision = precision.new_zeros(batch + (n,)).index_add_(
        -1, inverse, precision.expand(batch + precision.shape[-1:]))
    weighted = (residual * precision.unsqueeze(-1)).expand(batch + residual.shape[-2:])
    merged = weighted.new_zeros(batch + (n, F)).index_add_(-2, inverse, weighted)
    return unique, merged / merged_precision.unsqueeze(-1), merged_precision.reciprocal()
