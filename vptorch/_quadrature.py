r"""Gauss–Legendre quadrature of the DMP's variation-of-constants integral (private).

For ẋ = A x + b u(t), x(0) = 0, the state at t is ∫_0^t e^{A(t-s)} b u(s)ᵀ ds θ (Eqs. 7, 15).
The integral is evaluated on panels much shorter than the basis functions and the system's
time constant with 12 Gauss–Legendre nodes each, and panel results are chained by the exact
transition e^{A Δ}, by an associative scan. The error against a tight ODE solve is at most
2e-14 relative in tests/test_dmp.py's cases, which ask for 1e-12.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch

__all__ = ["affine_rows"]

_QUADRATURE_NODES = 12


def affine_rows(A: torch.Tensor, tau_squared: float, basis: Callable, times: torch.Tensor,
                panel_width: float, derivative: int) -> torch.Tensor:
    r"""[m_t, e_t] (T, K + 3) at ``times`` (T,): Eq. (15)'s rows and the start-state rows.

    Parameters
    ----------
    A : tensor (2, 2)
        The state matrix of ẋ = A x + b u, with b = (0, τ²).
    tau_squared : float
        τ².
    basis : callable
        u(s) (…,) → (…, K + 1): the input's basis, Eq. (10).
    times : tensor (T,), float64
    panel_width : float
        Longest quadrature panel, seconds.
    derivative : {0, 1, 2}
    """
    device = times.device
    t_max = max(float(times.max()), panel_width)  # at least one panel
    num_panels = max(1, math.ceil(t_max / panel_width))
    uniform = torch.linspace(0.0, t_max, num_panels + 1, dtype=torch.float64, device=device)
    breaks, inverse = torch.unique(torch.cat([uniform, times]), return_inverse=True)
    query_index = inverse[num_panels + 1 :]  # position of each query time among the breaks

    start, end = breaks[:-1], breaks[1:]
    x, w = np.polynomial.legendre.leggauss(_QUADRATURE_NODES)
    nodes = torch.as_tensor(x, dtype=torch.float64, device=device)
    weights = torch.as_tensor(w, dtype=torch.float64, device=device)
    half = (0.5 * (end - start)).unsqueeze(-1)  # (N, 1)
    s = start.unsqueeze(-1) + half * (nodes + 1.0)  # (N, Q) quadrature nodes
    # e^{A (end - s)} b with b = (0, τ²): the impulse response of the state, Eq. (8).
    response = torch.linalg.matrix_exp(A * (end.unsqueeze(-1) - s)[..., None, None])
    response = response[..., :, 1] * tau_squared  # (N, Q, 2)
    u = basis(s)  # (N, Q, K + 1)
    # Each panel's contribution ∫_panel e^{A(end-s)} b u(s)ᵀ ds, Eqs. (15)–(16).
    panel = torch.einsum("nq,nqi,nqk->nik", half * weights, response, u)
    step = torch.linalg.matrix_exp(A * (end - start)[:, None, None])  # (N, 2, 2)
    states = _chain(step, panel)  # state response at each break after the first
    states = torch.cat([torch.zeros_like(states[:1]), states])[query_index]  # x(0) = 0
    transition = torch.linalg.matrix_exp(A * times[:, None, None])  # e^{A t}, Eq. (24)
    if derivative < 2:
        block, start_row = states[:, derivative, :], transition[:, derivative, :]
    else:
        # ÿ = a₂·x + τ² u(t): the ODE itself, with a₂ the second row of A.
        a2 = A[1]
        block = torch.einsum("i,tik->tk", a2, states) + tau_squared * basis(times)
        start_row = torch.einsum("i,tij->tj", a2, transition)
    return torch.cat([_flush_subnormal(block), start_row], -1).contiguous()


def _flush_subnormal(tensor: torch.Tensor) -> torch.Tensor:
    # Basis functions that underflow leave subnormal numbers (~1e-318) that add nothing but
    # make every later BLAS call on the map several times slower.
    tiny = torch.finfo(tensor.dtype).tiny
    return torch.where(tensor.abs() < tiny, torch.zeros_like(tensor), tensor).contiguous()


def _chain(step: torch.Tensor, panel: torch.Tensor) -> torch.Tensor:
    """Solve x_n = Φ_n x_{n-1} + I_n, x_0 = 0, for all n by an associative scan.

    ``step`` (N, 2, 2) holds Φ_n = e^{A Δ_n}, ``panel`` (N, 2, K + 1) the inputs I_n. The pair
    (Φ, I) composes as (Φ₂, I₂)∘(Φ₁, I₁) = (Φ₂Φ₁, Φ₂I₁ + I₂); log₂ N doubling steps replace
    a Python loop over panels. Every Φ is a stable transition, so no term grows.
    """
    n = step.shape[0]
    offset = 1
    while offset < n:
        earlier_step, earlier_panel = step[:-offset], panel[:-offset]
        later_step, later_panel = step[offset:], panel[offset:]
        panel = torch.cat([panel[:offset], later_step @ earlier_panel + later_panel])
        step = torch.cat([step[:offset], later_step @ earlier_step])
        offset *= 2
    return panel
