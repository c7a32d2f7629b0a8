"""A 2-D point driven by a DMP from (0, 0) to (1, 0) in one second: the shared part of the
tasks with two solutions (:mod:`.obstacle`, :mod:`.gaps`), which differ in what blocks the
straight line at x = 0.5.
"""

from __future__ import annotations

import torch

from .._checks import check_count
from ..dmp import DMP

__all__ = ["PointTask"]


class PointTask:
    """The point's paths, and where they cross x = 0.5 (the obstacle's line).

    Parameters
    ----------
    num_basis : int
        Weights per DoF.
    num_steps : int
        Points of the path the reward looks at.
    """

    name = "point"  # for messages: "the obstacle task has no contexts"

    def __init__(self, *, num_basis: int = 8, num_steps: int = 100) -> None:
        self.dmp = DMP(2, num_basis)
        self.times = self.dmp.time_grid(check_count(num_steps, "num_steps", minimum=2))
        self.y0 = torch.zeros(2, dtype=torch.float64)
        self.goal = torch.tensor([1.0, 0.0], dtype=torch.float64)
        self.center = torch.tensor([0.5, 0.0], dtype=torch.float64)

    @property
    def num_params(self) -> int:
        """P = 2 × (K + 1): the length of θ."""
        return self.dmp.num_params

    def paths(self, theta) -> torch.Tensor:
        """The point's path (…, T, 2) for θ (…, P)."""
        return self.dmp.positions(theta, self.times, self.y0)

    def offset(self, theta) -> torch.Tensor:
        """y (…,) of the path at the obstacle's x (its point nearest x = 0.5): how far, and
        to which side, it passes the centre."""
        return self._offset(self.paths(theta))

    def _offset(self, paths: torch.Tensor) -> torch.Tensor:
        at = (paths[..., 0] - self.center[0]).abs().argmin(-1, keepdim=True)
        return paths[..., 1].gather(-1, at).squeeze(-1)

    def side(self, theta) -> torch.Tensor:
        """+1 where the path passes above the obstacle (its y at x = 0.5 > 0), −1 below."""
        y = self.offset(theta)
        return torch.where(y >= 0, 1.0, -1.0).to(y.dtype)

    def _miss(self, paths: torch.Tensor) -> torch.Tensor:
        """‖y(T) − g‖² (…,): how far the path ends from the goal."""
        return (paths[..., -1, :] - self.goal.to(paths)).pow(2).sum(-1)

    def _no_context(self, context) -> None:
        if context is not None:
            raise ValueError(f"the {self.name} task has no contexts: call it with theta alone")
