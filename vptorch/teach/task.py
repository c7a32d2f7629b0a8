"""What a task tells a teaching session: the :class:`TeachingTask` protocol, its errors.

A task (the letters, the arm, the obstacle) implements the protocol; the session
(:mod:`vptorch.teach.session`) is task-agnostic and only calls these members.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import torch

__all__ = ["SingleContext", "TeachingError", "TeachingTask"]


class TeachingError(ValueError):
    """A request the session refuses; ``field`` names the offending input (or ``None``)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class TeachingTask(Protocol):
    """What a task tells the session (see :mod:`vptorch.teach.letters`).

    Optional members, read with ``getattr``: ``correction_priors`` (the correction priors
    the page may choose, default ``("policy",)``), ``via_point_fields`` (names of extra
    request fields, e.g. an uncertain time or an orientation) with
    :meth:`check_via_point_fields` to validate them, and, for a mixture,
    ``correction_fallback`` = (π₀, λ): every via-point conditions the mixture with π₀ as one
    more component of weight λ (``MixturePolicy.condition(fallback=)``), kept only where it
    takes the weight, and ``max_components``, the cap on the components that a via-point at
    an uncertain time splits the mixture into.
    """

    name: str
    duration: float
    position_size: int  # entries of a via-point's position (2 for letters, 3 for the arm)
    prior: Any  # a DMPPolicy, or a MixturePolicy (the obstacle: corrections re-weigh it)
    contextual: bool

    def reward(self, theta, context=None):
        """Rewards (N,) of θ (N, P) (in contexts (N, F) if the task is contextual)."""

    def sample_contexts(self, n: int, generator: torch.Generator):
        """Context features (n, F) drawn with ``generator``; a task without contexts raises
        :class:`TeachingError`."""

    def context_features(self, context: dict | None):
        """The features (F,) of a context as the page sends it."""

    def models(self, given: Sequence[dict]) -> list:
        """The via-points (or via-point models) that the logged records ``given`` stand for."""

    def picture(self, policy, context: dict | None) -> dict:
        """What the page draws of ``policy`` (JSON-serialisable)."""

    def config(self) -> dict:
        """The task's settings (JSON): logged, and compared on replay."""

    def check_via_point_fields(self, request: dict) -> dict:
        """The validated ``via_point_fields`` of a request, as the record's extra entries
        (only called when the task has ``via_point_fields``); raises :class:`TeachingError`
        naming a bad field."""


class SingleContext:
    """A :class:`TeachingTask`'s context hooks for a task without contexts: both refuse."""

    name: str
    contextual = False

    def sample_contexts(self, n: int, generator: torch.Generator):
        """Refused: the task has no contexts."""
        raise TeachingError(f"the {self.name} task has no contexts", "context")

    def context_features(self, context):
        """Refused: the task has no contexts."""
        raise TeachingError(f"the {self.name} task has no contexts", "context")
