"""torchrl, imported without its process-wide side effect (private).

Importing ``torchrl.data`` (and so ``torchrl.envs`` and ``torchrl.objectives``) runs
``torch.distributions.Distribution.set_default_validate_args(False)`` (torchrl 0.15,
``modules/distributions/continuous.py``: it builds its distributions faster). vptorch loads
torchrl lazily, on first use of a loss module, the env or an actor's spec: without this
guard, ``from vptorch.objectives import REPSLoss`` would make every ``torch.distributions``
object of the user's program skip its checks (``Normal(0., -1.)`` no longer raising), a side
effect nobody asked for. The guard restores the default it found; a program that imports
torchrl itself gets torchrl's setting, as it would without vptorch.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def keeping_validate_args() -> Iterator[None]:
    """Run the block (a first import of torchrl), then restore torch.distributions'
    ``validate_args`` default to what it was before."""
    distribution = torch.distributions.Distribution
    before = distribution._validate_args  # torch's default has a setter but no getter
    try:
        yield
    finally:
        distribution.set_default_validate_args(before)
