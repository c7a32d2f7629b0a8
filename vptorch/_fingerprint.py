"""What a checkpoint's fingerprint holds of tensors and option dicts: JSON-comparable values."""

from __future__ import annotations

import hashlib

import torch

__all__ = ["describe", "digest", "json_options", "name_of"]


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


def describe(obj) -> dict:
    """An object's public attributes as JSON values: tensors by digest, numbers, strings,
    ``None`` and tuples as they are, anything else by its type's name (a via-point's
    kinematics model, a callable)."""
    out = {"type": type(obj).__name__}
    for name, value in sorted(vars(obj).items()):
        if name.startswith("_"):
            continue
        if isinstance(value, torch.Tensor):
            value = digest(value)
        elif isinstance(value, tuple | list) and all(
                isinstance(v, int | float | str) for v in value):
            value = list(value)
        elif value is not None and not isinstance(value, bool | int | float | str):
            value = type(value).__name__
        out[name] = value
    return out


def name_of(function) -> str:
    """How a fingerprint names a callable: its qualified name (its type's for an object)."""
    return getattr(function, "__qualname__", type(function).__name__)
