r"""Via-points at uncertain times: the exact posterior is a mixture over the via-point's time.

The paper's future work ("allow the user to specify distributions in time"). Notation: the
policy N(θ; A Φ, Σ) at its context Φ, a via-point y* = B Φ observed with noise S = diag(σ_y)
through the rows H_t (d, P) and offsets c_t (d,) of the DMP at time t (Eqs. 17, 24), and a
prior p(t) on the via-point's time: N(t̄, σ_t²) truncated to the movement, or uniform on a
window. Then

.. math::

    p(θ | y*) = \int p(t | y*)\, N(θ; A_t Φ, Σ_t)\, dt, \qquad
    p(t | y*) ∝ p(t)\, N(y*; H_t A Φ + c_t,\; H_t Σ H_tᵀ + S)

with (A_t, Σ_t) the fixed-time posterior at t (Eqs. 20–21, 26–28). The integral is evaluated
by G-point Gauss–Legendre quadrature on the time prior's support (±5 σ_t clipped to the
movement, or the window): node t_g, weight ω_g, mixture weight
w_g ∝ ω_g p(t_g) N(y*; m_g, S_g), computed in log space. All G fixed-time posteriors are one
batched update (a rank-d Kalman update per node). The moment-matched Gaussian has the
mixture's exact mean and covariance:

.. math::

    Ā = \sum_g w_g A_g, \qquad
    Σ̄ = \sum_g w_g \big(Σ_g + (A_g - Ā) Φ Φᵀ (A_g - Ā)ᵀ\big)

For a contextual policy the weights (and so Ā, Σ̄) are those at the policy's context Φ.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from ._checks import check_constant_feature, check_count, check_positive
from .viapoints import ViaPoint

__all__ = ["MAX_NODES", "TimeMixture", "TimePosterior", "check_nodes", "require_evidence",
           "time_grid", "uncertain_time_mixture"]

DEFAULT_NODES = 33
#: NumPy's Gauss–Legendre rule solves an n × n eigenproblem: 10⁵ nodes asked for 75 GiB and
#: 10⁹ hung the process. The 33 of the default are exact to 1e-9 here (docs/numerics.md).
MAX_NODES = 1000
_TRUNCATION = 5.0  # the truncated normal's grid spans ±5 σ_t (mass outside: 6e-7)


class TimeMixture(NamedTuple):
    """The exact posterior of a via-point at an uncertain time, as a mixture over G times.

    ``times`` (G,), ``log_weights`` (G,) normalised (log Σ exp = 0; all −inf, with
    ``density`` 0 and ``log_evidence`` −inf, where the via-point's likelihood is 0 in
    float64 at every node: see :func:`require_evidence`), ``mean_matrices``
    (G, P, F) and ``covariances`` (G, P, P) of the components; ``density`` (G,) is the
    posterior density of the via-point's time at the nodes (weights over quadrature weights,
    normalised to integrate to 1), for a teacher's page to draw. ``log_evidence`` (a scalar)
    is the via-point's marginal likelihood under the policy,
    log ∫ p(t) N(y*; m_t, S_t) dt with p(t) the time prior normalised on its support: what
    a mixture of policies weighs its components by (:class:`~vptorch.MixturePolicy`).
    """

    times: torch.Tensor
    log_weights: torch.Tensor
    mean_matrices: torch.Tensor
    covariances: torch.Tensor
    density: torch.Tensor
    log_evidence: torch.Tensor

    @property
    def weights(self) -> torch.Tensor:
        """exp(log_weights): the nodes' weights, summing to 1."""
        return self.log_weights.exp()

    def moments(self, context: torch.Tensor):
        """(Ā (P, F), Σ̄ (P, P)): the mixture's exact first two moments at ``context`` Φ."""
        w = self.weights
        mean_matrix = torch.einsum("g,gpf->pf", w, self.mean_matrices)
        spread = (self.mean_matrices - mean_matrix) @ context  # (G, P): μ_g − μ̄
        covariance = torch.einsum("g,gpq->pq", w, self.covariances) + torch.einsum(
            "g,gp,gq->pq", w, spread, spread)
        return mean_matrix, 0.5 * (covariance + covariance.mT)

    def moment_scale_tril(self, policy, via, mean_matrix: torch.Tensor,
                          shares: torch.Tensor | None = None) -> torch.Tensor:
        """A lower factor L̄ (P, P) of the moments' Σ̄, built from square roots.

        Σ̄ = Σ_g w_g (L_g L_gᵀ + s_g s_gᵀ) = Mᵀ M, with M the rows √w_g L_gᵀ and √w_g s_gᵀ
        (s_g = (A_g − Ā) Φ, ``mean_matrix`` = Ā): M's QR factor R is L̄ᵀ up to signs. Each L_g
        is ``policy`` conditioned on ``via`` at the fixed time t_g by the square-root update.
        That keeps directions a near-exact earlier via-point pinned (variances 1e-30 of
        ‖Σ‖) positive, where the covariance form Σ − Σ Hᵀ S⁻¹ H Σ of :meth:`moments` rounds
        them to ±eps ‖Σ‖ and Σ̄ fails its Cholesky. G fixed-time updates: for that case only.

        ``shares`` (G,), summing to 1, replaces the weights w_g: the factor of one merged
        component of :meth:`merged` (its nodes' ``shares`` from :meth:`groups`, 0 elsewhere,
        and its mean matrix). By default the whole mixture's.
        """
        from .viapoints import ViaPoint  # viapoints is the conditioning; timing sits beside it

        shares = self.weights if shares is None else shares
        rows = []
        for t, w, A_g in zip(self.times.tolist(), shares, self.mean_matrices, strict=True):
            if not w > 0:
                continue
            at_t = ViaPoint(t, via.position, via.variance, dofs=via.dofs,
                            derivative=via.derivative)
            node = policy.condition([at_t])
            root = w.sqrt()
            rows += [root * node.unbroadcasted_scale_tril.mT,
                     root * ((A_g - mean_matrix) @ policy.context)[None]]
        R = torch.linalg.qr(torch.cat(rows), mode="r").R
        signs = torch.where(R.diagonal() < 0, -1.0, 1.0).to(R.dtype)
        return (signs[:, None] * R).mT  # Σ̄ = Rᵀ R, with a positive diagonal

    def scale_tril_of(self, covariance: torch.Tensor, policy, via, mean_matrix: torch.Tensor,
                      *, count: int | None = None, index: int | None = None) -> torch.Tensor:
        """A lower factor of ``covariance``: the moments' Σ̄, or with ``count`` and ``index``
        the covariance of :meth:`merged`'s component ``index`` (of ``count`` groups).

        Its Cholesky factor; where that fails (after a near-exact via-point), the factor from
        square roots of :meth:`moment_scale_tril` over the same nodes, so every caller falls
        back by one rule. The grouping is worked out only then.
        """
        from .distributions import cholesky_factor  # beside moment_scale_tril's import

        try:
            return cholesky_factor(covariance, "the posterior covariance")
        except ValueError:
            shares = None
            if count is not None:
                group, node_shares = self.groups(count)
                shares = torch.where(group == index, node_shares, 0.0)
            return self.moment_scale_tril(policy, via, mean_matrix, shares=shares)

    def groups(self, count: int):
        """How :meth:`merged` groups the nodes: ``(group (G,), shares (G,))``.

        ``group[g]`` is the index of node g's component among those :meth:`merged` returns,
        −1 for a node in a group it leaves out (all its weights underflowed); ``shares[g]``
        is the node's weight within its group (0 for those). ``count`` ≥ G: every node is
        its own group, of share 1.
        """
        count = check_count(count, "count")
        w = self.weights
        if count >= self.times.shape[0]:
            return torch.arange(w.shape[0], device=w.device), torch.ones_like(w)
        group, mass = self._grouped(count)
        keep = mass > 0  # as merged: a group whose weights all underflowed is left out
        kept_index = torch.cumsum(keep, 0) - 1
        shares = torch.where(keep[group], w / mass[group], 0.0)
        return torch.where(keep[group], kept_index[group], -1), shares

    def _grouped(self, count: int):
        """(group (G,) in 0 … M − 1, mass (M,)): ``count`` < G groups of equal mass."""
        w = self.weights
        centre = torch.cumsum(w, 0) - 0.5 * w  # each node's mass midpoint in [0, 1]
        group = (centre * count).floor().long().clamp(0, count - 1)
        used = torch.unique(group)  # sorted
        group = torch.searchsorted(used, group)  # 0 … M − 1, consecutive
        mass = torch.zeros(used.shape[0], dtype=w.dtype, device=w.device).index_add_(0, group, w)
        return group, mass

    def merged(self, count: int, context: torch.Tensor):
        """At most ``count`` components: consecutive times merged by moment matching.

        The G nodes, in time order, are cut into ``count`` groups of equal posterior mass,
        and each group is replaced by the Gaussian with its exact moments at ``context`` Φ,
        so the merged mixture has the same mean and covariance as the full one. ``count`` ≥
        G keeps every node. Returns ``(log_weights (M,), mean_matrices (M, P, F),
        covariances (M, P, P))``, M ≤ ``count``, empty groups left out (:meth:`groups` says
        which nodes each holds).
        """
        count = check_count(count, "count")
        G = self.times.shape[0]
        if count >= G:
            return self.log_weights, self.mean_matrices, self.covariances
        w = self.weights
        group, mass = self._grouped(count)
        M = mass.shape[0]
        share = w / mass[group]  # the node's weight within its group
        mean_matrices = torch.zeros((M, *self.mean_matrices.shape[1:]), dtype=w.dtype,
                                    device=w.device).index_add_(
            0, group, share[:, None, None] * self.mean_matrices)
        spread = (self.mean_matrices - mean_matrices[group]) @ context  # (G, P)
        # Σ_g + s_g s_gᵀ, weighted, in one (G, P, P) buffer: fresh ones cost page faults.
        second = (spread[:, :, None] * spread[:, None, :]).add_(self.covariances)
        covariances = torch.zeros((M, *self.covariances.shape[1:]), dtype=w.dtype,
                                  device=w.device).index_add_(0, group,
                                                              second.mul_(share[:, None, None]))
        keep = mass > 0  # a group of nodes whose weights all underflowed holds nothing
        covariances = torch.add(covariances, covariances.mT).mul_(0.5)
        return mass[keep].log(), mean_matrices[keep], covariances[keep]


class TimePosterior(NamedTuple):
    """When a mixture of policies passes a via-point at an uncertain time: p(t | y*).

    ``times`` (G,) the nodes, ``log_weights`` (G,) their normalised posterior weights,
    ``density`` (G,) the posterior density there (as :class:`TimeMixture`'s), and
    ``log_evidence`` the via-point's marginal likelihood under the whole mixture. With
    r_k ∝ w_k p(y* | k), each node's weight and density are Σ_k r_k of the components'.
    """

    times: torch.Tensor
    log_weights: torch.Tensor
    density: torch.Tensor
    log_evidence: torch.Tensor


def check_nodes(nodes) -> int:
    """``nodes`` as an ``int`` in [1, :data:`MAX_NODES`], else a ``ValueError`` naming it."""
    nodes = check_count(nodes, "nodes")
    if nodes > MAX_NODES:
        raise ValueError(f"nodes must be at most {MAX_NODES} (the quadrature's nodes come "
                         f"from an n x n eigenproblem), got {nodes}")
    return nodes


def time_grid(via, duration: float, nodes: int = DEFAULT_NODES, *, dtype=torch.float64,
              device=None):
    """Gauss–Legendre nodes, quadrature weights and log prior density of a via-point's time.

    Returns ``(times (G,), log_quadrature (G,), log_prior (G,))``: log ω_g and log p(t_g)
    (unnormalised; the truncated normal's constant cancels).
    """
    _check_uncertain_via(via)
    duration = check_positive(duration, "duration")  # NaN gave a grid of NaN times
    if via.time_window is not None:
        lo, hi = via.time_window[0], min(via.time_window[1], duration)
        if lo >= hi:
            raise ValueError(f"time_window {via.time_window} lies outside the movement "
                             f"[0, {duration}]")
    else:
        lo = max(0.0, via.time - _TRUNCATION * via.time_std)
        hi = min(duration, via.time + _TRUNCATION * via.time_std)
        if lo >= hi and lo == via.time <= duration:
            # time_std below the time's resolution (0.5 ± 5e-30 is 0.5 in floating point):
            # the fixed time is the exact limit, one node of weight 1.
            times = torch.tensor([via.time], dtype=dtype, device=device)
            return times, torch.zeros_like(times), torch.zeros_like(times)
        if lo >= hi:
            raise ValueError(f"the via-point's time {via.time} ± {via.time_std} lies outside "
                             f"the movement [0, {duration}]")
    x, w = np.polynomial.legendre.leggauss(check_nodes(nodes))
    times = torch.as_tensor(lo + (hi - lo) * (x + 1) / 2, dtype=dtype, device=device)
    log_quadrature = torch.as_tensor(np.log(w * (hi - lo) / 2), dtype=dtype, device=device)
    if via.time_std is None:  # uniform on the window
        return times, log_quadrature, torch.zeros_like(times)
    return times, log_quadrature, -0.5 * ((times - via.time) / via.time_std) ** 2


def _check_uncertain_via(via) -> None:
    """A ``TypeError`` unless ``via`` is a :class:`ViaPoint`, a ``ValueError`` if it is one
    at a fixed time (the timing functions raised "unsupported operand type(s) for *: 'float'
    and 'NoneType'" for it). The policies' ``via_point_time_posterior`` come here through
    :func:`uncertain_time_mixture` (they raised a ``ValueError`` for what is no via-point)."""
    if not isinstance(via, ViaPoint):
        raise TypeError(f"via must be a ViaPoint with time_std or time_window, got "
                        f"{type(via).__name__}")
    if not via.has_uncertain_time:
        raise ValueError(f"via must be a ViaPoint with time_std or time_window, got one at "
                         f"the fixed time {via.time}")


def require_evidence(mixture: TimeMixture, via) -> TimeMixture:
    """``mixture``, or a ``ValueError`` naming ``via`` if its likelihood is 0 at every node."""
    if not bool(torch.isfinite(mixture.log_evidence)):
        raise ValueError(f"the via-point at about t = {via.time} (position "
                         f"{via.position.tolist()}) lies so far from the policy that its "
                         f"likelihood is 0 in float64 at every time: check its position "
                         f"and variance")
    return mixture


def uncertain_time_mixture(policy, via, nodes: int = DEFAULT_NODES) -> TimeMixture:
    """The posterior of ``policy`` (a :class:`~vptorch.DMPPolicy`) given ``via`` at an
    uncertain time, as its G components and weights (see the module docstring)."""
    if not all(hasattr(policy, name) for name in ("dmp", "y0", "yd0", "mean_matrix")):
        raise TypeError(f"policy must be a DMPPolicy, got {type(policy).__name__} (a "
                        "MixturePolicy conditions each component through its condition())")
    _check_uncertain_via(via)
    if policy.batch_shape != torch.Size():
        raise NotImplementedError("via-points at uncertain times condition one policy at a "
                                  f"time; this one has batch shape {tuple(policy.batch_shape)}")
    starts = torch.broadcast_shapes(policy.y0.shape[:-1], policy.yd0.shape[:-1])
    if starts != torch.Size():
        raise NotImplementedError("via-points at uncertain times condition one start state at "
                                  f"a time; this policy's y0 and yd0 have batch shape "
                                  f"{tuple(starts)}")
    dmp = policy.dmp
    like = policy.mean_matrix
    dtype, device = like.dtype, like.device
    D, W = dmp.num_dofs, dmp.num_basis + 1
    dofs = list(range(D)) if via.dofs is None else via.dofs
    d = len(dofs)
    if via.position.shape[0] != d:
        raise ValueError(f"the via-point observes {via.position.shape[0]} DoFs but dofs is "
                         f"{via.dofs} and the DMP has D = {D}")
    if max(dofs) >= D:
        raise ValueError(f"via-point dofs {dofs} must be < D = {D}")
    F = policy.num_features
    check_constant_feature(policy.context)
    times, log_quadrature, log_prior = time_grid(via, dmp.duration, nodes,
                                                 dtype=torch.float64, device=device)
    rows = dmp.affine_rows(times, via.derivative).to(dtype)  # (G, K + 3)
    one_hot = torch.eye(D, dtype=dtype, device=device)[dofs]  # (d, D)
    H = torch.einsum("ie,gk->giek", one_hot, rows[:, :W]).reshape(-1, d, D * W)  # (G, d, P)
    starts = dmp.start_columns(policy.y0, policy.yd0, like)[dofs]  # (d, 2)
    offset = rows[:, W:] @ starts.mT  # (G, d): c_t, Eq. (24)
    B = via.target_model(F).to(dtype=dtype, device=device)  # (d, F)
    noise = via.variance.to(dtype=dtype, device=device)

    L = policy.unbroadcasted_scale_tril
    A = policy.mean_matrix
    phi = policy.context
    HL = H @ L  # (G, d, P)
    S = HL @ HL.mT + torch.diag(noise)  # (G, d, d): Cov(y*) at each node
    chol = torch.linalg.cholesky(S)
    SigmaHt = L @ HL.mT  # (G, P, d): Σ Hᵀ
    # Innovation of the via-point model, (G, d, F): B − c e_Fᵀ − H A (Eqs. 26–28).
    innovation = B - H @ A
    innovation[..., -1] -= offset
    gain_t = torch.cholesky_solve(SigmaHt.mT, chol)  # (G, d, P): S⁻¹ H Σ
    mean_matrices = A + gain_t.mT @ innovation  # Eq. (21) per node
    # Eq. (20) per node, symmetrised: C_g = 0.5 (Σ − X_g) + 0.5 (Σ − X_g)ᵀ, X_g = Σ Hᵀ S⁻¹ H Σ.
    # The G (P, P) tensors are megabytes each, and a fresh one costs page faults beyond its
    # arithmetic: two passes into two buffers (0.9 ms here) instead of four into four (3 ms).
    # Halving is exact, so each entry rounds as 0.5 ((Σ − X) + (Σ − X)ᵀ) did (bar subnormals).
    half_sigma = (L @ L.mT).mul_(0.5)
    X = torch.matmul(SigmaHt, gain_t)
    half = torch.sub(half_sigma, X, alpha=0.5, out=X)  # 0.5 (Σ − X_g), in X's memory
    covariances = torch.add(half, half.mT)
    residual = innovation @ phi  # (G, d): y* − m_g at the policy's context
    white = torch.linalg.solve_triangular(chol, residual.unsqueeze(-1), upper=False)
    log_likelihood = -0.5 * (white.squeeze(-1).pow(2).sum(-1) + d * math.log(2 * math.pi)) \
        - chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    log_quadrature = log_quadrature.to(dtype)
    log_prior = log_quadrature + log_prior.to(dtype)  # log ω_g p̃(t_g)
    log_w = log_prior + log_likelihood
    # p(y*) = ∫ p(t) N(y*; m_t, S_t) dt with p = p̃ / ∫ p̃: both integrals by the same rule.
    total = torch.logsumexp(log_w, 0)
    log_evidence = total - torch.logsumexp(log_prior, 0)
    if not bool(torch.isfinite(total)):
        # Every node's likelihood is 0 in float64 (y* some 1e154 standard deviations away):
        # no time can be told apart. Weight 0 everywhere, not 0 / 0; see require_evidence.
        return TimeMixture(times.to(dtype), torch.full_like(log_w, -math.inf), mean_matrices,
                           covariances, torch.zeros_like(log_w), log_evidence)
    log_w = log_w - total
    density = torch.softmax(log_w - log_quadrature, 0)  # the weights over ω_g: ∝ p(t | y*)
    density = density / torch.sum(density * log_quadrature.exp())  # ∫ p(t | y*) dt = 1
    return TimeMixture(times.to(dtype), log_w, mean_matrices, covariances, density,
                       log_evidence)
