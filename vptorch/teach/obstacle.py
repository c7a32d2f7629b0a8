r"""Two solutions around an obstacle as the teaching studio sees it: a mixture a teacher steers.

The task is :class:`~vptorch.envs.ObstacleTask` (a 2-D point passes a disc above or below),
or with ``gaps=True`` :class:`~vptorch.envs.GapsTask` (it passes a wall through one of two
gaps), and the policy a :class:`~vptorch.MixturePolicy`, learnt by
:class:`~vptorch.methods.MixtureREPS` (each component a REPS of its own), as in
``train/multimodal.py``. A via-point conditions every component and re-weighs it by how well
it explains the point (its marginal likelihood), so dragging a point of one solution's path
says "this one": the weight moves to the components that pass there.

Coordinates are the page's pixels (x right, y down): task units scaled by ``PIXELS`` per
unit, with the task's window x ∈ [-0.25, 1.25], y ∈ [-0.6, 0.6] on a 600 × 480 canvas.
Variances come in px² and are converted to the task's units².
"""

from __future__ import annotations

import math

import torch

from .._checks import check_count, check_fraction
from ..envs.gaps import GapsTask
from ..envs.obstacle import ObstacleTask
from ..mixture import MixturePolicy
from ..policy import DMPPolicy
from ..viapoints import ViaPoint
from .requests import check_near_canvas, check_uncertain_time, rounded
from .task import SingleContext

__all__ = ["ObstacleTeaching"]

PIXELS = 400.0  # page pixels per task unit
ORIGIN = (-0.25, 0.6)  # the task point at the page's top-left corner
CANVAS = {"width": 600, "height": 480}
DISPLAY_SEED = 20160509


class ObstacleTeaching(SingleContext):
    """What the teaching session needs of the obstacle task and its mixture policy.

    Parameters
    ----------
    components : int
        K, the mixture's components, started at samples of the prior (the seed below) with
        the prior's covariance: every one near the straight line, into the disc.
    seed : int
        Seeds the components' starting means.
    fallback_weight : float, optional
        λ in (0, 1): the teacher may mean a solution no component has. Every via-point then
        conditions the mixture with the prior the components started from as one more
        component of weight λ, which takes the weight only when no component explains the
        point (``correction_fallback``; as ``train/multimodal.py``'s ``*_fallback``).
    gaps : bool
        The wall with two gaps instead of the disc, with ``train/multimodal.py --task gaps``'s
        wider prior (weight variance 6400, against the disc's 400).
    display_steps, display_samples : int
        Times at which the page draws the paths; sampled paths drawn.
    """

    name = "obstacle"
    position_size = 2
    correction_priors = ("policy",)  # a mixture's corrections re-weigh its components
    # "Over here, at about this time": an uncertain time splits every component into one
    # per time node, merged to at most max_components (2 per component).
    via_point_fields = ("time_std", "time_window")

    def __init__(self, *, components: int = 4, seed: int = 0,
                 fallback_weight: float | None = None, gaps: bool = False,
                 display_steps: int = 100, display_samples: int = 12) -> None:
        components = check_count(components, "components")
        self.fallback_weight = None if fallback_weight is None else check_fraction(
            fallback_weight, "fallback_weight")
        if not isinstance(gaps, bool):
            raise TypeError(f"gaps must be True or False, got {gaps!r}")
        self.task: GapsTask | ObstacleTask = GapsTask() if gaps else ObstacleTask()
        self.num_components, self.seed = components, check_count(seed, "seed", minimum=0)
        dmp = self.task.dmp
        self.duration = dmp.duration
        # train/multimodal.py's prior and starts.
        self.start = DMPPolicy.from_prior(dmp, goal_variance=0.01,
                                          weight_variance=6400.0 if gaps else 400.0,
                                          y0=self.task.y0, goal_mean=[1.0, 0.0])
        self.prior = MixturePolicy.around_samples(
            self.start, components, generator=torch.Generator().manual_seed(50_000 + self.seed))
        self.correction_fallback = None if self.fallback_weight is None else (
            self.start, self.fallback_weight)
        self.max_components = 2 * components
        self.times = dmp.time_grid(check_count(display_steps, "display_steps", minimum=2))
        self.display_samples = check_count(display_samples, "display_samples", minimum=0)

    # ------------------------------------------------------------------ the session's hooks
    def config(self) -> dict:
        """The components, their seed and the task's disc or gaps (logged, compared on
        replay)."""
        config: dict = {"components": self.num_components, "seed": self.seed}
        task = self.task
        if isinstance(task, GapsTask):
            config |= {"obstacle": "gaps", "gaps": [list(g) for g in task.gaps]}
        else:  # as the logs before the gaps have it
            config |= {"radius": task.radius, "center": task.center.tolist()}
        if self.fallback_weight is not None:  # only when set: older logs replay as before
            config["fallback_weight"] = self.fallback_weight
        return config

    def reward(self, theta, context=None):
        """The obstacle task's rewards (N,) of θ (N, P)."""
        return self.task(theta)

    def check_via_point_fields(self, request: dict) -> dict:
        """Validate an uncertain time (``time_std`` or ``time_window``), and refuse a position
        beyond ten canvas sizes (:func:`check_near_canvas`: such a path would overflow the
        reward to −inf and stop learning)."""
        check_near_canvas(request, CANVAS["width"], CANVAS["height"])
        return check_uncertain_time(request, self.duration)

    def models(self, given) -> list[ViaPoint]:
        """The via-points the given records (page pixels, px²) stand for, in task units."""
        out = []
        for g in given:
            dofs = g.get("dofs") or [0, 1]
            position = [ORIGIN[0] + value / PIXELS if j == 0 else ORIGIN[1] - value / PIXELS
                        for value, j in zip(g["position"], dofs, strict=True)]
            out.append(ViaPoint(g["time"], position, g["variance"] / PIXELS**2,
                                dofs=g.get("dofs"), time_std=g.get("time_std"),
                                time_window=None if "time_window" not in g else
                                tuple(g["time_window"])))
        return out

    def picture(self, policy: MixturePolicy, context=None) -> dict:
        """Every component's mean path, per-axis std and weight; sampled paths; the disc.

        ``mean`` and ``std`` are the heaviest component's (what a single-policy page draws).
        """
        means, covariances = policy.component_trajectory_moments(self.times)
        stds = covariances.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt() * PIXELS
        means = self.to_pixels(means)
        weights = policy.weights
        heaviest = policy.heaviest
        generator = torch.Generator().manual_seed(DISPLAY_SEED)
        samples = self.task.dmp.positions(
            policy.sample((self.display_samples,), generator=generator), self.times,
            self.task.y0)
        goal = self.task.goal
        picture = {
            "times": self.times.tolist(),
            "mean": rounded(means[heaviest], 4),
            "std": rounded(stds[heaviest], 4),
            "components": [{"mean": rounded(m, 4), "std": rounded(s, 4),
                            "weight": round(float(w), 6)}
                           for m, s, w in zip(means, stds, weights, strict=True)],
            "samples": rounded(self.to_pixels(samples), 4),
            # The obstacle and a cross at the goal, drawn as the letters' strokes.
            "strokes": [rounded(self.to_pixels(line), 4) for line in self._obstacle()] + [
                rounded(self.to_pixels(goal + torch.tensor(
                    [[-0.03, 0.0], [0.03, 0.0]], dtype=torch.float64)), 4),
                rounded(self.to_pixels(goal + torch.tensor(
                    [[0.0, -0.03], [0.0, 0.03]], dtype=torch.float64)), 4)],
            "canvas": dict(CANVAS),
        }
        if isinstance(self.task, GapsTask):  # the page says "the disc and the goal" unless told
            picture["target_label"] = "the wall and the goal"
        return picture

    def _obstacle(self) -> list[torch.Tensor]:
        """The disc's outline, or the wall's three pieces (its gaps left open), in task units."""
        task = self.task
        if not isinstance(task, GapsTask):
            angles = torch.linspace(0.0, 2 * math.pi, 65, dtype=torch.float64)
            return [task.center + task.radius * torch.stack([angles.cos(), angles.sin()], -1)]
        x, bottom, top = float(task.center[0]), ORIGIN[1] - CANVAS["height"] / PIXELS, ORIGIN[1]
        return [torch.tensor([[x, low], [x, high]], dtype=torch.float64)
                for low, high in task.wall_pieces(task.gaps, bottom, top)]

    @staticmethod
    def to_pixels(points: torch.Tensor) -> torch.Tensor:
        """Task points (…, 2) as page pixels (x right, y down)."""
        x = (points[..., 0] - ORIGIN[0]) * PIXELS
        y = (ORIGIN[1] - points[..., 1]) * PIXELS
        return torch.stack([x, y], -1)
