r"""Gaussian policies with a contextual linear mean: π(θ | Φ) = N(θ; A Φ, Σ).

Notation: θ ∈ R^P the DMP parameters, Φ ∈ R^F the context features whose last entry is 1
(F = 1, Φ = (1) is the non-contextual case), A ∈ R^{P×F} the mean matrix, Σ = L Lᵀ.
The Cholesky factor L is the one canonical parameter; Σ and its precision are derived on
demand and Σ is never inverted explicitly.
"""

from __future__ import annotations

import contextlib

import torch
from torch.distributions import Distribution, MultivariateNormal, constraints, register_kl
from torch.distributions.kl import _kl_multivariatenormal_multivariatenormal
from torch.distributions.utils import _standard_normal

from ._checks import as_size, as_tensor, check_finite, check_generator, check_shape, check_state

__all__ = ["LinearGaussian", "cholesky_factor"]

_SYMMETRY_TOLERANCE = {torch.float64: 1e-6, torch.float32: 1e-4, torch.float16: 1e-2,
                       torch.bfloat16: 1e-1}


class EmptyBatchValidation:
    """A distribution mix-in: ``validate_args`` accepts an empty batch of values.

    torch's support check reshapes the value to (…, -1), ambiguous for zero entries
    (pytorch/pytorch#194548): ``log_prob`` of a (0, P) batch raised a raw ``RuntimeError``
    (torch's own ``MultivariateNormal`` too). The shape checks come first and still apply;
    no entry of an empty value can lie outside the support.
    """

    def _validate_sample(self, value) -> None:
        if not (isinstance(value, torch.Tensor) and value.numel() == 0):
            return super()._validate_sample(value)  # type: ignore[misc]
        # A RuntimeError here is the support check's reshape, after the shape checks passed.
        with contextlib.suppress(RuntimeError):
            super()._validate_sample(value)  # type: ignore[misc]


def check_symmetric(matrix: torch.Tensor, name: str) -> None:
    """Raise ``ValueError`` naming ``matrix`` (…, P, P) unless it is symmetric to its dtype's
    rounding, relative to its largest entry."""
    # Relative to the largest entry, as torch's positive_definite constraint (atol 1e-6 on
    # the entries): a fit that rounds to 5e-9 asymmetry in float64 is symmetric.
    scale = matrix.abs().amax().clamp_min(torch.finfo(matrix.dtype).tiny)
    asym = (matrix - matrix.mT).abs().amax()
    if bool(asym > _SYMMETRY_TOLERANCE.get(matrix.dtype, 1e-6) * scale):
        raise ValueError(f"{name} must be symmetric, got a relative asymmetry of "
                         f"{float(asym / scale):.3g}")


def cholesky_factor(covariance_matrix: torch.Tensor, name: str = "covariance_matrix"):
    """Cholesky factor of a symmetric positive-definite matrix, or a ``ValueError`` naming it."""
    check_finite(covariance_matrix, name)
    check_symmetric(covariance_matrix, name)
    factor, info = torch.linalg.cholesky_ex(covariance_matrix)
    if bool((info != 0).any()):
        raise ValueError(f"{name} must be positive definite (its Cholesky factorisation failed)")
    # LAPACK returns the factor in column-major order; one layout keeps every later BLAS call
    # (and so a resumed run) bitwise reproducible.
    return factor.contiguous()


def checked_scale_tril(scale_tril, P: int, dtype) -> torch.Tensor:
    """``scale_tril`` as a contiguous (…, P, P) tensor of ``dtype``, or a ``ValueError``
    unless it is finite, lower triangular and has a strictly positive diagonal."""
    scale_tril = as_tensor(scale_tril, "scale_tril", dtype=dtype)
    check_shape(scale_tril, "scale_tril", [P, P])
    check_finite(scale_tril, "scale_tril")
    if bool((scale_tril.diagonal(dim1=-2, dim2=-1) <= 0).any()):
        raise ValueError("scale_tril must have a strictly positive diagonal")
    if bool(scale_tril.triu(1).any()):  # tril() would silently drop them
        raise ValueError("scale_tril must be lower triangular (entries above the diagonal are "
                         "non-zero); pass covariance_matrix=L @ L.mT for another factor")
    return scale_tril.contiguous()


class LinearGaussian(EmptyBatchValidation, MultivariateNormal):
    r"""A Gaussian over θ whose mean is linear in context features: N(θ; A Φ, Σ).

    .. math::

        p(θ | Φ) = (2π)^{-P/2} |Σ|^{-1/2} \exp(-½ (θ - AΦ)ᵀ Σ^{-1} (θ - AΦ))

    Parameters
    ----------
    mean_matrix : tensor of shape (…, P, F)
        A. With F = 1 and no ``context`` this is an ordinary Gaussian with mean A[..., 0].
    covariance_matrix : tensor of shape (…, P, P), optional
        Σ, symmetric positive definite. Exactly one of this and ``scale_tril``.
    scale_tril : tensor of shape (…, P, P), optional
        L, lower triangular with a positive diagonal.
    context : tensor of shape (…, F), optional
        Φ. Defaults to (1) when F = 1; required otherwise. Its batch dimensions become the
        distribution's batch shape.

    Examples
    --------
    >>> A = torch.zeros(3, 2, dtype=torch.float64)
    >>> pi = LinearGaussian(A, torch.eye(3, dtype=torch.float64), context=torch.ones(4, 2))
    >>> pi.sample().shape
    torch.Size([4, 3])
    """

    arg_constraints = {
        "mean_matrix": constraints.independent(constraints.real, 2),
        "context": constraints.real_vector,
        "loc": constraints.real_vector,
        "covariance_matrix": constraints.positive_definite,
        "scale_tril": constraints.lower_cholesky,
    }
    support = constraints.real_vector
    has_rsample = True

    def __init__(
        self,
        mean_matrix,
        covariance_matrix=None,
        *,
        scale_tril=None,
        context=None,
        validate_args=None,
    ) -> None:
        mean_matrix = as_tensor(mean_matrix, "mean_matrix")
        if mean_matrix.dim() < 2:
            raise ValueError(
                f"mean_matrix must have shape (..., P, F), got {tuple(mean_matrix.shape)}; "
                "for a plain mean vector mu pass mu.unsqueeze(-1)"
            )
        check_finite(mean_matrix, "mean_matrix")
        P, F = mean_matrix.shape[-2:]
        if not P or not F:  # F = 0 is a mean of 0 whatever the context
            raise ValueError(f"mean_matrix must have shape (..., P, F) with P, F >= 1, got "
                             f"{tuple(mean_matrix.shape)}")
        if (covariance_matrix is None) == (scale_tril is None):
            raise ValueError("exactly one of covariance_matrix and scale_tril must be given")
        if scale_tril is not None:
            scale_tril = checked_scale_tril(scale_tril, P, mean_matrix.dtype)
        else:
            covariance_matrix = as_tensor(
                covariance_matrix, "covariance_matrix", dtype=mean_matrix.dtype
            )
            check_shape(covariance_matrix, "covariance_matrix", [P, P])
            scale_tril = cholesky_factor(covariance_matrix)
        if context is None:
            if F != 1:
                raise ValueError(
                    f"context of shape (..., {F}) is required when mean_matrix has F = {F} "
                    "feature columns"
                )
            context = torch.ones(1, dtype=mean_matrix.dtype, device=mean_matrix.device)
        else:
            context = as_tensor(context, "context", dtype=mean_matrix.dtype)
            check_shape(context, "context", [F])
            check_finite(context, "context")
        self.mean_matrix = mean_matrix
        self.context = context
        loc = torch.matmul(mean_matrix, context.unsqueeze(-1)).squeeze(-1)  # A Φ
        # Every parameter is checked above; torch's own pass would check them again over the
        # whole batch (30 ms for 150 contexts at P = 122). Its checks of values (log_prob)
        # follow validate_args as usual.
        super().__init__(loc, scale_tril=scale_tril, validate_args=False)
        self._validate_args = (Distribution._validate_args if validate_args is None
                               else bool(validate_args))

    @property
    def num_features(self) -> int:
        """F, the number of context features."""
        return self.mean_matrix.shape[-1]

    @property
    def unbroadcasted_scale_tril(self) -> torch.Tensor:
        """L as given, (…, P, P): :attr:`scale_tril` before it is broadcast to the batch.

        An expanded policy (:meth:`expand`, a batch of contexts) shares one factor; the
        math reads it once. torch keeps the same tensor under a private name.
        """
        return self._unbroadcasted_scale_tril

    def state_dict(self) -> dict:
        """A, L and Φ as tensors (:meth:`from_state_dict` rebuilds the distribution).

        ``torch.save(policy.state_dict(), path)`` writes what ``torch.load(path)`` (with
        ``weights_only=True``, its default) opens; the rebuilt distribution has the same
        mean, factor and samples to the last digit.
        """
        return {"kind": type(self).__name__, "mean_matrix": self.mean_matrix.detach(),
                "scale_tril": self._unbroadcasted_scale_tril.detach(),
                "context": self.context.detach()}

    @classmethod
    def from_state_dict(cls, state: dict) -> LinearGaussian:
        """The distribution that wrote ``state`` with :meth:`state_dict`."""
        state = check_state(state, cls.__name__, ("mean_matrix", "scale_tril", "context"))
        return cls(state["mean_matrix"], scale_tril=state["scale_tril"],
                   context=state["context"])

    def _shared_state(self) -> dict:
        """Attributes a derived distribution (:meth:`with_context`, :meth:`expand`) keeps."""
        return {}

    def _new(self, mean_matrix, scale_tril, context):
        """A distribution of the same type with other (trusted) parameters, unvalidated."""
        new = type(self).__new__(type(self))
        new.__dict__.update(self._shared_state())
        new.mean_matrix = mean_matrix
        new.context = context
        loc = torch.matmul(mean_matrix, context.unsqueeze(-1)).squeeze(-1)
        # What MultivariateNormal.__init__ does for a trusted scale_tril, without its checks
        # and broadcasts: a third of the cost of DMPPolicy.condition's bookkeeping.
        batch = loc.shape[:-1]
        if scale_tril.shape[:-2] != batch:
            batch = torch.broadcast_shapes(batch, scale_tril.shape[:-2])
            loc = loc.expand(batch + loc.shape[-1:])
        new.loc = loc
        new.scale_tril = scale_tril.expand(batch + scale_tril.shape[-2:])
        new._unbroadcasted_scale_tril = scale_tril
        new._batch_shape, new._event_shape = batch, loc.shape[-1:]
        new._validate_args = self._validate_args
        return new

    def with_parameters(self, mean_matrix, scale_tril) -> LinearGaussian:
        """The same kind of distribution (same context, DMP, start) with new A and L.

        For parameters the caller computed from this one's (a conditioning, an update): they
        are trusted, not validated, which is what keeps such updates cheap.
        """
        return self._new(mean_matrix, scale_tril, self.context)

    def with_context(self, context) -> LinearGaussian:
        """The same policy (A, Σ) evaluated at other context features Φ of shape (…, F)."""
        context = as_tensor(context, "context", dtype=self.mean_matrix.dtype,
                            device=self.mean_matrix.device)
        check_shape(context, "context", [self.num_features])
        check_finite(context, "context")
        return self._new(self.mean_matrix, self._unbroadcasted_scale_tril, context)

    def expand(self, batch_shape, _instance=None):
        batch_shape = as_size(batch_shape, "batch_shape")
        try:
            fits = torch.broadcast_shapes(batch_shape, self.batch_shape) == batch_shape
        except RuntimeError:
            fits = False
        if not fits:
            raise ValueError(f"cannot expand a distribution of batch shape "
                             f"{tuple(self.batch_shape)} to {tuple(batch_shape)}: each "
                             "existing size must match the new one or be 1")
        new = self._new(
            self.mean_matrix,
            self._unbroadcasted_scale_tril,
            self.context.expand(batch_shape + (self.num_features,)),
        )
        new.loc = self.loc.expand(batch_shape + self.event_shape)
        super(MultivariateNormal, new).__init__(batch_shape, self.event_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    def rsample(self, sample_shape=torch.Size(), generator: torch.Generator | None = None):
        """Reparameterised samples θ = AΦ + L ε of shape ``sample_shape + batch + (P,)``.

        ``generator`` makes sampling reproducible without touching the global RNG.
        """
        shape = self._extended_shape(as_size(sample_shape, "sample_shape"))
        if generator is None:
            eps = _standard_normal(shape, dtype=self.loc.dtype, device=self.loc.device)
        else:
            eps = torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device,
                              generator=check_generator(generator))
        return self.loc + (self._unbroadcasted_scale_tril @ eps.unsqueeze(-1)).squeeze(-1)

    def sample(self, sample_shape=torch.Size(), generator: torch.Generator | None = None):
        """Samples without gradient; see :meth:`rsample`."""
        with torch.no_grad():
            return self.rsample(sample_shape, generator=generator)


@register_kl(LinearGaussian, LinearGaussian)
def _kl_linear_gaussian(p, q):
    return _kl_multivariatenormal_multivariatenormal(p, q)


@register_kl(LinearGaussian, MultivariateNormal)
def _kl_linear_gaussian_mvn(p, q):
    return _kl_multivariatenormal_multivariatenormal(p, q)


@register_kl(MultivariateNormal, LinearGaussian)
def _kl_mvn_linear_gaussian(p, q):
    return _kl_multivariatenormal_multivariatenormal(p, q)
