r"""A task with two solutions: a 2-D point passes a disc obstacle on the left or on the right.

The point is driven by a 2-D DMP from the start (0, 0) to the goal (1, 0) in one second; a
disc of radius r sits at (0.5, 0), right on the straight line. Passing it above (y > 0, the
"left" of the direction of travel) or below (the "right") are equally good, and their
average, the straight line, collides. Reward (smooth, no plateau):

.. math::

    R(θ) = -\big(w_g \|y(T) - g\|^2 + w_c \tfrac1T \sum_t \max(0,\, r - \|y(t) - c\|)^2 / r^2\big)

A mixture (:class:`~vptorch.MixturePolicy`) can keep both solutions, and a via-point picks
one. A single Gaussian cannot hold both: searched with REPS, PI^BB or CMA-ES it commits to one
side (it does not average them onto the disc, as measured in docs/results.md).

Rewards are in θ's dtype; paths beyond about 1e154 overflow it, and their reward is −inf
(which :class:`~vptorch.PolicySearch` refuses by name).
"""

from __future__ import annotations

import torch

from .._checks import check_positive
from .point import PointTask

__all__ = ["ObstacleTask"]


class ObstacleTask(PointTask):
    """Rewards of DMP parameters θ (N, P) for passing a disc obstacle.

    Parameters
    ----------
    num_basis : int
        Weights per DoF.
    radius : float
        The obstacle's radius.
    goal_weight, collision_weight : float
        w_g and w_c of the reward.
    num_steps : int
        Points of the path the reward looks at.
    """

    name = "obstacle"

    def __init__(self, *, num_basis: int = 8, radius: float = 0.2, goal_weight: float = 100.0,
                 collision_weight: float = 1000.0, num_steps: int = 100) -> None:
        self.radius = check_positive(radius, "radius")
        self.goal_weight = check_positive(goal_weight, "goal_weight")
        self.collision_weight = check_positive(collision_weight, "collision_weight")
        super().__init__(num_basis=num_basis, num_steps=num_steps)

    def geometry(self) -> dict:
        """The disc's centre and radius, as JSON numbers: what a stored run's figure draws."""
        return {"center": self.center.tolist(), "radius": self.radius}

    def __call__(self, theta, context=None) -> torch.Tensor:
        """Rewards (N,) of θ (N, P)."""
        self._no_context(context)
        paths = self.paths(theta)
        depth = (self.radius - (paths - self.center.to(paths)).norm(dim=-1)).clamp_min(0)
        collision = (depth / self.radius).pow(2).mean(-1)
        return -(self.goal_weight * self._miss(paths) + self.collision_weight * collision)
