r"""The letter-writing task as the teaching studio sees it (paper Sec. 4.2, Fig 7).

Coordinates are the target image's pixels (x right, y down), as in
:class:`~vptorch.envs.LetterTask`. The prior is the paper's (mean 0, variance 10⁵ on
weights, 500 on goals); rewards are the task's.

Contextual sessions (rotation θ in degrees, scales s_x, s_y) use contextual REPS and the
features Φ = (s_x cos θ, s_y cos θ, s_x sin θ, s_y sin θ, 1). A via-point shown in a context
becomes a via-point model B (2, 5), y* = B Φ:

- shown at one time in fewer than F = 5 distinct contexts, each shown point is taken to move
  with the word: with p = L(Φ)⁻¹ (y* − c) its place in the word's own frame (c the start,
  L(Φ) = [[Φ₁, −Φ₄], [Φ₃, Φ₂]]), B is the task's exact model of p
  (:meth:`~vptorch.envs.LetterTask.via_point_models`);
- shown at one time in F or more distinct contexts, the points define one model by least
  squares, y*_m ≈ B Φ_m (as :meth:`~vptorch.envs.LetterTask.fit_via_point_models`), which
  needs no assumption about how the point moves.
"""

from __future__ import annotations

import math
from collections import defaultdict

import torch

from .._checks import check_count
from ..corrections import PRIORS
from ..envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE, LetterTask
from ..envs.letters import context_features as letter_features
from ..policy import DMPPolicy
from ..viapoints import ViaPoint
from .requests import check_near_canvas, check_number, check_uncertain_time, rounded
from .task import TeachingError

__all__ = ["LetterTeaching"]

CANONICAL = {"rotation": 0.0, "scale_x": 1.0, "scale_y": 1.0}
DISPLAY_SEED = 20160509  # the page's sampled paths: the same samples for the same policy


class LetterTeaching:
    """What the teaching session needs of the letter task.

    Parameters
    ----------
    word, font, reward, contextual
        As :class:`~vptorch.envs.LetterTask`.
    display_steps : int
        Times at which the page draws the mean, the band and the samples.
    display_samples : int
        Sampled paths drawn by the page.
    """

    name = "letters"
    position_size = 2
    # A teacher who knows where but not when (issue #17): t* ~ N(time, time_std²) on the
    # movement, or uniform on time_window = [t0, t1].
    via_point_fields = ("time_std", "time_window")

    def __init__(self, word: str = "robot", *, font: str = "cursive", reward: str = "paper",
                 contextual: bool = False, display_steps: int = 150,
                 display_samples: int = 12) -> None:
        self.letters = LetterTask(word, font=font, reward=reward, contextual=contextual)
        self.word, self.font, self.reward_name = word, font, reward
        self.contextual = bool(contextual)
        dmp = self.letters.dmp
        self.duration = dmp.duration
        features = 5 if self.contextual else 1
        self.prior = DMPPolicy.from_prior(
            dmp, goal_variance=PAPER_GOAL_VARIANCE, weight_variance=PAPER_WEIGHT_VARIANCE,
            y0=self.letters.y0, num_features=features,
            context=self.context_features(CANONICAL) if self.contextual else None)
        self.times = dmp.time_grid(check_count(display_steps, "display_steps", minimum=2))
        self.display_samples = check_count(display_samples, "display_samples", minimum=0)

    # ------------------------------------------------------------------ the session's hooks
    def config(self) -> dict:
        """The word, font, reward and whether contextual (logged, compared on replay)."""
        return {"word": self.word, "font": self.font, "reward": self.reward_name,
                "contextual": self.contextual}

    def reward(self, theta, context=None):
        """The letter task's rewards (N,) of θ (N, P) in contexts (N, F) or none."""
        return self.letters(theta, context)

    def sample_contexts(self, n: int, generator: torch.Generator):
        """Context features (n, F) of random rotations and scalings of the word."""
        return self.letters.sample_contexts(n, generator)

    def context_features(self, context: dict | None) -> torch.Tensor:
        """Φ (5,) of ``{"rotation": degrees, "scale_x", "scale_y"}``; validates it."""
        if context is None:
            context = CANONICAL
        if not isinstance(context, dict) or set(context) != set(CANONICAL):
            raise TeachingError("context must be an object {rotation (degrees), scale_x, "
                                "scale_y}", "context")
        values = {}
        for key in CANONICAL:
            try:
                values[key] = check_number(context[key], f"context.{key}")
            except TeachingError as err:
                raise TeachingError(str(err), "context") from None
        if not -180 <= values["rotation"] <= 180:
            raise TeachingError("context.rotation must be in [-180, 180] degrees", "context")
        if not (0 < values["scale_x"] <= 10 and 0 < values["scale_y"] <= 10):
            raise TeachingError("context.scale_x and scale_y must be in (0, 10]", "context")
        return letter_features(math.radians(values["rotation"]), values["scale_x"],
                               values["scale_y"])

    @property
    def correction_priors(self) -> tuple[str, ...]:
        """The correction priors the session may switch to (the deformation needs one
        context)."""
        return PRIORS[:2] if self.contextual else PRIORS

    def check_via_point_fields(self, request: dict) -> dict:
        """Validate an uncertain time (``time_std`` or ``time_window``): the record's extras.

        Also refuses a position far off the canvas (:func:`check_near_canvas`; ten canvas
        sizes, as contexts scale the word up to 10×).
        """
        check_near_canvas(request, self.letters.width, self.letters.height)
        if self.contextual and ("time_std" in request or "time_window" in request):
            field = "time_std" if "time_std" in request else "time_window"
            raise TeachingError(f"{field}: an uncertain time is for single-context sessions "
                                "(a contextual via-point's models are grouped by its time)",
                                field)
        return check_uncertain_time(request, self.duration)

    def models(self, given) -> list[ViaPoint]:
        """The via-points (or via-point models) that the given records stand for."""
        if not self.contextual:
            return [ViaPoint(g["time"], g["position"], g["variance"], dofs=g.get("dofs"),
                             time_std=g.get("time_std"),
                             time_window=None if "time_window" not in g else
                             tuple(g["time_window"]))
                    for g in given]
        by_time = defaultdict(list)
        for g in given:
            by_time[g["time"]].append(g)
        models = []
        for t, group in by_time.items():
            if any("dofs" in g for g in group):
                raise TeachingError("contextual via-points observe both coordinates (no "
                                    "dofs)", "dofs")
            phis = torch.stack([self.context_features(g["context"]) for g in group])
            shown = torch.tensor([g["position"] for g in group], dtype=torch.float64)
            variance = min(g["variance"] for g in group)
            distinct = torch.unique(phis.round(decimals=12), dim=0).shape[0]
            if distinct >= phis.shape[1]:
                B = torch.linalg.lstsq(phis, shown, driver="gelsd").solution.T  # (2, 5)
                models.append(ViaPoint(t, B, variance))
            else:
                for g, phi, y in zip(group, phis, shown, strict=True):
                    models.append(ViaPoint(t, self.letters.point_model(y, phi),
                                           g["variance"]))
        return models

    def picture(self, policy, context: dict | None) -> dict:
        """The mean path, its per-time standard deviations, sampled paths, the word."""
        phi = self.context_features(context) if self.contextual else None
        at = policy.with_context(phi) if phi is not None else policy
        mean, covariance = at.trajectory_moments(self.times)
        std = covariance.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()
        generator = torch.Generator().manual_seed(DISPLAY_SEED)
        samples = at.sample_trajectories(self.times, (self.display_samples,),
                                         generator=generator)
        strokes = [self.letters.transform(self.letters.to_pixels(s), phi) if phi is not None
                   else self.letters.to_pixels(s) for s in self.letters.strokes]
        return {
            "times": self.times.tolist(),
            "mean": rounded(mean, 4),  # pixels to 1e-4
            "std": rounded(std, 4),
            "samples": rounded(samples, 4),
            "strokes": [rounded(s, 4) for s in strokes],
            "canvas": {"width": self.letters.width, "height": self.letters.height},
        }

