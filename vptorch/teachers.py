"""Teachers: who gives via-point corrections between policy-search iterations (Algorithm 1).

A teacher is anything with ``correct(policy, iteration) -> list[ViaPoint]``, called once after
each iteration with the current policy; the corrections it returns condition that policy.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol, runtime_checkable

import torch

from ._checks import (
    as_finite_tensor,
    as_list,
    check_count,
    check_positive,
    check_times,
)
from ._fingerprint import describe
from .mixture import MixturePolicy
from .timing import time_grid
from .viapoints import ViaPoint, is_via_point, observation_model

__all__ = ["ScheduledTeacher", "SimulatedTeacher", "Teacher"]


@runtime_checkable
class Teacher(Protocol):
    """Gives corrections after an iteration: ``correct(policy, iteration) -> list[ViaPoint]``."""

    def correct(self, policy, iteration: int) -> list[ViaPoint]:
        """Via-points for ``policy`` after ``iteration`` (the empty list: nothing to say)."""
        ...


class ScheduledTeacher:
    """Gives fixed via-points after given iterations: the paper's late via-points (Figs 5–6).

    Parameters
    ----------
    schedule : mapping of int to sequence of ViaPoint or CartesianViaPoint
        ``{k: via_points}`` gives ``via_points`` after iteration k (1-based, as Algorithm 1).
    """

    def __init__(self, schedule: Mapping[int, Sequence[ViaPoint]]) -> None:
        if not isinstance(schedule, Mapping):
            raise TypeError(f"schedule must be a mapping {{iteration: [ViaPoint, ...]}}, got "
                            f"{type(schedule).__name__}")
        self.schedule = {}
        for k, vias in schedule.items():
            k = check_count(k, "schedule's iterations (its keys)")
            vias = as_list(vias, f"schedule[{k}]", "ViaPoint or CartesianViaPoint")
            if not all(map(is_via_point, vias)):
                raise TypeError(f"schedule[{k}] must be a sequence of ViaPoint or "
                                "CartesianViaPoint")
            self.schedule[k] = vias

    def check(self, policy) -> None:
        """A ``ValueError`` now for a scheduled via-point that could not condition ``policy``.

        :class:`~vptorch.PolicySearch` calls it when it is built: such a via-point would
        otherwise fail only when its iteration comes, after every iteration before it.
        Via-points are checked against ``policy``'s DMP, start state and context features as
        conditioning checks them (an uncertain time's support too); Cartesian ones for their
        time and the arm's joint count.
        """
        first = policy.components[0] if isinstance(policy, MixturePolicy) else policy
        dmp = first.dmp
        for k, vias in sorted(self.schedule.items()):
            for i, via in enumerate(vias):
                name = f"schedule[{k}][{i}]"
                if not isinstance(via, ViaPoint):  # Cartesian: its arm and time
                    joints = via.kinematics.num_joints
                    if joints != dmp.num_dofs:
                        raise ValueError(f"{name} is a Cartesian via-point of an arm with "
                                         f"{joints} joints, but the DMP has D = {dmp.num_dofs}")
                    if via.time > dmp.duration:
                        raise ValueError(f"{name}.time = {via.time} is outside the movement "
                                         f"[0, {dmp.duration}]")
                    continue
                try:
                    observation_model(dmp, [via], first.y0, first.yd0,
                                      num_features=first.num_features)
                    if via.has_uncertain_time:
                        time_grid(via, dmp.duration)
                except ValueError as err:  # its messages name the via-point via_points[0]
                    message = str(err)
                    raise ValueError(message.replace("via_points[0]", name, 1)
                                     if "via_points[0]" in message else f"{name}: {message}"
                                     ) from None

    def correct(self, policy, iteration: int) -> list[ViaPoint]:
        """The via-points scheduled for ``iteration`` (none if it is not in the schedule)."""
        return self.schedule.get(int(iteration), [])

    def options(self) -> dict:
        """The schedule, JSON-comparable (a checkpoint's fingerprint holds it)."""
        return {"schedule": {str(k): [describe(v) for v in vias]
                             for k, vias in sorted(self.schedule.items())}}


class SimulatedTeacher:
    """Stops the mean trajectory where it strays most from a reference path and corrects it.

    Algorithm 1, lines 8–13, without a human: execute the mean trajectory, stop at the time
    t* of the largest deviation from ``reference``, give the reference point there as y*,
    condition, execute again — while the deviation exceeds ``threshold``, at most
    ``max_corrections`` times per iteration. A watched t = 0 is never t*: no θ moves the
    start.

    Parameters
    ----------
    times : tensor (T,)
        Where the teacher watches the movement.
    reference : tensor (T, D)
        The path the teacher has in mind, at ``times``.
    variance : float
        σ_y of the corrections.
    threshold : float
        Deviations at or below this (Euclidean, in the DMP's units) are accepted.
    max_corrections : int
        Per iteration.
    every : int
        Correct only after every ``every``-th iteration.
    """

    def __init__(self, times, reference, *, variance: float, threshold: float,
                 max_corrections: int = 1, every: int = 1) -> None:
        self.times = check_times(times)
        reference = as_finite_tensor(reference, "reference")
        if reference.dim() != 2 or reference.shape[0] != self.times.shape[0]:
            raise ValueError(f"reference must have shape ({self.times.shape[0]}, D), got "
                             f"{tuple(reference.shape)}")
        self.reference = reference
        self.variance = check_positive(variance, "variance")
        self.threshold = check_positive(threshold, "threshold", allow_zero=True)
        self.max_corrections = check_count(max_corrections, "max_corrections")
        self.every = check_count(every, "every")

    def options(self) -> dict:
        """The teacher's settings, JSON-comparable (a checkpoint's fingerprint holds them)."""
        return describe(self)

    def check(self, policy) -> None:
        """A ``ValueError`` now if this teacher cannot watch ``policy``: a ``reference`` of
        another DoF count (it failed in torch's broadcasting at the first correction), or
        watched ``times`` beyond the movement (a correction there cannot condition it).

        :class:`~vptorch.PolicySearch` calls it when it is built, and :meth:`correct` on
        every call.
        """
        dmp = policy.dmp  # a mixture's components share it
        if self.reference.shape[1] != dmp.num_dofs:
            raise ValueError(f"reference has {self.reference.shape[1]} DoFs (shape "
                             f"{tuple(self.reference.shape)}), but the policy's DMP has "
                             f"D = {dmp.num_dofs}")
        last = float(self.times.max())
        if last > dmp.duration * (1 + 1e-12):
            raise ValueError(f"times reach {last} s, beyond the movement [0, {dmp.duration}]: "
                             "a correction there could not condition the policy")

    def deviation(self, policy) -> torch.Tensor:
        """Distance of the mean trajectory from the reference at each watched time, (T,).

        A :class:`~vptorch.MixturePolicy` is watched through its heaviest component's mean,
        the movement it executes (as its search's reward of the mean): the mixture's own
        mean trajectory averages the solutions.
        """
        if isinstance(policy, MixturePolicy):
            policy = policy.components[policy.heaviest]
        mean = policy.mean_trajectory(self.times.to(policy.loc))
        if mean.dim() > 2:  # a batch of contexts: watch the first one
            mean = mean.reshape(-1, *mean.shape[-2:])[0]
        return (mean - self.reference.to(mean)).norm(dim=-1)

    def correct(self, policy, iteration: int) -> list[ViaPoint]:
        """Every ``every``-th iteration: up to ``max_corrections`` reference points where the
        mean strays most, each while the deviation exceeds ``threshold``."""
        if iteration % self.every:
            return []
        self.check(policy)
        # At t = 0 the movement is at its start state whatever θ: a correction there moves
        # nothing, and the teacher stayed on it (each of max_corrections the same no-op, and
        # a warning each time) while the path strayed elsewhere. It is watched, not taught.
        movable = self.times > 0
        corrections = []
        for _ in range(self.max_corrections):
            deviation = self.deviation(policy)  # on the policy's device
            deviation = torch.where(movable.to(deviation.device), deviation, 0.0)
            worst = int(deviation.argmax())
            if float(deviation[worst]) <= self.threshold:
                break
            via = ViaPoint(float(self.times[worst]), self.reference[worst], self.variance)
            corrections.append(via)
            policy = policy.condition([via])  # execute the corrected mean again
        return corrections
