r"""A task with two narrow solutions: a 2-D point passes a wall through one of two gaps.

The point is driven by a 2-D DMP from the start (0, 0) to the goal (1, 0) in one second; a
wall stands across x = 0.5 with two gaps of half-width h centred at y = ±a. Passing through
the upper or the lower gap is equally good; the wall between them blocks their average, the
straight line. With y_w the path's y where it crosses x = 0.5 and d how far y_w lies outside
the nearer gap (0 inside it), the reward is

.. math::

    R(θ) = -\big(w_g \|y(T) - g\|^2 + w_w (d / h)^2\big), \qquad
    d = \max\big(0,\; \big||y_w| - a\big| - h\big)

(smooth, no plateau outside the gaps). Unlike the disc of :mod:`.obstacle`, whose good set is
everything off it, the good set here is two narrow bands. A search whose exploration is held
wider than the gaps' spacing then has a stable fixed point between them: the weighted mean of
episodes through both gaps lies between them. This is where a single Gaussian averages the
two solutions into a bad one (docs/results.md).

Rewards are in θ's dtype.
"""

from __future__ import annotations

import torch

from .._checks import check_positive
from .point import PointTask

__all__ = ["GapsTask"]


class GapsTask(PointTask):
    """Rewards of DMP parameters θ (N, P) for passing a wall through one of two gaps.

    Parameters
    ----------
    gap_offset : float
        a > 0: the gaps are centred at y = ±a on the wall at x = 0.5.
    half_width : float
        h, with 0 < h < a: the gaps do not touch.
    goal_weight, wall_weight : float
        w_g and w_w of the reward.
    num_basis : int
        Weights per DoF.
    num_steps : int
        Points of the path the reward looks at.
    """

    name = "gaps"

    def __init__(self, *, gap_offset: float = 0.1, half_width: float = 0.02,
                 goal_weight: float = 100.0, wall_weight: float = 10.0, num_basis: int = 8,
                 num_steps: int = 100) -> None:
        self.gap_offset = check_positive(gap_offset, "gap_offset")
        self.half_width = check_positive(half_width, "half_width")
        if not self.half_width < self.gap_offset:
            raise ValueError(f"half_width must be < gap_offset = {gap_offset} (two gaps that "
                             f"do not touch), got {half_width}")
        self.goal_weight = check_positive(goal_weight, "goal_weight")
        self.wall_weight = check_positive(wall_weight, "wall_weight")
        super().__init__(num_basis=num_basis, num_steps=num_steps)

    @property
    def gaps(self) -> list[tuple[float, float]]:
        """The gaps' [low, high] in y, upper first."""
        a, h = self.gap_offset, self.half_width
        return [(a - h, a + h), (-a - h, -a + h)]

    def geometry(self) -> dict:
        """The wall's x and its gaps, as JSON numbers: what a stored run's figure draws."""
        return {"wall": float(self.center[0]), "gaps": self.gaps}

    @staticmethod
    def wall_pieces(gaps, bottom: float, top: float) -> list[tuple[float, float]]:
        """The wall's solid pieces [low, high] in y from ``bottom`` to ``top``, bottom first,
        around ``gaps`` as :attr:`gaps` gives them (upper first): what a figure draws. Static,
        so that a stored run's gaps draw without the task."""
        (upper_low, upper_high), (lower_low, lower_high) = gaps
        return [(bottom, lower_low), (lower_high, upper_low), (upper_high, top)]

    def __call__(self, theta, context=None) -> torch.Tensor:
        """Rewards (N,) of θ (N, P)."""
        self._no_context(context)
        paths = self.paths(theta)
        outside = ((self._offset(paths).abs() - self.gap_offset).abs()
                   - self.half_width).clamp_min(0)
        return -(self.goal_weight * self._miss(paths)
                 + self.wall_weight * (outside / self.half_width).pow(2))
