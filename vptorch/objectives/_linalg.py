"""Small linear-algebra helpers of the objectives (private)."""

from __future__ import annotations

import torch


def lstsq(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Minimum-norm least squares, bitwise reproducible on the CPU.

    torch's default CPU driver (gelsy, QR with column pivoting) gives results that differ in
    the last bits from call to call on identical input (measured: 7e-16 on a 2 x 2 Gram
    matrix), which breaks "same seed, same numbers"; the SVD driver gelsd does not. CUDA
    has only gels.
    """
    driver = "gelsd" if A.is_cpu else None
    return torch.linalg.lstsq(A, B, driver=driver).solution
