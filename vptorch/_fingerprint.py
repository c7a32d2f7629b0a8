"""What a checkpoint's fingerprint holds of tensors and option dicts: JSON-comparable values."""

from __future__ import annotations

import hashlib

import torch

__all__ = ["digest", "json_options"]


def digest(*tensors: torch.Tensor) -> str:
    """A short SHA-256 of the tensors' float64 values (equal values, equal digest)."""
    h = hashlib.sha256()
    for t in tensors:
        h.update(t.detach().to("cpu", torch.float64).contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def json_options(options: dict) -> dict:
    """``options`` sorted by name, with each tensor replaced by its :func:`digest`."""
    return {k: digest(v) if isinstance(v, torch.Tensor) else v
            for k, v in sorted(options.items())}
