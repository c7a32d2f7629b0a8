"""Checks of what a teacher's page sends, and the rounding of what it is sent back.

Each check returns the validated value or raises :class:`~vptorch.teach.task.TeachingError`
naming the request's field, so that the server answers 400 and keeps its state.
"""

from __future__ import annotations

import json
import math

import torch

from .task import TeachingError

__all__ = ["check_int", "check_near_canvas", "check_number", "check_uncertain_time",
           "has_uncertain_time", "rounded"]


def rounded(tensor: torch.Tensor, digits: int) -> list:
    """``tensor`` as nested lists rounded to ``digits`` decimals: what a page draws needs no
    more, and the state's JSON stays small and byte-stable."""
    return torch.round(tensor.detach().to(torch.float64), decimals=digits).tolist()


def check_near_canvas(request: dict, width: float, height: float) -> None:
    """Refuse a 2-D page position beyond ten canvas sizes (``width`` × ``height`` px) off the
    canvas: the page cannot place one there, and a path asked to reach 1e300 px leaves a
    policy that learning cannot update. The session has checked the numbers and ``dofs``."""
    dofs = request.get("dofs") or [0, 1]
    for value, j in zip(request["position"], dofs, strict=True):
        size, axis = (width, height)[j], "xy"[j]
        if not -10 * size <= value <= 11 * size:
            raise TeachingError(f"position must lie within ten canvas sizes of the canvas "
                                f"({width} × {height} px): {axis} = {value} is not in "
                                f"[{-10 * size}, {11 * size}]", "position")


def check_uncertain_time(request: dict, duration: float) -> dict:
    """A request's uncertain time, validated: ``{"time_std": s}``, ``{"time_window": [t0,
    t1]}`` or ``{}`` (a fixed time), for a movement of ``duration`` seconds."""
    std, window = request.get("time_std"), request.get("time_window")
    if std is None and window is None:
        return {}
    if std is not None and window is not None:
        raise TeachingError("give time_std or time_window, not both", "time_window")
    if std is not None:
        std = check_number(std, "time_std")
        if not 0 < std <= duration:
            raise TeachingError(f"time_std must be in (0, {duration}] s, got {std}",
                                "time_std")
        return {"time_std": std}
    if not isinstance(window, list) or len(window) != 2:
        raise TeachingError("time_window must be [t0, t1] (seconds)", "time_window")
    t0, t1 = (check_number(t, "time_window") for t in window)
    if not 0 <= t0 < t1 <= duration:
        raise TeachingError(f"time_window must have 0 <= t0 < t1 <= {duration}, got "
                            f"{window}", "time_window")
    return {"time_window": [t0, t1]}


def has_uncertain_time(record: dict) -> bool:
    """Whether a via-point record (or request) has an uncertain time."""
    return "time_std" in record or "time_window" in record


def check_number(value, name: str) -> float:
    """A finite JSON number (not a bool) as float, else :class:`TeachingError` on ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TeachingError(f"{name} must be a number, got {json.dumps(value)[:40]}", name)
    try:
        value = float(value)
    except OverflowError:  # a JSON integer beyond float range (10**400)
        value = math.inf
    if not math.isfinite(value):
        raise TeachingError(f"{name} must be finite, got {value}", name)
    return value


def check_int(value, name: str, lo: int, hi: int) -> int:
    """A JSON integer (not a bool) in [lo, hi], else :class:`TeachingError` on ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise TeachingError(f"{name} must be an integer in [{lo}, {hi}], got "
                            f"{json.dumps(value)[:40]}", name)
    return value
