r"""Soft via-points and exact Gaussian conditioning on them (Eqs. 17–21, 25–28).

A via-point (t*, y*, σ_y) is the likelihood N(y*; M_{t*} θ + c_{t*}, σ_y I) (Eq. 25). A fixed
point is the via-point model B = (0 … 0 y*), a contextual one predicts y* = B Φ. Stacking R
observed rows H (R, P), offsets c (R,), targets B (R, F) and noise variances S = diag(σ), the
posterior of the prior N(A Φ, Σ) is N(A_H Φ, Σ_H) for every context Φ:

.. math::

    Σ_H = Σ - Σ Hᵀ (S + H Σ Hᵀ)^{-1} H Σ                                   \quad (20)
    A_H = Σ_H (Hᵀ S^{-1} (B - c e_Fᵀ) + Σ^{-1} A)                            \quad (26)–(28)

Implementation, square-root information form: with Σ = L Lᵀ and G = S^{-1/2} H L,
Σ_H = L (I + GᵀG)^{-1} Lᵀ. A QL factorisation [I; G] = Q L_q gives I + GᵀG = L_qᵀ L_q, so
L_H = L L_q^{-1} is the posterior's Cholesky factor directly (lower triangular, positive
diagonal, Σ_H = L_H L_Hᵀ positive definite by construction) and
A_H = A + L_H L_q^{-ᵀ} Gᵀ S^{-1/2} (B - c e_Fᵀ - H A). The whitened innovation rides along as
F extra columns of the same QR (a square-root information filter), so the mean costs one
matrix product more. Only triangular solves and one QR; no matrix is inverted, and nothing
squares the condition number, which is what keeps tiny σ_y and thousands of via-points finite
and positive definite. Near-exact via-points that pin some directions of θ but not all (a
signal-to-noise ratio (H Σ Hᵀ)_rr / σ_r beyond 1e8) make L_q ill-conditioned, and the
posterior then comes from the square-root covariance form (:mod:`vptorch._covariance_form`),
exact to rounding however small σ_y (docs/numerics.md has the measurements).

When every via-point observes all DoFs and the prior has no correlation between DoFs (the
paper's priors), H = I_D ⊗ M and L are block diagonal, and the update splits into D
independent (K + 1)-dimensional ones: the same posterior, at about two thirds of the time
of the joint update for the benchmark's 2-DoF, 60-basis policy (``benchmarks/bench_dmp.py``).

Conditioning on several via-points at once equals conditioning on them one by one (the
likelihoods multiply). Contradicting via-points (two targets at one time and DoF) are not an
error: the posterior mean is their precision-weighted compromise and the variance still
shrinks as if both were right, so the policy becomes confident about a point neither teacher
gave; give such corrections a larger σ_y.
"""

from __future__ import annotations

import contextlib
import functools
import math
import operator
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

from ._checks import as_list, as_tensor, check_count, check_derivative, check_finite, check_positive
from ._covariance_form import condition_covariance_form

__all__ = ["ViaPoint", "condition_gaussian", "observation_model"]


class ViaPoint:
    r"""A soft via-point: the trajectory should pass y* at time t* with variance σ_y.

    Parameters
    ----------
    time : float
        t* in seconds, within [0, duration] of the DMP it is used with.
    position : array_like of shape (d,) or (d, F)
        A fixed target y* (d,), or a linear via-point model B (d, F) predicting y* = B Φ.
    variance : float or array_like of shape (d,)
        σ_y > 0, per observed DoF if a vector.
    dofs : sequence of int, optional
        Which d DoFs are observed (default: all, in order).
    derivative : {0, 1, 2}
        Observe the position (0), velocity (1) or acceleration (2).
    time_std : float, optional
        The teacher knows the time only roughly: t* ~ N(time, time_std²) truncated to the
        movement (see :mod:`vptorch.timing`). Keyword-only.
    time_window : (float, float), optional
        t* uniform on [t0, t1] ("somewhere in there"; ``(0, duration)``: anywhere along
        the movement). ``time`` is then only a label. Keyword-only; not with ``time_std``.
    """

    def __init__(self, time, position, variance, dofs: Sequence[int] | None = None,
                 derivative: int = 0, *, time_std: float | None = None,
                 time_window: tuple[float, float] | None = None) -> None:
        self.time = check_positive(time, "time", allow_zero=True)
        if time_std is not None and time_window is not None:
            raise ValueError("give time_std or time_window, not both")
        self.time_std = None if time_std is None else check_positive(time_std, "time_std")
        if time_window is not None:
            try:
                t0, t1 = (check_positive(t, "time_window", allow_zero=True)
                          for t in time_window)
            except (TypeError, ValueError) as err:
                raise ValueError(f"time_window must be (t0, t1) with 0 <= t0 < t1, got "
                                 f"{time_window!r}") from err
            if not t0 < t1:
                raise ValueError(f"time_window must be (t0, t1) with t0 < t1, got {time_window}")
            time_window = (t0, t1)
        self.time_window = time_window
        position = as_tensor(position, "position")
        if position.dim() not in (1, 2) or position.shape[0] == 0:
            raise ValueError(
                f"position must have shape (d,) or (d, F) with d >= 1, got {tuple(position.shape)}"
            )
        self.position = check_finite(position, "position")
        d = position.shape[0]
        variance = as_tensor(variance, "variance", dtype=position.dtype)
        if variance.dim() == 0:
            variance = variance.expand(d)
        if variance.shape != (d,):
            raise ValueError(
                f"variance must be a scalar or of shape ({d},), got {tuple(variance.shape)}"
            )
        check_finite(variance, "variance")
        if bool((variance <= 0).any()):
            raise ValueError("variance must be > 0 (σ_y of the soft via-point)")
        self.variance = variance
        if dofs is not None:
            dofs = _dof_indices(dofs)
            if len(dofs) != d:
                raise ValueError(f"dofs must list {d} DoFs to match position, got {len(dofs)}")
            if len(set(dofs)) != d or min(dofs) < 0:
                raise ValueError(f"dofs must be distinct non-negative indices, got {dofs}")
        self.dofs = dofs
        self.derivative = check_derivative(derivative)

    @property
    def is_contextual(self) -> bool:
        """Whether the target is a linear model B (d, F) of the context features."""
        return self.position.dim() == 2

    def target_model(self, num_features: int) -> torch.Tensor:
        """B of shape (d, F): y* = B Φ; a fixed point y* becomes B = (0 … 0 y*)."""
        if self.is_contextual:
            if self.position.shape[1] != num_features:
                raise ValueError(
                    f"position (a via-point model) has {self.position.shape[1]} feature columns, "
                    f"the policy has F = {num_features}"
                )
            return self.position
        model = self.position.new_zeros(self.position.shape[0], num_features)
        model[:, -1] = self.position  # Φ's last entry is 1
        return model

    @property
    def has_uncertain_time(self) -> bool:
        """Whether the time is a distribution (``time_std`` or ``time_window``)."""
        return self.time_std is not None or self.time_window is not None

    def __repr__(self) -> str:
        timing = "" if not self.has_uncertain_time else (
            f", time_std={self.time_std}" if self.time_std is not None
            else f", time_window={self.time_window}")
        return (f"ViaPoint(time={self.time}, position={self.position.tolist()}, "
                f"variance={self.variance.tolist()}, dofs={self.dofs}, "
                f"derivative={self.derivative}{timing})")


def is_via_point(value) -> bool:
    """Whether ``value`` is one via-point: a :class:`ViaPoint`, or of a kind that conditions
    a policy through its class's ``condition_policy`` hook (the arm's
    :class:`~vptorch.kinematics.CartesianViaPoint`, an optional import)."""
    return isinstance(value, ViaPoint) or hasattr(type(value), "condition_policy")


def observation_model(dmp, via_points: Sequence[ViaPoint], y0, yd0=None, *, num_features: int = 1,
                      dtype=torch.float64, device=None):
    r"""Stack via-points into one linear-Gaussian observation of θ.

    Parameters
    ----------
    dmp : DMP
    via_points : sequence of ViaPoint
    y0, yd0 : tensors of shape (…, D)
        The start state (``yd0`` defaults to rest).
    num_features : int
        F of the policy's context features.

    Returns
    -------
    H : tensor (R, P)
        Rows of M_{t*} for every observed DoF (Eq. 17).
    offset : tensor (…, R)
        c_{t*} of Eq. (24) for each row.
    targets : tensor (R, F)
        The rows of the via-point models B.
    noise : tensor (R,)
        σ_y of each row.
    """
    num_features = check_count(num_features, "num_features")
    like = torch.empty(0, dtype=dtype, device=device)
    stack = _stack(dmp, via_points, dmp.start_columns(y0, yd0, like), num_features, like)
    return _dense(dmp, stack), stack.offset, stack.targets, stack.noise


def condition_dmp(dmp, mean_matrix: torch.Tensor, scale_tril: torch.Tensor,
                   via_points: Sequence[ViaPoint], y0: torch.Tensor, yd0: torch.Tensor, *,
                   dofs_independent: bool):
    r"""Posterior (A_H, L_H) of the DMP parameters' N(A Φ, L Lᵀ): :meth:`DMPPolicy.condition`.

    When every via-point observes all DoFs and the prior has no correlation between DoFs
    (``dofs_independent``, as the paper's priors), H = I_D ⊗ M and Σ are both block diagonal
    and the posterior is D independent (K + 1)-dimensional updates: the joint update's result
    at a fraction of its cost. ``y0`` and ``yd0`` (…, D) are the policy's, already validated.
    The third value says whether the posterior is block diagonal too.
    """
    starts = dmp.start_columns(y0, yd0, mean_matrix)
    stack = _stack(dmp, via_points, starts, mean_matrix.shape[-1], mean_matrix)
    D, W = dmp.num_dofs, dmp.num_basis + 1
    # A gradient with respect to L must reach the zero blocks between DoFs too: joint update.
    needs_joint = torch.is_grad_enabled() and scale_tril.requires_grad
    if stack.dofs is not None or not dofs_independent or D == 1 or needs_joint:
        mean, tril = condition_gaussian(mean_matrix, scale_tril, _dense(dmp, stack),
                                        stack.offset, stack.targets, stack.noise,
                                        validate=False)
        return mean, tril, False
    # Rows are ordered (via-point, DoF): DoF j sees the rows m_{t*} of all n via-points.
    n = stack.affine.shape[0]
    mean, tril = condition_gaussian(
        mean_matrix.unflatten(-2, (D, W)),  # (…, D, W, F)
        _diagonal_blocks(scale_tril, D, W),  # (…, D, W, W)
        stack.affine[:, :W],  # (n, W), shared by all DoFs
        stack.offset.unflatten(-1, (n, D)).mT,  # (…, D, n)
        stack.targets.unflatten(0, (n, D)).transpose(0, 1),  # (D, n, F)
        stack.noise.unflatten(0, (n, D)).mT,  # (D, n)
        validate=False,
    )
    return mean.flatten(-3, -2), _block_diagonal(tril), True


def dofs_independent(scale_tril: torch.Tensor, D: int, W: int) -> bool:
    """Whether L (…, D W, D W) is block diagonal: no prior correlation between DoFs."""
    # L is lower triangular: only the blocks left of each diagonal block can be non-zero.
    blocks_left = (scale_tril[..., j * W : (j + 1) * W, : j * W] for j in range(1, D))
    return not any(bool(block.any()) for block in blocks_left)


def _diagonal_blocks(matrix: torch.Tensor, D: int, W: int) -> torch.Tensor:
    """The D diagonal (W, W) blocks of ``matrix`` (…, D W, D W), as a view (…, D, W, W)."""
    # Block j starts W (s0 + s1) past block j - 1: one strided view (1.8 µs; four view ops
    # through unflatten and diagonal took 7).
    *batch_strides, s0, s1 = matrix.stride()
    return matrix.as_strided(matrix.shape[:-2] + (D, W, W), (*batch_strides, W * (s0 + s1), s0, s1),
                             matrix.storage_offset())


def _block_diagonal(blocks: torch.Tensor) -> torch.Tensor:
    """(…, D, W, W) blocks → the (…, D W, D W) block-diagonal matrix."""
    D, W = blocks.shape[-3], blocks.shape[-1]
    out = blocks.new_zeros(blocks.shape[:-3] + (D * W, D * W))
    _diagonal_blocks(out, D, W).copy_(blocks)
    return out


class _Stack(NamedTuple):
    """The observed rows of a list of via-points.

    ``dofs`` and ``via_index`` (R,) name the DoF and the via-point of each row; both are
    ``None`` when every via-point observes all D DoFs, and the rows are then (via-point,
    DoF) in order, R = n D.
    """

    affine: torch.Tensor  # (n, K + 3): [m_{t*}, e_{t*}] of each via-point
    dofs: torch.Tensor | None
    via_index: torch.Tensor | None
    offset: torch.Tensor  # (…, R): c_{t*}
    targets: torch.Tensor  # (R, F): rows of B
    noise: torch.Tensor  # (R,): σ_y


def _dense(dmp, stack: _Stack) -> torch.Tensor:
    """H (R, P) with rows e_jᵀ ⊗ m_{t*} (Eq. 17)."""
    D, W = dmp.num_dofs, dmp.num_basis + 1
    rows = stack.affine[:, :W]
    if stack.dofs is None:  # all DoFs of every via-point: H = M ⊗ I_D, row-interleaved
        eye = torch.eye(D, dtype=rows.dtype, device=rows.device)
        return (rows[:, None, None, :] * eye[:, :, None]).reshape(-1, D * W)
    one_hot = torch.eye(D, dtype=rows.dtype, device=rows.device)[stack.dofs]  # (R, D)
    return (one_hot.unsqueeze(-1) * rows[stack.via_index].unsqueeze(-2)).reshape(-1, D * W)


def _stack(dmp, via_points, starts: torch.Tensor, num_features: int,
           like: torch.Tensor) -> _Stack:
    """Validate via-points against the DMP and stack their rows (Eqs. 17, 24, 26).

    ``starts`` (…, D, 2) is the validated start state (y0, ẏ0); results have the dtype and
    device of ``like``.
    """
    if isinstance(via_points, ViaPoint):
        via_points = [via_points]
    via_points = as_list(via_points, "via_points", "ViaPoint")
    if not via_points:
        raise TypeError("via_points must be a non-empty sequence of ViaPoint")
    D, width = dmp.num_dofs, dmp.num_basis + 1
    dtype, device = like.dtype, like.device
    limit = dmp.duration * (1 + 1e-12)
    # Checks over the whole list at once, with C-level callables (map of type or
    # attrgetter is several times cheaper per item than a generator expression): the
    # per-item loop was a sixth of conditioning on 50 via-points. A failing check is then
    # located and named item by item.
    if set(map(type, via_points)) != {ViaPoint}:  # subclasses are welcome too
        i = next((i for i, v in enumerate(via_points) if not isinstance(v, ViaPoint)), None)
        if i is not None:
            raise TypeError(f"via_points must be a sequence of ViaPoint, item {i} is "
                            f"{type(via_points[i]).__name__}")
    times = list(map(_TIME, via_points))
    derivatives = list(map(_DERIVATIVE, via_points))
    if 0.0 in times:
        warn_at_start(times, derivatives)
    if max(times) > limit:
        i = next(i for i, t in enumerate(times) if t > limit)
        raise ValueError(f"via_points[{i}].time = {times[i]} is outside the movement "
                         f"[0, {dmp.duration}]")
    every_dof = list(map(_DOFS, via_points)).count(None) == len(via_points)
    positions = list(map(_POSITION, via_points))
    fixed = None  # (n, D): every via-point a fixed target on all D DoFs, the common case
    if every_dof:
        try:
            fixed = torch.stack(positions)  # fails unless all have one shape
        except RuntimeError:
            fixed = None
        if fixed is not None and fixed.shape != (len(positions), D):
            fixed = None
    sizes = None
    if fixed is None:  # subsets of DoFs, via-point models, or an error to name
        sizes = [p.shape[0] for p in positions]
        for i, via in enumerate(via_points):
            if via.dofs is None and sizes[i] != D:
                raise ValueError(f"via_points[{i}] observes {sizes[i]} DoFs but dofs is not "
                                 f"given and the DMP has D = {D}")
            if via.dofs is not None and max(via.dofs) >= D:
                raise ValueError(f"via_points[{i}].dofs = {via.dofs} must be < D = {D}")
    contextual = fixed is None and any(p.dim() == 2 for p in positions)

    if len(set(derivatives)) == 1:
        affine = _affine_rows(dmp, times, derivatives[0], device)
    else:
        affine = torch.empty(len(times), width + 2, dtype=torch.float64, device=device)
        for k in set(derivatives):
            select = [i for i, d in enumerate(derivatives) if d == k]
            affine[select] = _affine_rows(dmp, [times[i] for i in select], k, device)
    affine = affine.to(dtype)
    start = affine[:, width:]  # (n, 2): e_{t*}
    if every_dof:
        via_index = dofs = None
        # Eq. (24): c_{t*} = e_{t*} · (y0_j, ẏ0_j), (…, n, D) flattened to rows (i, j).
        offset = (start @ starts.mT).flatten(-2)
    else:
        via_index = torch.arange(len(times), device=device).repeat_interleave(
            torch.tensor(sizes, device=device))
        dofs = torch.tensor([j for v in via_points for j in (v.dofs or range(D))],
                            device=device)
        offset = (starts[..., dofs, :] * start[via_index]).sum(-1)
    if contextual:
        targets = torch.cat([v.target_model(num_features) for v in via_points])
    else:  # fixed points: B = (0 … 0 y*) without a matrix per via-point
        targets = (fixed.reshape(-1) if fixed is not None else torch.cat(positions)).unsqueeze(-1)
        if num_features > 1:
            targets = torch.nn.functional.pad(targets, (num_features - 1, 0))
    noise = torch.cat(list(map(_VARIANCE, via_points)))
    return _Stack(affine, dofs, via_index, offset, targets.to(dtype=dtype, device=device),
                  noise.to(dtype=dtype, device=device))


def warn_at_start(times: Sequence[float], derivatives: Sequence[int], stacklevel: int = 3):
    """Warn of via-points at t = 0 on positions or velocities: M_0 = Ṁ_0 = 0, so y(0) = y0
    and ẏ(0) = ẏ0 whatever θ, and conditioning on them leaves the policy as it is.

    ``stacklevel`` counts as :func:`warnings.warn`'s would, called where this function is
    called (the default, 3: from :func:`observation_model`'s helper, at its caller's line).
    """
    idle = [i for i, (t, k) in enumerate(zip(times, derivatives, strict=True))
            if _cannot_move(t, k)]
    if idle:
        warn_idle_at_start(idle, stacklevel + 1)


def _cannot_move(time: float | None, derivative: int) -> bool:
    """Whether a via-point at ``time`` on this derivative is one the policy cannot move."""
    return time == 0.0 and derivative < 2


def idle_at_start(via_points: Sequence) -> list[int]:
    """Indices of the items of ``via_points`` that :func:`warn_at_start` warns of.

    Fixed-time :class:`ViaPoint` items on positions or velocities, and items of other kinds
    with a time (a Cartesian via-point is on positions); not those at an uncertain time,
    whose prior spreads them over the movement.
    """
    try:
        times = list(map(_TIME, via_points))  # C-level, where every item has a time
    except AttributeError:
        times = [getattr(via, "time", None) for via in via_points]
    if 0.0 not in times:  # the common case: one pass, no per-item test
        return []
    return [i for i, (via, t) in enumerate(zip(via_points, times, strict=True))
            if not getattr(via, "has_uncertain_time", False)
            and _cannot_move(t, getattr(via, "derivative", 0))]


_AT_START = "at t = 0 cannot move the policy"  # the warning's words, and what silences it


def warn_idle_at_start(idle: list[int], stacklevel: int) -> None:
    """The warning of :func:`warn_at_start` for the via-points of indices ``idle``;
    ``stacklevel`` counts as :func:`warnings.warn`'s would, called where this is called."""
    warnings.warn(f"via_points {idle} {_AT_START}: the movement starts at its start state "
                  "(y0, ẏ0) whatever θ; give them a time > 0, or another start state",
                  RuntimeWarning, stacklevel=stacklevel + 1)


@contextlib.contextmanager
def start_warnings_silenced():
    """Within: no :func:`warn_at_start` warnings (a caller that has given its own once)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", rf"via_points .* {_AT_START}", RuntimeWarning)
        yield


def _dof_indices(dofs) -> list[int]:
    """``dofs`` as a list of ints (NumPy's and torch's too; not floats or bools)."""
    items = as_list(dofs, "dofs", "int DoF indices")
    try:
        if any(isinstance(j, bool) for j in items):
            raise TypeError
        return [operator.index(j) for j in items]
    except TypeError:
        raise TypeError(f"dofs must be a sequence of int DoF indices, got {dofs!r}") from None


_TIME, _DERIVATIVE, _DOFS, _POSITION, _VARIANCE, _TIME_STD, _TIME_WINDOW = map(
    operator.attrgetter,
    ("time", "derivative", "dofs", "position", "variance", "time_std", "time_window"))


def split_by_timing(via_points: Sequence[ViaPoint]) -> tuple[list, list]:
    """(at fixed times, at uncertain times) of ``via_points``, each in the given order.

    The common case, every time fixed, is told by C-level passes (cheap at 50 via-points).
    """
    via_points = list(via_points)
    n = len(via_points)
    if (list(map(_TIME_STD, via_points)).count(None) == n
            and list(map(_TIME_WINDOW, via_points)).count(None) == n):
        return via_points, []
    return ([v for v in via_points if not v.has_uncertain_time],
            [v for v in via_points if v.has_uncertain_time])


def _affine_rows(dmp, times: list[float], derivative: int, device) -> torch.Tensor:
    """[m_t, e_t] (n, K + 3) at via-point times (validated by ViaPoint), from the DMP's cache."""
    grid_times = torch.from_numpy(np.array(times, dtype=np.float64))  # 3x torch.tensor's speed
    if device.type != "cpu":
        grid_times = grid_times.to(device)
    if all(map(operator.lt, times, times[1:])):
        return dmp.affine_rows(grid_times, derivative)  # already the distinct times, in order
    # One map over the distinct times; a repeated set of via-points hits the DMP's cache.
    unique_times, where = torch.unique(grid_times, return_inverse=True)
    return dmp.affine_rows(unique_times, derivative)[where]


def condition_gaussian(mean_matrix: torch.Tensor, scale_tril: torch.Tensor, H: torch.Tensor,
                       offset: torch.Tensor, targets: torch.Tensor, noise: torch.Tensor, *,
                       validate: bool = True):
    r"""Posterior (A_H, L_H) of N(A Φ, L Lᵀ) given targets B Φ = H θ + c + N(0, diag(noise)).

    Parameters
    ----------
    mean_matrix : tensor (…, P, F)
    scale_tril : tensor (…, P, P)
    H : tensor (R, P)
    offset : tensor (…, R)
    targets : tensor (R, F)
    noise : tensor (R,), > 0
    validate : bool
        Check the shapes, finiteness and noise (a few host syncs); the library's own callers,
        which have checked their inputs, pass ``False`` on the hot path.

    Returns
    -------
    mean_matrix : tensor (…, P, F)
        A_H of Eqs. (21), (26)–(28).
    scale_tril : tensor (…, P, P)
        Cholesky factor of Σ_H, Eq. (20).

    Notes
    -----
    Square-root information form (module docstring); rows with a signal-to-noise ratio
    (H Σ Hᵀ)_rr / σ_r beyond 1e8 (1e4 below float64) that pin some directions of θ but
    not all are conditioned in square-root covariance form instead
    (:mod:`vptorch._covariance_form`), where the information form would lose digits as
    ε √SNR. Both give the same posterior; the choice costs one reduction and one read.
    """
    if validate:
        _check_gaussian_problem(mean_matrix, scale_tril, H, offset, targets, noise)
    P = scale_tril.shape[-1]
    inv_std = noise.rsqrt().unsqueeze(-1)
    # Work in reversed parameter order (J the reversal), so that the QR's upper factor turns
    # into a lower one: with G J = S^{-1/2} H L J, QR [I; G J] = Q U gives
    # I + GᵀG = (J U J)ᵀ (J U J), and J U J is lower triangular.
    flipped = scale_tril.flip(-1)  # L J
    # Eqs. (26)–(28): the innovation (B − c e_Fᵀ) − H A of the via-point models rides along
    # as F more columns, [G J, w] with w = S^{-1/2} (innovation).
    F = targets.shape[-1]
    offset_model = offset.unsqueeze(-1)
    if F > 1:
        offset_model = torch.nn.functional.pad(offset_model, (F - 1, 0))
    innovation = targets - offset_model  # (…, R, F)
    shapes = (flipped.shape[:-2], mean_matrix.shape[:-2], innovation.shape[:-2])
    right = [flipped, -mean_matrix]
    if len(set(shapes)) > 1:  # batched policies or start states: broadcast before stacking
        batch = torch.broadcast_shapes(*shapes)
        right = [x.expand(batch + x.shape[-2:]) for x in right]
    lower_rows = H @ torch.cat(right, -1)  # [H L J, −H A], (…, R, P + F)
    lower_rows[..., P:] += innovation
    lower_rows *= inv_std
    top = _identity(P, P + F, H.dtype, H.device).expand(lower_rows.shape[:-2] + (P, P + F))
    # The R factor of [I, 0; G J, w] is [U, z; 0, ·] with Uᵀ z = (G J)ᵀ w.
    if _near_exact(lower_rows[..., :P], H):
        return condition_covariance_form(mean_matrix, scale_tril, H, innovation, noise)
    U, z = _r_factor(torch.cat([top, lower_rows], -2), P)
    sign = U.diagonal(dim1=-2, dim2=-1).sign().unsqueeze(-2)  # makes L_H's diagonal positive
    X = torch.linalg.solve_triangular(U, flipped, upper=True, left=False)  # L J U^{-1}
    # Eq. (20) in square-root form: L_H = L J U^{-1} D_s J (D_s = diag(sign), D_s² = I).
    posterior_tril = (X * sign).flip(-1)
    # Eq. (21): A_H = A + Σ_H Hᵀ S^{-1} (innovation) = A + L J (UᵀU)^{-1} (G J)ᵀ w = A + X z.
    return mean_matrix + X @ z, posterior_tril


def _check_gaussian_problem(mean_matrix, scale_tril, H, offset, targets, noise) -> None:
    """The shapes of :func:`condition_gaussian`'s inputs agree, all are finite, noise > 0."""
    P, F = mean_matrix.shape[-2], mean_matrix.shape[-1]
    R = H.shape[0] if H.dim() == 2 else None
    if (scale_tril.shape[-2:] != (P, P) or H.dim() != 2 or H.shape[1] != P
            or offset.shape[-1:] != (R,) or targets.shape[-2:] != (R, F)
            or noise.shape[-1:] != (R,)):
        raise ValueError(
            f"condition_gaussian needs mean_matrix (…, P, F), scale_tril (…, P, P), H (R, P), "
            f"offset (…, R), targets (…, R, F), noise (…, R); got {tuple(mean_matrix.shape)}, "
            f"{tuple(scale_tril.shape)}, {tuple(H.shape)}, {tuple(offset.shape)}, "
            f"{tuple(targets.shape)}, {tuple(noise.shape)}")
    for name, value in (("mean_matrix", mean_matrix), ("scale_tril", scale_tril), ("H", H),
                        ("offset", offset), ("targets", targets), ("noise", noise)):
        check_finite(value, name)
    if not bool((noise > 0).all()):
        raise ValueError("noise must be > 0 (the observations' variances σ_r)")


#: A row's signal-to-noise ratio, (H Σ Hᵀ)_rr / σ_r (how much narrower the via-point is than
#: the policy there), beyond which it counts as near-exact; the information form's error
#: grows as ε √SNR once such rows pin some directions of θ but not all: 1e-12 at 1e8 in
#: float64. In float32 (ε = 1e-7) the same loss of four digits leaves three, so there the
#: switch comes at 1e4 (measured: 4e-6 against the covariance form's 3e-7; 7e-5 at 1e6).
_NEAR_EXACT = 1e8
_NEAR_EXACT_LOW_PRECISION = 1e4


def _near_exact(whitened: torch.Tensor, H: torch.Tensor) -> bool:
    """Whether to condition in covariance form: some rows of ``whitened`` = G J (…, R, P)
    are near-exact, and fewer distinct ones (rows of ``H`` (R, P), as the covariance form
    merges them) than the columns they touch, so that they pin some directions of θ there
    but leave others to the prior. As many near-exact rows as their
    columns (a weighted fit there: every direction they touch pinned, the rest untouched)
    the information form solves to rounding, and the covariance form would not: its factor
    is exact only to ε ‖L‖ in the pinned directions. The stored runs are far below (SNR at
    most 8.3e3 on every training script's settings); the benchmark's 50 via-points at 5e6
    stay in information form.
    """
    bound = _NEAR_EXACT if whitened.dtype == torch.float64 else _NEAR_EXACT_LOW_PRECISION
    if whitened.requires_grad:
        whitened = whitened.detach()
    # The common case: one norm kernel and one read (4 µs here; a square and a sum, 9 µs).
    if float(torch.linalg.vector_norm(whitened, dim=-1).max()) <= math.sqrt(bound):
        return False
    snr = whitened.square().sum(-1)  # (…, R)
    tight = snr > bound
    touched = ((whitened != 0) & tight.unsqueeze(-1)).any(-2).sum(-1)  # (…,) columns
    anywhere = tight.reshape(-1, tight.shape[-1]).any(0)  # (R,)
    distinct = torch.unique(H[anywhere], dim=0).shape[0]
    return bool((touched > distinct).any())


@functools.lru_cache(maxsize=16)
def _identity(rows: int, columns: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """[I 0] (rows, columns), built once per shape: only ever read (``cat`` copies it)."""
    return torch.eye(rows, columns, dtype=dtype, device=device)


def _r_factor(stacked: torch.Tensor, P: int):
    """(U, z) of the R factor [U, z; 0, ·] of ``stacked`` = [I, 0; G J, w], (…, P + R, P + F).

    geqrf skips forming Q (about a fifth faster here), and leaves U in the upper triangle of
    the first P rows, which is all the triangular solves read; but it has no derivative.
    When gradients are needed, U comes from the reduced QR of the first P columns (full
    column rank thanks to I, so its derivative exists even when R < F) and z from Uᵀ z = (G J)ᵀ w.
    """
    if not (torch.is_grad_enabled() and stacked.requires_grad):
        packed = torch.geqrf(stacked)[0]
        return packed[..., :P, :P], packed[..., :P, P:]
    U = torch.linalg.qr(stacked[..., :P], mode="reduced").R
    lower = stacked[..., P:, :]  # [G J, w]
    rhs = lower[..., :P].mT @ lower[..., P:]
    return U, torch.linalg.solve_triangular(U.mT, rhs, upper=False)
