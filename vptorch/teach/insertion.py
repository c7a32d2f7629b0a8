r"""The peg-insertion task as the teaching studio sees it (paper Sec. 4.1, Fig 1b).

Coordinates are the arm's base frame in metres (z up). A teacher's via-point is where the
peg's tip must pass at a time, optionally with an orientation: a
:class:`~vptorch.kinematics.CartesianViaPoint`, conditioned through the Jacobian. Requests
are the letters studio's ``{"time", "position" (3), "variance" (m²)}`` plus, for a pose,
``"orientation"``, a unit quaternion (w, x, y, z), and ``"orientation_variance"`` (rad²,
default 1e-2). The prior and the reward are ``train/insertion.py``'s (REPS over
``mujoco.rollout``).

The picture (:meth:`InsertionTeaching.picture`) is the tip's mean path and per-axis standard
deviations from :meth:`~vptorch.kinematics.ArmKinematics.tip_moments` (``"tip_mean"``,
``"tip_std"`` per time), a few sampled tip paths and the joint angles of the mean along the
path (for the arm's pose at the time slider).
"""

from __future__ import annotations

import math

import torch

from .._checks import check_count
from ..corrections import PRIORS
from ..envs.insertion import GOAL_VARIANCE, WEIGHT_VARIANCE, InsertionTask
from ..kinematics import CartesianViaPoint
from ..policy import DMPPolicy
from .requests import check_number, rounded
from .task import SingleContext, TeachingError

__all__ = ["InsertionTeaching"]

DISPLAY_SEED = 20160509


class InsertionTeaching(SingleContext):
    """What the teaching session needs of the insertion task.

    Parameters
    ----------
    threads : int
        MuJoCo roll-out threads.
    display_steps : int
        Times at which the scene draws the mean path, the tube and the samples.
    display_samples : int
        Sampled tip paths drawn.
    """

    name = "insertion"
    position_size = 3
    via_point_fields = ("orientation", "orientation_variance")
    # Every correction prior: the Cartesian via-points enter them linearised at the mean.
    correction_priors = PRIORS

    def __init__(self, *, threads: int = 2, display_steps: int = 60,
                 display_samples: int = 6) -> None:
        self.task = InsertionTask(threads=threads)
        self.kinematics = self.task.kinematics
        dmp = self.task.dmp
        self.duration = dmp.duration
        self.prior = DMPPolicy.from_prior(dmp, goal_variance=GOAL_VARIANCE,
                                          weight_variance=WEIGHT_VARIANCE, y0=self.task.y0)
        self.times = dmp.time_grid(check_count(display_steps, "display_steps", minimum=2))
        self.display_samples = check_count(display_samples, "display_samples", minimum=0)

    # ------------------------------------------------------------------ the session's hooks
    def config(self) -> dict:
        """The box, duration and prior's variances (logged, compared on replay)."""
        return {"box": list(map(float, self.task.box.center)), "duration": self.duration,
                "goal_variance": GOAL_VARIANCE, "weight_variance": WEIGHT_VARIANCE}

    def reward(self, theta, context=None):
        """The insertion task's rewards (N,) of θ (N, 49)."""
        return self.task(theta)

    def check_via_point_fields(self, request: dict) -> dict:
        """Validate the pose fields of a request: the record's extra entries."""
        if "dofs" in request:
            raise TeachingError("a Cartesian via-point has no dofs (it observes the tip)",
                                "dofs")
        out: dict = {}
        if "orientation" in request and request["orientation"] is not None:
            q = request["orientation"]
            if not isinstance(q, list) or len(q) != 4:
                raise TeachingError("orientation must be a unit quaternion [w, x, y, z]",
                                    "orientation")
            q = [check_number(x, "orientation") for x in q]
            norm = math.sqrt(sum(x * x for x in q))
            if abs(norm - 1.0) > 1e-3:
                raise TeachingError(f"orientation must have norm 1, got {norm:.4g}",
                                    "orientation")
            out["orientation"] = [x / norm for x in q]
            variance = check_number(request.get("orientation_variance", 1e-2),
                                    "orientation_variance")
            if variance <= 0:
                raise TeachingError("orientation_variance must be > 0 (rad²)",
                                    "orientation_variance")
            out["orientation_variance"] = variance
        elif "orientation_variance" in request:
            raise TeachingError("orientation_variance needs an orientation",
                                "orientation_variance")
        return out

    def models(self, given) -> list[CartesianViaPoint]:
        """The Cartesian via-points that the given records stand for."""
        return [CartesianViaPoint(g["time"], g["position"], g["variance"], self.kinematics,
                                  orientation=g.get("orientation"),
                                  orientation_variance=g.get("orientation_variance"))
                for g in given]

    def picture(self, policy, context=None) -> dict:
        """The tip's mean path with per-axis std, sampled tip paths, the mean's joints."""
        mean, covariance = self.kinematics.tip_moments(policy, self.times)
        std = covariance.diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()
        generator = torch.Generator().manual_seed(DISPLAY_SEED)
        joints = policy.sample_trajectories(self.times, (self.display_samples,),
                                            generator=generator)
        samples, _ = self.kinematics.forward(joints)
        return {
            "times": self.times.tolist(),
            "tip_mean": rounded(mean, 6),  # micrometres (and microradians)
            "tip_std": rounded(std, 6),
            "tip_samples": rounded(samples, 6),
            "joints": rounded(policy.mean_trajectory(self.times), 6),
            "goal": self.task.goal.tolist(),
        }

    def mean_rollout(self, policy) -> torch.Tensor:
        """The simulated joint angles (steps, 7) of the mean policy: what the arm really does."""
        return self.task.joint_paths(policy.mean[None])[0]

