r"""The REPS and contextual REPS duals and their sample weights (the E-step of REPS).

Notation (Peters et al. 2010; Kupcsik et al. 2013; Schroecker et al. 2016, Sec. 2). N episodes
with returns R_i, parameters θ_i and context features Φ_i (last entry 1); ε bounds the KL
divergence of the reweighted sample distribution d from the sampling one.

Episodic REPS dual and weights:

.. math::

    g(η) = η ε + η \log \frac1N \sum_i e^{R_i / η}, \qquad d_i ∝ e^{R_i / η}

g'(η) = ε - KL(d ‖ uniform), so the optimum is where the weights' KL equals ε; that 1-D root
is found by safeguarded Newton in log η, with log-sum-exp throughout.

Contextual REPS dual (with Φ̂ the mean feature):

.. math::

    g(η, v) = η ε + vᵀ Φ̂ + η \log \frac1N \sum_i e^{(R_i - vᵀΦ_i) / η},
    \qquad d_i ∝ e^{(R_i - vᵀΦ_i) / η}

Its gradient is (ε - KL(d ‖ u), Φ̂ - Σ_i d_i Φ_i) and its Hessian (1/η) Cov_d([a, Φ]) with
a_i = (R_i - vᵀΦ_i)/η, so the dual is convex and Newton's method with Levenberg–Marquardt
damping converges; at the optimum the weighted mean feature equals Φ̂ and KL = ε.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch

from .._checks import as_finite_tensor, as_tensor, check_count, check_finite, check_positive
from ._linalg import lstsq

__all__ = [
    "creps_dual",
    "creps_weights",
    "effective_sample_size",
    "kl_to_uniform",
    "reps_dual",
    "reps_weights",
]

_CREPS_STALL = 1e-7  # gradient residual below which a stalled C-REPS solve is converged

def _reward_vector(rewards) -> torch.Tensor:
    """``rewards`` as a tensor (N,) (an (N, 1) column squeezed), N ≥ 1; not yet checked finite."""
    rewards = as_tensor(rewards, "rewards")
    if rewards.dim() == 2 and rewards.shape[-1] == 1:
        rewards = rewards.squeeze(-1)
    if rewards.dim() != 1:
        raise ValueError(f"rewards must have shape (N,), got {tuple(rewards.shape)}")
    if rewards.numel() == 0:
        raise ValueError("rewards must hold at least one episode, got an empty tensor")
    return rewards


def _check_rewards(rewards) -> torch.Tensor:
    return check_finite(_reward_vector(rewards), "rewards")

def kl_to_uniform(weights: torch.Tensor, *, validate: bool = True) -> torch.Tensor:
    """KL(d ‖ uniform) = Σ d_i log(N d_i) of normalised weights (…, N): the REPS bound.

    ``validate`` checks that the weights are finite and normalised (two host syncs); the
    library's methods and loss modules, whose weights come normalised from their solvers,
    pass ``False``.
    """
    if validate:
        weights = _check_normalised(weights)
    n = weights.shape[-1]
    return torch.special.xlogy(weights, weights * n).sum(-1)  # 0 log 0 = 0


def effective_sample_size(weights: torch.Tensor, *, validate: bool = True) -> torch.Tensor:
    """Kish's effective sample size 1 / Σ d_i² of normalised weights (…, N).

    ``validate`` as for :func:`kl_to_uniform`.
    """
    if validate:
        weights = _check_normalised(weights)
    return 1.0 / (weights**2).sum(-1)


def _check_normalised(weights) -> torch.Tensor:
    """``weights`` (…, N), N ≥ 1, finite, non-negative and summing to 1 along the last axis.

    Both measures are defined for a distribution d: of unnormalised weights c·d they gave
    KL + log c and ESS / c², numbers that look like answers. The sum may miss 1 by rounding
    (N ε from a division by the total); √ε of slack in the weights' dtype allows that.
    """
    weights = as_finite_tensor(weights, "weights")
    if weights.dim() == 0 or weights.shape[-1] == 0:
        raise ValueError(f"weights must have shape (..., N) with N >= 1, got "
                         f"{tuple(weights.shape)}")
    low, worst = torch.stack([weights.min(), (weights.sum(-1) - 1).abs().max()]).tolist()
    if low < 0 or worst > math.sqrt(torch.finfo(weights.dtype).eps):
        raise ValueError("weights must be normalised (non-negative, summing to 1 along the "
                         f"last axis), got smallest {low:.3g} and a sum off 1 by {worst:.3g}; "
                         "divide them by their sum first")
    return weights


def reps_dual(eta, rewards, epsilon):
    """The episodic REPS dual g(η) (for checks and plots); ``eta`` scalar or batch."""
    rewards = _check_rewards(rewards)
    epsilon = check_positive(epsilon, "epsilon")
    eta = _check_temperature(eta, rewards.dtype)
    eta = eta.unsqueeze(-1)
    lse = torch.logsumexp(rewards / eta, -1) - math.log(rewards.numel())
    return eta.squeeze(-1) * (epsilon + lse)


def _check_temperature(eta, dtype) -> torch.Tensor:
    """η (scalar or batch) as a tensor of ``dtype``, every entry finite and > 0."""
    eta = as_tensor(eta, "eta", dtype=dtype)
    if not bool(((eta > 0) & (eta < math.inf)).all()):  # NaN too
        raise ValueError(f"eta must be finite and > 0 (the dual's temperature), got "
                         f"{eta.tolist()}")
    return eta


def _check_solver(tol, max_iter) -> tuple[float, int]:
    """The solvers' options: ``tol`` finite and ≥ 0, ``max_iter`` an integer ≥ 1."""
    return check_positive(tol, "tol", allow_zero=True), check_count(max_iter, "max_iter")


def reps_weights(rewards, epsilon: float, *, tol: float = 1e-10, max_iter: int = 100):
    r"""Weights and temperature of episodic REPS.

    Parameters
    ----------
    rewards : tensor (N,)
        Returns of N episodes; any scale and offset.
    epsilon : float
        The KL bound ε > 0.

    Returns
    -------
    weights : tensor (N,)
        Normalised d_i ∝ exp(R_i / η); KL(d ‖ uniform) = ε to ``tol`` when the bound is active.
    eta : tensor ()
        The dual's minimiser η. Zero when the bound is inactive — ε ≥ log(N / #argmax), so
        the dual decreases towards η → 0 and the weights are uniform over the best episodes —
        which includes constant rewards (uniform weights).
    """
    rewards = _reward_vector(rewards)
    n = rewards.numel()
    # The solve runs in float64 whatever the rewards' dtype (a float32 softmax would limit
    # the KL's accuracy), on their device: on the CPU through a NumPy view of the same
    # memory, since torch's per-call overhead is most of the cost on 150 numbers.
    on_cpu = rewards.is_cpu
    xp = np if on_cpu else torch
    # ndarray.sum's, .max's and .min's own reductions, without their Python wrappers
    total_of = np.add.reduce if on_cpu else torch.sum
    largest, smallest = (np.maximum.reduce, np.minimum.reduce) if on_cpu else (torch.amax,
                                                                              torch.amin)
    r = rewards.detach() if rewards.requires_grad else rewards
    if r.dtype != torch.float64:
        r = r.to(torch.float64)
    r = r.numpy() if on_cpu else r
    top, low = largest(r), smallest(r)
    spread = float(top) - float(low)  # = -min(r - max r): rounding is monotonic
    unit = 1.0  # the rewards' scale, where it must be divided out first
    if not math.isfinite(spread):  # max and min carry a NaN or ±Inf reward here ...
        check_finite(rewards, "rewards")
        # ... or finite rewards span beyond float range (1e308 and -1e308 gave NaN weights).
        # The weights are scale-free: (R, η) and (R / c, η / c) give the same.
        unit = float(xp.abs(r).max())
        r = r / unit
        top, low = largest(r), smallest(r)
        spread = float(top) - float(low)
    # A float ε, a float tol and an int max_iter in range pass without the checks' calls:
    # after the caller's torch work each call costs several times its own time here (its
    # code has gone cold), 2-3 µs in all.
    if not (epsilon.__class__ is float and 0.0 < epsilon < math.inf):
        epsilon = check_positive(epsilon, "epsilon")
    if not (tol.__class__ is float and max_iter.__class__ is int and 0.0 <= tol < math.inf
            and max_iter >= 1):
        tol, max_iter = _check_solver(tol, max_iter)
    shifted = r - top
    best = shifted == 0
    count = int(xp.count_nonzero(best))
    if spread == 0.0 or epsilon >= math.log(n / count) - tol:
        weights = torch.as_tensor(best, device=rewards.device).to(rewards.dtype) / count
        return weights, rewards.new_zeros(())
    # In [-1, 0] with maximum 0: the solve is scale- and offset-free, and exp never overflows.
    values = shifted / spread
    log_n = math.log(n)

    # Each evaluation writes into the same two buffers (w's is returned as the weights), which
    # the first allocates (out=None); it reads ``values`` itself, since x = 0 scales them by
    # exactly 1. The loop is written out, not split into helpers: their calls took 3 µs of
    # the loop's ~50.
    a: Any = None  # an ndarray, or a tensor off the CPU
    w: Any = None
    multiply, subtract, exp, log, exp_of = xp.multiply, xp.subtract, xp.exp, math.log, math.exp
    lo, hi = -math.inf, math.inf  # KL(lo) > ε > KL(hi); KL falls as x grows
    x = 0.0
    for iteration in range(max_iter + 1):  # max_iter steps, each after an evaluation
        # R / η with η = spread · e^x
        scaled = multiply(values, exp_of(-x), out=a) if iteration else values
        w = exp(scaled, out=w)
        total = float(total_of(w))  # >= 1: the best episode has a = 0
        w /= total
        # ndarray.dot: the same BLAS ddot as w @ a, without matmul's gufunc set-up (1 µs
        # less of about 2, twice per Newton step)
        mean = float(w.dot(scaled))
        gap = mean - log(total) + log_n - epsilon  # KL(d ‖ uniform) - ε
        if abs(gap) <= tol:
            break
        if iteration == max_iter:
            warnings.warn(
                f"reps_weights did not converge in max_iter={max_iter} Newton steps: "
                f"|KL(d || uniform) - epsilon| = {abs(gap):.3g} > tol = {tol:g}",
                RuntimeWarning, stacklevel=2)
            break
        a = subtract(scaled, mean, out=a)  # dKL/dx = -Var_d(a)
        a *= a
        var = float(w.dot(a))
        if gap > 0:
            lo = x
        else:
            hi = x
        step = gap / max(var, 1e-300)  # Newton on KL(x) - ε
        step = max(min(step, 2.0), -2.0)
        x_new = x + step
        if not lo < x_new < hi:
            x_new = 0.5 * (lo + hi) if math.isfinite(lo) and math.isfinite(hi) else x + 2 * (
                1.0 if gap > 0 else -1.0)
        x = x_new
    value = spread * math.exp(x) * unit  # η of the rewards as given (may round to inf)
    if on_cpu:  # float64; η through NumPy too: torch.scalar_tensor cost 6 µs after the loop
        weights, eta = torch.from_numpy(w), torch.from_numpy(np.array(value))
    else:
        weights = w
        eta = torch.scalar_tensor(value, dtype=weights.dtype, device=weights.device)
    if weights.dtype != rewards.dtype:
        weights, eta = weights.to(rewards.dtype), eta.to(rewards.dtype)
    return weights, eta


def _check_features(features, rewards: torch.Tensor) -> torch.Tensor:
    """``features`` (N, F), F ≥ 1, finite, in the rewards' dtype (N of ``rewards``)."""
    features = as_finite_tensor(features, "features", dtype=rewards.dtype)
    n = rewards.numel()
    if features.dim() != 2 or features.shape[0] != n or not features.shape[1]:
        raise ValueError(f"features must have shape ({n}, F) with F >= 1, got "
                         f"{tuple(features.shape)}")
    return features


def creps_dual(eta, v, rewards, features, epsilon):
    """The contextual REPS dual g(η, v) (for checks): scalar ``eta``, ``v`` of shape (F,)."""
    rewards = _check_rewards(rewards)
    epsilon = check_positive(epsilon, "epsilon")
    features = _check_features(features, rewards)
    v = as_finite_tensor(v, "v", dtype=rewards.dtype)
    if v.shape != features.shape[1:]:
        raise ValueError(f"v must have shape ({features.shape[1]},), one coefficient per "
                         f"feature, got {tuple(v.shape)}")
    eta = _check_temperature(eta, rewards.dtype)
    if eta.dim():
        raise ValueError(f"eta must be a scalar here, got shape {tuple(eta.shape)}")
    eta = float(eta)
    a = (rewards - features @ v) / eta
    lse = torch.logsumexp(a, 0) - math.log(rewards.numel())
    return eta * epsilon + v @ features.mean(0) + eta * lse


def creps_weights(rewards, features, epsilon: float, *, tol: float = 1e-9,
                  max_iter: int = 200):
    r"""Weights, temperature and context baseline of contextual REPS.

    Parameters
    ----------
    rewards : tensor (N,)
    features : tensor (N, F)
        Context features Φ_i; constant, collinear or superfluous columns are allowed.
    epsilon : float

    Returns
    -------
    weights : tensor (N,)
        d_i ∝ exp((R_i - vᵀΦ_i)/η); Σ d_i Φ_i = Φ̂ and KL(d ‖ u) = ε at the optimum.
    eta : tensor ()
    v : tensor (F,)
        The baseline's coefficients. Entries of constant features (the trailing 1) and of
        collinear ones are not identified by the dual — any value gives the same weights —
        and the minimum-norm choice is returned (0 for a constant feature).
    """
    rewards = _check_rewards(rewards)
    epsilon = check_positive(epsilon, "epsilon")
    tol, max_iter = _check_solver(tol, max_iter)
    features = _check_features(features, rewards)
    n = rewards.numel()
    F = features.shape[1]
    # Work in float64 on the inputs' device, on centred, scaled features and rewards in
    # [-1, 0]: the Φ̂ term cancels against the shift inside the log-sum-exp, and the
    # remaining problem is scale-free (rewards are first divided by their largest magnitude,
    # so no intermediate overflows even for rewards near the float64 limit).
    magnitude = rewards.abs().max().to(torch.float64)
    unit = rewards.to(torch.float64) / magnitude.clamp_min(torch.finfo(torch.float64).tiny)
    unit_spread = float(unit.max() - unit.min())
    if unit_spread == 0.0:
        weights = rewards.new_full((n,), 1.0 / n)
        return weights, rewards.new_zeros(()), rewards.new_zeros(F)
    spread = unit_spread * float(magnitude)  # max R - min R, the dual's natural scale
    features64 = features.to(torch.float64)
    centred = features64 - features64.mean(0)
    col_scale = centred.std(0) if n > 1 else torch.ones_like(centred[0])
    active = col_scale > 1e-12 * col_scale.max().clamp_min(1e-300)
    X = centred[:, active] / col_scale[active]
    r = (unit - unit.max()) / unit_spread
    k = X.shape[1]
    log_n = math.log(n)

    def evaluate(params):
        eta, v = params[0], params[1:]
        a = (r - X @ v) / eta
        lse = torch.logsumexp(a, 0)
        value = eta * (epsilon + lse - log_n)
        w = torch.exp(a - lse)
        return value, a, w, lse

    params = torch.zeros(k + 1, dtype=torch.float64, device=X.device)
    params[0] = 1.0
    value, a, w, lse = evaluate(params)
    damping = 1e-6

    def moments():
        """E_d[a], E_d[Φ] and the dual's gradient (ε − KL(d ‖ u), Φ̂ − E_d[Φ]) at (a, w)."""
        a_mean, feature_mean = w @ a, w @ X
        kl = a_mean - lse + log_n  # the log-sum-exp of a is the evaluation's
        return a_mean, feature_mean, torch.cat([(epsilon - kl).reshape(1), -feature_mean])

    converged = False
    for _ in range(max_iter):
        eta = params[0]
        a_mean, feature_mean, grad = moments()
        residual = float(grad.abs().max())
        if residual <= tol:
            converged = True
            break
        Z = torch.cat([(a - a_mean).unsqueeze(1), X - feature_mean], 1)  # centred [a, Φ]
        hessian = (Z.T * w) @ Z / eta
        scale = hessian.diagonal().clamp_min(1e-12)
        # The scalar tests on Python floats: the same float64 sums, without a tensor
        # operation and a read each (at F = 5 most of a step is such per-call costs). η and
        # the dual's value change only when a trial is taken, which ends the trials.
        eta_now, old_value = eta.item(), value.item()
        accepted = False
        for _ in range(30):
            system = hessian + damping * torch.diag(scale)
            step = -lstsq(system, grad.unsqueeze(1)).squeeze(1)
            eta_step = step[0].item()
            if eta_now + eta_step <= 0:  # keep η > 0: shrink at most tenfold per step
                step = step * (0.9 * eta_now / -eta_step)
            trial = params + step
            trial_value, trial_a, trial_w, trial_lse = evaluate(trial)
            if trial_value.item() <= old_value + 1e-15 * abs(old_value):
                params, value, a, w, lse = trial, trial_value, trial_a, trial_w, trial_lse
                damping = max(damping / 3.0, 1e-12)
                accepted = True
                break
            damping *= 4.0
        if not accepted:
            break
    if not converged:
        residual = float(moments()[2].abs().max())
        # Rounding leaves ~1e-9 in the gradient where no step can lower the dual further;
        # only a larger residual means the weights are off their bound.
        if residual > max(tol, _CREPS_STALL):
            reason = "no step lowered the dual" if not accepted else f"max_iter={max_iter}"
            warnings.warn(
                f"creps_weights did not converge ({reason}): the dual's gradient residual "
                f"(KL - epsilon and the feature match) is {residual:.3g} > tol = {tol:g}",
                RuntimeWarning, stacklevel=2)
    temperature = float(params[0]) * spread
    v = torch.zeros(F, dtype=torch.float64, device=X.device)
    v[active] = params[1:] * spread / col_scale[active]
    # The weights of the scaled problem are the weights: softmax ignores the shift.
    return w.to(rewards.dtype), rewards.new_tensor(temperature), v.to(rewards.dtype)
