r"""Dynamic Movement Primitives in closed form: the trajectory as an affine map of θ.

Notation (Schroecker et al. 2016, Sec. 3.1 and Appendix A). One DoF with time scaling τ,
gains α, β and phase constant α_z:

.. math::

    \ddot y = τ^2 α (β (g - y) - \dot y / τ) + τ^2 f_w(z)                      \quad (1)
    z(t) = \exp(-τ α_z t)                                                     \quad (2), (9)
    f_w(z) = \sum_i Ψ_i(z) w_i, \quad Ψ_i(z) = φ_i(z) z / \sum_j φ_j(z)         \quad (3), (10)
    φ_i(z) = \exp(-(z - c_i)^2 / (2 h_i))                                      \quad (4)

The goal g is a parameter and f is not scaled by (g - y_0), so with the state x = (y, ẏ),
A = [[0, 1], [-τ²αβ, -τα]] and b = (0, τ²)ᵀ, variation of constants gives

.. math::

    x(t) = e^{A t} x_0 + \int_0^t e^{A (t - s)} b\, u(s)^T θ_j\, ds,
    \quad u(s) = (αβ, Ψ_1(z(s)), …, Ψ_K(z(s)))                                 \quad (7), (22)

so y(t) = m_t θ_j + c_t with the row m_t = (1 0) ∫ e^{A(t-s)} b u(s)ᵀ ds (Eq. 15) and
c_t = (1 0) e^{A t} x_0 (Eq. 24). Every DoF shares the gains and the basis, so for
θ = (θ_1, …, θ_D), θ_j = (g_j, w_j1 … w_jK), the map is M_t = I_D ⊗ m_t of shape (D, P),
P = D (K + 1). Only the (T, K + 1) block of rows m_t is ever stored.

The integral is evaluated by Gauss–Legendre quadrature on panels much shorter than the
basis functions and the system's time constant, and panel results are chained by the exact
transition e^{A Δ}; the error against a tight ODE solve is ~1e-12 relative (see the tests).
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import torch

from ._checks import (
    as_finite_tensor,
    as_tensor,
    check_count,
    check_derivative,
    check_finite,
    check_positive,
    check_shape,
    check_state,
    check_times,
)
from ._quadrature import affine_rows

__all__ = ["DMP"]

_CACHE_BYTES = 64 * 2**20  # cached grids are evicted, oldest first, beyond this
_EXPANDED_NUMEL = 2**18  # larger broadcast start states are not kept (2 MiB in float64)


@dataclass(frozen=True)
class _Grid:
    """What one derivative needs on one time grid (float64, on one device).

    ``affine`` (T, K + 3) = [m_t, e_t]: the rows m_t of Eq. (15) (or their derivative) and the
    row e_t of e^{A t} (or a₂ e^{A t}) that maps (y0, ẏ0), so y_j(t) = [θ_j, y0_j, ẏ0_j] · row.
    """

    affine: torch.Tensor
    transposed: dict = field(default_factory=dict)  # dtype -> affine.mT in that dtype

    def rows_t(self, dtype: torch.dtype) -> torch.Tensor:
        """``affine`` as (K + 3, T) in ``dtype``: the right operand of the GEMM, kept."""
        rows = self.transposed.get(dtype)
        if rows is None:
            rows = self.transposed.setdefault(dtype, self.affine.to(dtype).mT)
        return rows

    @property
    def block(self) -> torch.Tensor:
        return self.affine[:, :-2]  # (T, K + 1)

    @property
    def start(self) -> torch.Tensor:
        return self.affine[:, -2:]  # (T, 2)


class DMP:
    r"""Hyper-parameters of a D-DoF DMP and its closed-form affine map θ ↦ y(t).

    Parameters
    ----------
    num_dofs : int
        D, the number of degrees of freedom (one DMP each, sharing all hyper-parameters).
    num_basis : int
        K, the number of radial basis functions of the forcing term.
    alpha : float
        α of Eq. (1). Default 25.
    beta : float, optional
        β of Eq. (1). Default α / 4 (critically damped).
    alpha_z : float, optional
        α_z of Eq. (2). Default: the phase decays to 1 % at ``duration``.
    tau : float
        τ, the time scaling. Default 1.
    duration : float
        Length of the movement in seconds; via-points must lie in [0, duration].
    centers, widths : array_like of shape (K,), optional
        c_i and h_i of Eq. (4) (h_i is a variance in phase space). Default: centres at phases
        of K instants evenly spread over the movement, widths from neighbouring centres.

    Examples
    --------
    >>> dmp = DMP(num_dofs=2, num_basis=10)
    >>> theta = torch.zeros(dmp.num_params, dtype=torch.float64)
    >>> dmp.positions(theta, torch.linspace(0, 1, 5), y0=torch.zeros(2)).shape
    torch.Size([5, 2])
    """

    def __init__(
        self,
        num_dofs: int,
        num_basis: int,
        *,
        alpha: float = 25.0,
        beta: float | None = None,
        alpha_z: float | None = None,
        tau: float = 1.0,
        duration: float = 1.0,
        centers=None,
        widths=None,
    ) -> None:
        for name, value in (("num_dofs", num_dofs), ("num_basis", num_basis)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        # Hyper-parameters are read-only (properties below): the cached maps depend on them,
        # so new gains mean a new DMP, as new parameters mean a new torch distribution.
        self._num_dofs = int(num_dofs)
        self._num_basis = int(num_basis)
        self._alpha = check_positive(alpha, "alpha")
        self._beta = check_positive(self._alpha / 4.0 if beta is None else beta, "beta")
        self._tau = check_positive(tau, "tau")
        self._duration = check_positive(duration, "duration")
        default_alpha_z = math.log(100.0) / (self._tau * self._duration)
        self._alpha_z = check_positive(default_alpha_z if alpha_z is None else alpha_z,
                                       "alpha_z")

        K = self.num_basis
        if centers is None:
            # Centres at phases of instants spread evenly in time, so each basis covers an
            # equal share of the movement.
            instants = torch.linspace(0.0, self.duration, K, dtype=torch.float64)
            centers = torch.exp(-self.tau * self.alpha_z * instants)
        centers = as_finite_tensor(centers, "centers", dtype=torch.float64)
        if centers.shape != (K,):
            raise ValueError(f"centers must have shape ({K},), got {tuple(centers.shape)}")
        if widths is None:
            if K == 1:
                widths = torch.ones(1, dtype=torch.float64)
            else:
                spacing = (centers[1:] - centers[:-1]).abs()
                widths = torch.cat([spacing, spacing[-1:]]) ** 2
        widths = as_finite_tensor(widths, "widths", dtype=torch.float64)
        if widths.shape != (K,):
            raise ValueError(f"widths must have shape ({K},), got {tuple(widths.shape)}")
        if bool((widths <= 0).any()):
            raise ValueError("widths must be > 0 (variances of the basis functions in phase)")
        self._centers = centers
        self._widths = widths
        self._cache: OrderedDict[tuple, _Grid] = OrderedDict()
        self._recent: tuple | None = None  # (times' mark, (derivative, device), grid)
        # ((dtype, device), y0's mark, ẏ0's mark, (…, D, 2))
        self._recent_start: tuple | None = None
        self._recent_expanded: tuple | None = None  # (starts, batch shape, broadcast starts)

    # ------------------------------------------------------------------ properties
    num_dofs = property(lambda self: self._num_dofs, doc="D, the number of DoFs.")
    num_basis = property(lambda self: self._num_basis, doc="K, basis functions per DoF.")
    alpha = property(lambda self: self._alpha, doc="α of Eq. (1).")
    beta = property(lambda self: self._beta, doc="β of Eq. (1).")
    tau = property(lambda self: self._tau, doc="τ, the time scaling.")
    alpha_z = property(lambda self: self._alpha_z, doc="α_z of Eq. (2).")
    duration = property(lambda self: self._duration, doc="Length of the movement, seconds.")

    @property
    def centers(self) -> torch.Tensor:
        """c_i of Eq. (4), shape (K,): a copy (build a new DMP for other centres)."""
        return self._centers.clone()

    @property
    def widths(self) -> torch.Tensor:
        """h_i of Eq. (4), shape (K,): a copy (build a new DMP for other widths)."""
        return self._widths.clone()

    def __setattr__(self, name: str, value) -> None:
        if isinstance(getattr(type(self), name, None), property):
            raise AttributeError(
                f"DMP.{name} is read-only: the closed-form maps are cached for these "
                f"hyper-parameters; build a new DMP(...) for other values"
            )
        super().__setattr__(name, value)

    _STATE_KEYS = ("num_dofs", "num_basis", "alpha", "beta", "alpha_z", "tau", "duration",
                   "centers", "widths")

    def state_dict(self) -> dict:
        """The hyper-parameters, as numbers and two tensors (:meth:`from_state_dict`).

        ``torch.save(dmp.state_dict(), path)`` writes what ``torch.load(path)`` (with
        ``weights_only=True``, its default) opens; the DMP it rebuilds computes the same
        maps to the last digit.
        """
        return {"kind": "DMP", **{k: getattr(self, k) for k in self._STATE_KEYS}}

    @classmethod
    def from_state_dict(cls, state: dict) -> DMP:
        """The DMP that wrote ``state`` with :meth:`state_dict`."""
        state = check_state(state, "DMP", cls._STATE_KEYS)
        return cls(**{k: state[k] for k in cls._STATE_KEYS})

    def differences(self, other: DMP) -> list[str]:
        """The hyper-parameters in which ``other`` differs from this DMP, each as
        ``"name: ours vs theirs"`` (empty: the same maps to the last digit).

        Policies that share θ must share these: a mixture's components, a loaded policy and
        the DMP it is given. The repr rounds α_z and omits the centres and widths, so it cannot
        tell.
        """
        if not isinstance(other, DMP):
            raise TypeError(f"other must be a DMP, got {type(other).__name__}")
        found = []
        for name in self._STATE_KEYS:  # what state_dict stores is what defines the maps
            ours, theirs = getattr(self, name), getattr(other, name)
            if not isinstance(ours, torch.Tensor):
                if ours != theirs:
                    found.append(f"{name}: {ours!r} vs {theirs!r}")
            elif ours.shape != theirs.shape:
                found.append(f"{name}: {ours.numel()} vs {theirs.numel()} entries")
            elif not torch.equal(ours, theirs):
                unequal = (ours != theirs).nonzero().flatten().tolist()
                i = unequal[0]
                found.append(f"{name}: {len(unequal)} of {ours.numel()} differ, the first "
                             f"[{i}]: {ours[i].item()!r} vs {theirs[i].item()!r}")
        return found

    @property
    def num_params(self) -> int:
        """P = D (K + 1): per DoF the goal and K weights."""
        return self.num_dofs * (self.num_basis + 1)

    def __repr__(self) -> str:
        return (
            f"DMP(num_dofs={self.num_dofs}, num_basis={self.num_basis}, alpha={self.alpha}, "
            f"beta={self.beta}, alpha_z={self.alpha_z:.6g}, tau={self.tau}, "
            f"duration={self.duration})"
        )

    def system_matrix(self) -> torch.Tensor:
        """A of the state equation ẋ = A x + b u, shape (2, 2), float64."""
        t, a, b = self.tau, self.alpha, self.beta
        return torch.tensor([[0.0, 1.0], [-t * t * a * b, -t * a]], dtype=torch.float64)

    # ------------------------------------------------------------------ basis
    def phase(self, times) -> torch.Tensor:
        """z(t) = exp(-τ α_z t), Eq. (9), at finite ``times`` >= 0 of any shape (…) (a
        negative time's phase grew past 1: z(-1) was 100, outside the model)."""
        return self._phase(check_times(times, any_shape=True))

    def basis(self, times) -> torch.Tensor:
        """Input u(t) = (αβ, Ψ_1(z(t)), …, Ψ_K(z(t))) of Eq. (10), shape (…, K + 1), at
        finite ``times`` >= 0 of shape (…)."""
        return self._basis(check_times(times, any_shape=True))

    def _phase(self, times: torch.Tensor) -> torch.Tensor:
        return torch.exp(-self.tau * self.alpha_z * times)  # Eq. (9)

    def _basis(self, times: torch.Tensor) -> torch.Tensor:
        """:meth:`basis` of validated times (the quadrature's nodes)."""
        z = self._phase(times)
        centers = self._centers.to(times)
        widths = self._widths.to(times)
        logits = -0.5 * (z.unsqueeze(-1) - centers) ** 2 / widths
        # The softmax is the normalisation of Eq. (3) without 0/0 once every φ_i underflows.
        psi = torch.softmax(logits, dim=-1) * z.unsqueeze(-1)
        goal = torch.full_like(z, self.alpha * self.beta).unsqueeze(-1)
        return torch.cat([goal, psi], dim=-1)

    def __getstate__(self) -> dict:
        # The identity caches hold weak references, which do not pickle; they refill.
        return {**self.__dict__, "_recent": None, "_recent_start": None,
                "_recent_expanded": None}

    # ------------------------------------------------------------------ closed form
    def _recent_grid(self, times, derivative: int, device) -> _Grid | None:
        """The grid of the last call if ``times`` is that very tensor, unmodified since.

        Hot loops pass the same time grid every call; recognising it by identity and torch's
        version counter skips validating and hashing it again on every call.
        """
        recent = self._recent
        if recent is not None and recent[1] == (derivative, device) and _same(recent[0], times):
            return recent[2]
        return None

    def _remember(self, times, derivative: int, device, grid: _Grid) -> None:
        if isinstance(times, torch.Tensor):
            self._recent = (_mark(times), (derivative, device), grid)

    def _grid(self, times: torch.Tensor, derivative: int) -> _Grid:
        if times.dtype == torch.float64 and times.is_cpu:
            data = times.detach().numpy()  # no copy on the common path
        else:
            data = times.detach().to("cpu", torch.float64).numpy()
        key = (derivative, str(times.device), data.tobytes())
        grid = self._cache.get(key)
        if grid is None:
            grid = self._build_grid(times.detach().to(torch.float64), derivative)
            self._cache[key] = grid
            while len(self._cache) > 1 and sum(map(_nbytes, self._cache.values())) > _CACHE_BYTES:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return grid

    def _panel_width(self) -> float:
        # Panels shorter than half of both the basis spacing in time and the time constant
        # 1 / (τα): 12 Gauss–Legendre nodes are then exact to rounding.
        spacing = self.duration / max(self.num_basis - 1, 1)
        return 0.5 * min(spacing, 1.0 / (self.tau * self.alpha), self.duration)

    def _build_grid(self, times: torch.Tensor, derivative: int) -> _Grid:
        affine = affine_rows(self.system_matrix().to(times.device), self.tau**2, self._basis,
                             times, self._panel_width(), derivative)
        return _Grid(affine=affine)

    def basis_map(self, times, derivative: int = 0) -> torch.Tensor:
        r"""The block m_t of Eq. (15): rows of M_t = I_D ⊗ m_t, shape (T, K + 1).

        Parameters
        ----------
        times : tensor of shape (T,)
            Times in seconds, >= 0 (times past ``duration`` are valid: the phase has decayed).
        derivative : {0, 1, 2}
            Position, velocity or acceleration.

        Returns
        -------
        tensor of shape (T, K + 1), float64 unless ``times`` has another floating dtype.
        """
        times = check_times(times)
        block = self._grid(times, check_derivative(derivative)).block
        return block.to(times.dtype).contiguous()

    def offset(self, times, y0, yd0=None, derivative: int = 0) -> torch.Tensor:
        r"""c_t of Eq. (24): the start state's contribution, shape (…, T, D).

        ``y0`` and ``yd0`` have shape (…, D); ``yd0`` defaults to rest. Differentiable in both.
        """
        times = check_times(times)
        derivative = check_derivative(derivative)
        y0, yd0 = self._start_state(y0, yd0, times)
        row = self._grid(times, derivative).start.to(y0.dtype)  # (T, 2)
        return y0.unsqueeze(-2) * row[:, 0:1] + yd0.unsqueeze(-2) * row[:, 1:2]

    def linear_map(self, times, y0, yd0=None, derivative: int = 0):
        r"""The affine map y(t) = M_t θ + c_t in dense form.

        Parameters
        ----------
        times : tensor of shape (T,)
        y0, yd0 : tensors of shape (…, D)
            Start position and velocity (``yd0`` defaults to zero).
        derivative : {0, 1, 2}

        Returns
        -------
        M : tensor of shape (T, D, P)
            Block diagonal I_D ⊗ m_t; prefer :meth:`basis_map` (the (T, K + 1) block) or
            :meth:`positions` on hot paths.
        c : tensor of shape (…, T, D)
        """
        times = check_times(times)
        block = self.basis_map(times, derivative)  # (T, K + 1)
        eye = torch.eye(self.num_dofs, dtype=block.dtype, device=block.device)
        M = torch.einsum("de,tk->tdek", eye, block).reshape(
            block.shape[0], self.num_dofs, self.num_params
        )
        return M, self.offset(times, y0, yd0, derivative)

    def trajectory(self, theta, times, y0, yd0=None, derivative: int = 0) -> torch.Tensor:
        r"""y(t), ẏ(t) or ÿ(t) for parameters θ of shape (…, P): returns (…, T, D).

        Exact to quadrature accuracy (no Euler roll-out); one batched matmul on a cached grid.
        Differentiable in ``theta``, ``y0`` and ``yd0``.
        """
        theta = self.check_theta(theta)
        if type(derivative) is not int or not 0 <= derivative <= 2:  # else already valid
            derivative = check_derivative(derivative)
        grid = self._recent_grid(times, derivative, theta.device)
        if grid is None:
            times_checked = check_times(times, device=theta.device)
            grid = self._grid(times_checked, derivative)
            self._remember(times, derivative, theta.device, grid)
        starts = self._start_columns(y0, yd0, theta)  # (…, D, 2)
        blocks = theta.unflatten(-1, (self._num_dofs, self._num_basis + 1))  # (…, D, K + 1)
        batch = _batch_shape(blocks.shape[:-2], starts.shape[:-2])
        if blocks.shape[:-2] != batch:
            blocks = blocks.expand(*batch, *blocks.shape[-2:])
        # y_j(t) = m_t θ_j + c_t (y0_j, ẏ0_j): the start state rides along as two more
        # columns, so one GEMM does it all (a separate broadcast add costs as much again).
        augmented = torch.cat([blocks, self._expanded_starts(starts, batch)], -1)
        return torch.matmul(augmented, grid.rows_t(theta.dtype)).mT  # (…, D, T) → (…, T, D)

    def positions(self, theta, times, y0, yd0=None) -> torch.Tensor:
        """Positions y(t) of shape (…, T, D) for θ of shape (…, P); see :meth:`trajectory`."""
        return self.trajectory(theta, times, y0, yd0, derivative=0)

    def velocities(self, theta, times, y0, yd0=None) -> torch.Tensor:
        """Velocities ẏ(t) of shape (…, T, D) for θ of shape (…, P)."""
        return self.trajectory(theta, times, y0, yd0, derivative=1)

    def accelerations(self, theta, times, y0, yd0=None) -> torch.Tensor:
        """Accelerations ÿ(t) of shape (…, T, D) for θ of shape (…, P)."""
        return self.trajectory(theta, times, y0, yd0, derivative=2)

    # ------------------------------------------------------------------ helpers
    def check_theta(self, theta) -> torch.Tensor:
        """Validate θ of shape (…, P) and return it as a floating tensor."""
        if not (type(theta) is torch.Tensor and theta.is_floating_point() and theta.dim()
                and theta.shape[-1] == self.num_params):  # the hot loop's case skips these
            theta = as_tensor(theta, "theta")
            check_shape(theta, "theta", [self.num_params])
        # Always on (one reduction, ~3 µs here): not tied to torch.distributions'
        # validate_args default, which a program's own import of torchrl.data turns off
        # process-wide.
        return check_finite(theta, "theta")

    def affine_rows(self, times: torch.Tensor, derivative: int = 0) -> torch.Tensor:
        """[m_t, e_t] of shape (T, K + 3), float64, for validated ``times`` (T,) (cached).

        The first K + 1 columns are the block m_t of Eq. (15) (or its derivative), the last
        two the row of e^{A t} that maps (y0, ẏ0) (Eq. 24): y_j(t) = [θ_j, y0_j, ẏ0_j] · row.
        """
        return self._grid(times, check_derivative(derivative)).affine

    def start_columns(self, y0, yd0, like: torch.Tensor) -> torch.Tensor:
        """(y0, ẏ0) stacked as (…, D, 2), validated, in ``like``'s dtype and device."""
        return self._start_columns(y0, yd0, like)

    def _start_columns(self, y0, yd0, like: torch.Tensor) -> torch.Tensor:
        """(y0, ẏ0) stacked as (…, D, 2), validated; remembered for the very same tensors.

        Hot loops pass one start state every call; as with the time grid, identity and
        torch's version counter tell that it is unchanged (a fifth of a ``positions`` call).
        """
        key = (like.dtype, like.device)
        recent = self._recent_start
        if recent is not None and recent[0] == key and _same(recent[1], y0) and (
            _same(recent[2], yd0) if yd0 is not None else recent[2] is None
        ):
            return recent[3]
        starts = torch.stack(self._start_state(y0, yd0, like), -1)
        given = [x for x in (y0, yd0) if x is not None]
        if all(isinstance(x, torch.Tensor) and not x.requires_grad for x in given):
            self._recent_start = (key, _mark(y0), None if yd0 is None else _mark(yd0), starts)
        return starts

    def _expanded_starts(self, starts: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """``starts`` (…, D, 2) broadcast to ``batch`` as a contiguous tensor.

        ``cat`` with a stride-0 operand takes a slow path (12 µs against 5 µs for 150 × 7 × 2
        here); the hot loop repeats one start state and one batch, so the copy is kept.
        """
        recent = self._recent_expanded
        if recent is not None and recent[0] is starts and recent[1] == batch:
            return recent[2]
        expanded = starts.expand(*batch, *starts.shape[-2:])
        if starts.requires_grad or expanded.numel() > _EXPANDED_NUMEL:
            return expanded
        expanded = expanded.contiguous()
        self._recent_expanded = (starts, batch, expanded)
        return expanded

    def _start_state(self, y0, yd0, like: torch.Tensor):
        y0 = as_tensor(y0, "y0", device=like.device)
        if not y0.is_floating_point():
            y0 = y0.to(torch.float64)
        check_shape(y0, "y0", [self.num_dofs])
        check_finite(y0, "y0")
        if yd0 is None:
            return y0.to(like.dtype), torch.zeros_like(y0, dtype=like.dtype)
        yd0 = as_tensor(yd0, "yd0", device=like.device)
        check_shape(yd0, "yd0", [self.num_dofs])
        check_finite(yd0, "yd0")
        return torch.broadcast_tensors(y0.to(like.dtype), yd0.to(like.dtype))

    def time_grid(self, num_steps: int, *, dtype=torch.float64, device=None) -> torch.Tensor:
        """``num_steps`` (>= 1) evenly spaced times over [0, duration], shape (num_steps,),
        of a floating ``dtype``."""
        num_steps = check_count(num_steps, "num_steps")
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            # An integer grid of 3 steps over 1 s was [0, 0, 1]: times rounded, no error.
            raise TypeError(f"dtype must be a floating torch dtype, got {dtype}")
        return torch.linspace(0.0, self.duration, num_steps, dtype=dtype, device=device)


def _mark(tensor: torch.Tensor):
    """(weak reference, version): recognises this very tensor later, unless modified since."""
    return weakref.ref(tensor), tensor._version


def _same(mark, value) -> bool:
    """Whether ``value`` is the tensor ``mark`` = :func:`_mark` recorded, unmodified."""
    return mark is not None and mark[0]() is value and value._version == mark[1]


def _batch_shape(a: torch.Size, b: torch.Size) -> torch.Size:
    # torch.broadcast_shapes costs several µs (7.6 µs measured here), a large share of a
    # ~90 µs call; the hot path almost always has b = () or a = b.
    if a == b or not b:
        return a
    if not a:
        return b
    try:
        return torch.broadcast_shapes(a, b)
    except RuntimeError as err:
        raise ValueError(f"the start state's batch shape {tuple(b)} does not broadcast with "
                         f"theta's batch shape {tuple(a)}") from err


def _nbytes(grid: _Grid) -> int:
    # The kept GEMM operands in other dtypes count too (the float64 one is a view of affine).
    copies = [t for t in grid.transposed.values() if t.data_ptr() != grid.affine.data_ptr()]
    return sum(t.numel() * t.element_size() for t in (grid.affine, *copies))
