"""Input validators shared by the public entry points.

Errors are raised where data enters the library; the math inside trusts its inputs. Every
message names the argument and the expected shape or range.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch

__all__ = [
    "as_list",
    "as_size",
    "as_options",
    "as_task_rewards",
    "as_tensor",
    "check_count",
    "check_derivative",
    "check_finite",
    "check_fraction",
    "check_positive",
    "check_shape",
    "check_times",
    "is_finite",
]


def as_tensor(value, name: str, *, dtype=None, device=None) -> torch.Tensor:
    """Convert ``value`` to a floating tensor, keeping a tensor's device and dtype if given."""
    if isinstance(value, torch.Tensor):
        tensor = value
        if not (tensor.is_floating_point() or tensor.dtype in (torch.int32, torch.int64)):
            raise TypeError(f"{name} must be a real tensor, got dtype {tensor.dtype}")
        if dtype is not None or device is not None:
            tensor = tensor.to(dtype=dtype or tensor.dtype, device=device or tensor.device)
        if not tensor.is_floating_point():
            tensor = tensor.to(torch.get_default_dtype() if dtype is None else dtype)
        return tensor
    try:
        return torch.as_tensor(value, dtype=dtype or torch.float64, device=device)
    except OverflowError:  # a Python int beyond float range: 10**400
        raise ValueError(f"{name} must be finite, got a number beyond float range") from None
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(
            f"{name} must be a real number or array, got {type(value).__name__}"
        ) from err


def as_list(value, name: str, items: str) -> list:
    """``value`` (any iterable except a string) as a list, or a ``TypeError`` naming it.

    ``items`` says what the entries should be, for the message ("ViaPoint", "int").
    """
    if isinstance(value, list):
        return value
    if isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be a sequence of {items}, got a string")
    try:
        return list(value)
    except TypeError:
        raise TypeError(f"{name} must be a sequence of {items}, got "
                        f"{type(value).__name__}") from None


def as_options(value, name: str, valid=None) -> dict:
    """``value`` (a mapping, or ``None`` for none) as a new dict of keyword options.

    ``valid`` (a collection of names), if given, is what the options may be called: an
    unknown name is an error that lists them.
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise TypeError(f"{name} must be a dict of keyword options, got {type(value).__name__}")
    options = dict(value)
    if not all(isinstance(key, str) for key in options):
        raise TypeError(f"{name} must be a dict with str keys, got {list(options)!r}")
    unknown = sorted(set(options) - set(valid)) if valid is not None else []
    if unknown:
        raise ValueError(f"{name} has unknown options {unknown}; valid: {sorted(valid)}")
    return options


def as_size(value, name: str) -> torch.Size:
    """A sample or batch shape as a ``torch.Size`` of non-negative ints, or a clear error."""
    try:
        size = value if type(value) is torch.Size else torch.Size(value)
    except TypeError:
        raise TypeError(f"{name} must be a sequence of ints (a torch.Size), got "
                        f"{value!r}") from None
    if any(s < 0 for s in size):
        raise ValueError(f"{name} must have non-negative sizes, got {tuple(size)}")
    return size


def is_finite(tensor: torch.Tensor) -> bool:
    """Whether every entry of ``tensor`` is finite (``True`` for an empty tensor)."""
    if not tensor.numel():
        return True
    # A sum with a NaN or ±Inf term is not finite: one reduction, no temporary, about 2x
    # cheaper than isfinite().all() on the hot paths. Only an overflowing sum of finite
    # entries needs the exact test: x · 0 is 0 for finite x and NaN otherwise.
    values = tensor.detach() if tensor.requires_grad else tensor  # a view less, where it can
    return math.isfinite(values.sum().item()) or bool((values * 0).sum() == 0)


def check_finite(tensor: torch.Tensor, name: str) -> torch.Tensor:
    """Raise ``ValueError`` if ``tensor`` holds NaN or infinite entries."""
    if not is_finite(tensor):
        raise ValueError(f"{name} must be finite, got NaN or Inf entries")
    return tensor


def as_finite_tensor(value, name: str, *, dtype=None, device=None) -> torch.Tensor:
    """:func:`as_tensor`, then :func:`check_finite`: a real, finite tensor named ``name``."""
    return check_finite(as_tensor(value, name, dtype=dtype, device=device), name)


def call_unmodifying(fn, *inputs: torch.Tensor, call: str):
    """``fn(*inputs)``, refused (``ValueError``) if it modified an input in place.

    A task's episodes are fitted after it returns: one that clamps θ in place (``clamp_``)
    would have the update fit other episodes than those drawn, without a word. Torch's
    version counters tell, at no cost.
    """
    versions = [x._version for x in inputs]
    out = fn(*inputs)
    if any(x._version != v for x, v in zip(inputs, versions, strict=True)):
        raise ValueError(f"{call} modified its input in place (e.g. theta.clamp_); the "
                         "episodes must stay as drawn, to be fitted: work on a copy "
                         "(theta.clamp(...))")
    return out


def as_task_rewards(raw, theta: torch.Tensor, call: str) -> torch.Tensor:
    """A task's output for θ (N, P) as finite rewards (N,) of θ's dtype and device, or an
    error that names ``call`` (what was called, on what) and the expected shape.

    Shared by :class:`~vptorch.PolicySearch` and :class:`~vptorch.envs.EpisodicEnv`: an
    (N, 1) column is taken, a str or None is a ``TypeError``, another shape or a NaN a
    ``ValueError``.
    """
    n = theta.shape[0]
    try:
        rewards = torch.as_tensor(raw, dtype=theta.dtype, device=theta.device)
    except (TypeError, ValueError, RuntimeError) as err:  # None, a string, ...
        raise TypeError(f"{call} must return rewards of shape ({n},), got "
                        f"{type(raw).__name__}") from err
    if rewards.shape not in ((n,), (n, 1)):
        raise ValueError(f"{call} must return rewards of shape ({n},) for theta of shape "
                         f"{tuple(theta.shape)}, one per episode: shape ({n},), got "
                         f"{tuple(rewards.shape)}")
    rewards = rewards.reshape(n)
    if not bool(torch.isfinite(rewards).all()):
        raise ValueError(f"{call} returned non-finite rewards (the task's rewards must be "
                         "finite); penalise failed episodes with a finite reward instead")
    return rewards


def check_generator(generator, name: str = "generator"):
    """``generator`` if it is ``None`` or a ``torch.Generator``, else a ``TypeError``."""
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"{name} must be a torch.Generator or None, got "
                        f"{type(generator).__name__}")
    return generator


def check_count(value, name: str, minimum: int = 1) -> int:
    """``value`` as an ``int``, or a ``ValueError`` unless it is an integer >= ``minimum``.

    Integral values of any numeric type pass (3, 3.0, a NumPy or one-element torch integer);
    ``True``, 2.5, NaN and strings do not.
    """
    try:
        count = int(value)
    except (TypeError, ValueError, OverflowError):
        count = None
    if isinstance(value, bool) or count is None or bool(count != value) or count < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return count


def check_derivative(value, name: str = "derivative") -> int:
    """``value`` as an ``int`` in {0, 1, 2} (position, velocity, acceleration), else a
    ``ValueError``; ``True`` is not 1 here (it was taken as velocity)."""
    if isinstance(value, bool) or value not in (0, 1, 2):
        raise ValueError(f"{name} must be 0, 1 or 2, got {value!r}")
    return int(value)


def check_positive(value: float, name: str, *, allow_zero: bool = False) -> float:
    """Raise ``ValueError`` unless ``value`` is a finite (strictly) positive number.

    Strings and booleans are not numbers here, though ``float`` takes them: ``"0.5"`` from
    an unparsed config or ``True`` for a flag is a caller's mistake, not a bound of 0.5 or 1.
    """
    if isinstance(value, (str, bytes, bool)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    try:
        value = float(value)
    except OverflowError:  # a Python int beyond float range: not finite either
        value = math.inf
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}") from err
    ok = value >= 0 if allow_zero else value > 0
    if not (math.isfinite(value) and ok):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value}")
    return value


def check_fraction(value, name: str) -> float:
    """``value`` as a float, or an error unless it is a real number strictly in (0, 1)."""
    value = check_positive(value, name)
    if not value < 1:
        raise ValueError(f"{name} must be in (0, 1), got {value}")
    return value


def check_shape(tensor: torch.Tensor, name: str, expected: Sequence[int | str | None]) -> None:
    """Check the trailing dimensions of ``tensor``.

    ``expected`` lists the trailing sizes; ``None`` or a string (a symbol used in the message)
    accepts any size. Leading dimensions are batch dimensions and are not checked.
    """
    if tensor.dim() < len(expected):
        raise ValueError(
            f"{name} must have shape (..., {_fmt(expected)}), got {tuple(tensor.shape)}"
        )
    trailing = tensor.shape[tensor.dim() - len(expected) :]
    for size, want in zip(trailing, expected, strict=True):
        if isinstance(want, int) and size != want:
            raise ValueError(
                f"{name} must have shape (..., {_fmt(expected)}), got {tuple(tensor.shape)}"
            )


def check_times(times, name: str = "times", *, dtype=None, device=None,
                any_shape: bool = False) -> torch.Tensor:
    """Validate a 1-D grid of non-negative, finite times; return it as a tensor.

    ``any_shape``: times of any shape (…), as the DMP's phase and basis take them.
    """
    times = as_tensor(times, name, dtype=dtype, device=device)
    if not any_shape:
        if times.dim() == 0:
            times = times.reshape(1)
        if times.dim() != 1:
            raise ValueError(f"{name} must be a 1-D tensor of shape (T,), got "
                             f"{tuple(times.shape)}")
        if times.numel() == 0:
            raise ValueError(f"{name} must hold at least one time, got an empty tensor")
    check_finite(times, name)
    if bool((times < 0).any()):
        raise ValueError(f"{name} must be >= 0 (time since the movement's start)")
    return times


def _fmt(expected: Sequence[int | str | None]) -> str:
    return ", ".join("?" if e is None else str(e) for e in expected)


def check_state(state, kind: str, keys: Sequence[str]) -> dict:
    """``state``, a ``kind``.state_dict() with exactly ``keys`` (and ``"kind"``), else a
    :class:`TypeError` or :class:`ValueError` that names what is wrong."""
    if not isinstance(state, dict):
        raise TypeError(f"state must be the dict of {kind}.state_dict(), got "
                        f"{type(state).__name__}")
    found = state.get("kind", kind)
    if found != kind:
        raise ValueError(f"state is a {found}'s, not a {kind}'s: use {found}.from_state_dict")
    missing = [k for k in keys if k not in state]
    unknown = [k for k in state if k not in keys and k != "kind"]
    if missing or unknown:
        raise ValueError(f"state is not a {kind}.state_dict(): " + "; ".join(
            part for part in (f"it lacks {missing}" if missing else "",
                              f"it has unknown entries {unknown}" if unknown else "") if part))
    return state


def check_constant_feature(context: torch.Tensor) -> None:
    """Refuse a contextual policy's context Φ (…, F) whose last feature is not the constant 1.

    Conditioning (and a via-point's evidence) puts a fixed via-point's y*, the model
    (0 … 0 y*), and the start state's offset c_t into A's constant column: right only
    where Φ_F = 1 (elsewhere y* ended at Φ_F y*, a model at B Φ − (Φ_F − 1) c_t). A policy
    without contexts (F = 1) too: it stands at Φ = (1,) unless moved (``with_context``), and
    conditioning it at Φ = (2,) put its mean through twice the via-point. One read: for
    one policy's Φ (F,) as a list (0.3 µs), else one reduction (8 µs, a sync on a GPU).
    """
    if context.dim() == 1 and context.tolist()[-1] == 1:
        return
    last = context[..., -1]
    if bool((last != 1).any()):
        raise ValueError(
            "conditioning a policy needs its context's last feature to be the "
            f"constant 1; this policy's context has last feature {last.flatten()[:3].tolist()}"
            ": put the constant 1 last in Φ")


def check_sampled_contexts(phi: torch.Tensor, n: int, num_features: int) -> torch.Tensor:
    """Φ from a context sampler ``contexts(n, generator)``: of shape (n, F), finite, and with
    the constant 1 last (:func:`check_constant_feature`), else a ``ValueError`` naming it."""
    what = f"contexts({n}, generator)"
    if phi.shape != (n, num_features):
        raise ValueError(f"{what} must return features of shape ({n}, {num_features}), got "
                         f"{tuple(phi.shape)}")
    check_finite(phi, what)
    if bool((phi[:, -1] != 1).any()):  # the fit's intercept, fixed via-points' y*
        raise ValueError(f"{what} must return features whose last column is the constant 1, "
                         f"got {phi[:3, -1].tolist()}…")
    return phi
