"""REPS duals and updates: speed against scipy.optimize on the same dual, in the same run;
and a matched-budget comparison of REPS against CMA-ES on the 49-dim quadratic task.

Run: ``python benchmarks/bench_reps.py`` (``--threads N``, default 1).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from _timing import header, report, set_threads, timeit, timeit_pair
from scipy.optimize import minimize, minimize_scalar

from vptorch import DMP, DMPPolicy, LinearGaussian, PolicySearch
from vptorch.objectives import (
    creps_weights,
    decoupled_kl_update,
    kl_bounded_update,
    reps_weights,
    weighted_fit,
)


def scipy_reps(R, epsilon):
    """The episodic dual minimised by scipy's bounded scalar search over log η."""
    shift = R.max()

    def dual(log_eta):
        eta = math.exp(log_eta)
        a = (R - shift) / eta
        m = a.max()
        return eta * epsilon + eta * (math.log(np.mean(np.exp(a - m))) + m)

    span = R.max() - R.min()
    res = minimize_scalar(dual, bounds=(math.log(span) - 20, math.log(span) + 20),
                          method="bounded", options={"xatol": 1e-10})
    eta = math.exp(res.x)
    w = np.exp((R - shift) / eta)
    return w / w.sum(), eta


def scipy_creps(R, X, epsilon):
    """The contextual dual minimised by scipy's L-BFGS-B with the analytic gradient."""
    mean = X.mean(0)
    shift = R.max()

    def dual(p):
        eta, v = p[0], p[1:]
        a = (R - shift - X @ v) / eta
        m = a.max()
        w = np.exp(a - m)
        s = w.sum()
        w /= s
        kl = w @ a - (math.log(s / len(R)) + m)
        value = eta * epsilon + v @ mean + eta * (math.log(s / len(R)) + m)
        return value, np.r_[epsilon - kl, mean - w @ X]

    x0 = np.r_[R.std(), np.zeros(X.shape[1])]
    bounds = [(1e-8, None)] + [(None, None)] * X.shape[1]
    res = minimize(dual, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"gtol": 1e-10, "ftol": 1e-15, "maxiter": 1000})
    return res.x


def dense_kl_bounded_update(old, mean_matrix, covariance_matrix, bound, context,
                            iterations=40):
    """The single-bound M-step with torch's Gaussian KL (a Cholesky per trial step)."""
    old_A, old_S = old.mean_matrix, old.unbroadcasted_scale_tril @ old.unbroadcasted_scale_tril.mT
    reference = LinearGaussian(old_A, scale_tril=old.unbroadcasted_scale_tril, context=context)

    def kl(alpha):
        pi = LinearGaussian(old_A + alpha * (mean_matrix - old_A),
                            (1 - alpha) * old_S + alpha * covariance_matrix, context=context)
        return float(torch.distributions.kl_divergence(pi, reference).mean())

    lo, hi = 0.0, 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if kl(mid) <= bound else (lo, mid)
    return lo


def cma_on_quadratic(budget, seed):
    import cma

    dmp = DMP(7, 6)
    target = np.linspace(-1, 1, dmp.num_params)
    es = cma.CMAEvolutionStrategy(np.zeros(dmp.num_params), 1.0,
                                  {"seed": seed + 1, "verbose": -9, "popsize": 150,
                                   "maxfevals": budget})
    while not es.stop():
        xs = es.ask()
        es.tell(xs, [float(((np.asarray(x) - target) ** 2).sum()) for x in xs])
    return -float(((es.result.xfavorite - target) ** 2).sum())


def main() -> None:
    set_threads(__doc__)
    rng = np.random.default_rng(0)

    header("REPS dual, N = 150")
    R = rng.normal(size=150) * 10
    Rt = torch.tensor(R)
    t_ours = timeit(lambda: reps_weights(Rt, 0.5), number=200)
    t_scipy = timeit(lambda: scipy_reps(R, 0.5), number=20)
    w_ours, eta_ours = reps_weights(Rt, 0.5)
    _, eta_scipy = scipy_reps(R, 0.5)
    report("scipy minimize_scalar on the dual", t_scipy)
    report("reps_weights", t_ours, baseline=t_scipy, baseline_name="scipy", target="<= 0.3 ms")
    print(f"   η: ours {eta_ours.item():.10g}, scipy {eta_scipy:.10g}")

    theta = torch.tensor(rng.normal(size=(150, 49)))

    def update():
        w, _ = reps_weights(Rt, 0.5)
        return weighted_fit(theta, w)

    w_fixed = torch.full((150,), 1 / 150, dtype=torch.float64)
    centred = theta - w_fixed @ theta
    t_update, t_scatter = timeit_pair(update, lambda: (centred.T * w_fixed) @ centred,
                                      number=100, repeat=20)
    report("weighted scatter (R - m)ᵀ D (R - m), 150 x 49", t_scatter)
    report("whole REPS update (dual + weighted fit, 49 dims)", t_update,
           baseline=t_scatter, baseline_name="the scatter", target="<= 5x the scatter")

    header("Contextual REPS dual, N = 150, F = 5")
    X = np.c_[rng.uniform(-1, 1, size=(150, 4)), np.ones(150)]
    Rc = -10 * (X[:, 0] - 0.3) ** 2 + X[:, 1] + rng.normal(size=150)
    Xt, Rct = torch.tensor(X), torch.tensor(Rc)
    # Alternating rounds, so that the VM's drift does not enter the ratio.
    t_ours, t_scipy = timeit_pair(lambda: creps_weights(Rct, Xt, 0.5),
                                  lambda: scipy_creps(Rc, X, 0.5), number=10, repeat=10)
    report("scipy L-BFGS-B (analytic gradient)", t_scipy)
    report("creps_weights (Newton, analytic Hessian)", t_ours, baseline=t_scipy,
           baseline_name="scipy", target="<= 2 ms")

    header("KL-bounded M-step, the letters' size: P = 122, F = 5, N = 150")
    P, F = 122, 5
    context = torch.cat([torch.tensor(rng.uniform(0.4, 1.4, size=(150, F - 1))),
                         torch.ones(150, 1, dtype=torch.float64)], 1)
    B = torch.tensor(rng.normal(size=(P, P)))
    old = LinearGaussian(torch.tensor(rng.normal(size=(P, F))), B @ B.T / P + torch.eye(P),
                         context=context)
    theta = old.sample(generator=torch.Generator().manual_seed(0))
    fit_A, fit_S = weighted_fit(theta, torch.full((150,), 1 / 150, dtype=torch.float64),
                                context, min_variance=1e-6)
    t_dense = timeit(lambda: dense_kl_bounded_update(old, fit_A, fit_S, 4.0, context),
                     number=3)
    t_joint = timeit(lambda: kl_bounded_update(old, fit_A, fit_S, 4.0, context=context),
                     number=20)
    t_split = timeit(lambda: decoupled_kl_update(old, fit_A, fit_S, 4.0, 1.0, context=context),
                     number=20)
    alpha_dense = dense_kl_bounded_update(old, fit_A, fit_S, 4.0, context)
    alpha = kl_bounded_update(old, fit_A, fit_S, 4.0, context=context)[2]
    report("bisection with torch's KL (a Cholesky per step)", t_dense)
    report("kl_bounded_update (one eigensolve)", t_joint, baseline=t_dense,
           baseline_name="dense", target="<= 3 ms")
    report("decoupled_kl_update (one eigensolve)", t_split, baseline=t_dense,
           baseline_name="dense", target="<= 3 ms")
    print(f"   α: ours {alpha:.12f}, dense {alpha_dense:.12f}")

    header("A mixture's update: K = 4 components, P = 18, 100 episodes (the obstacle task)")
    from vptorch import MixturePolicy, MixtureREPS
    from vptorch.envs import ObstacleTask

    obstacle = ObstacleTask()
    start = DMPPolicy.from_prior(obstacle.dmp, goal_variance=0.01, weight_variance=400.0,
                                 y0=obstacle.y0, goal_mean=[1.0, 0.0])
    mixture = MixturePolicy.around_samples(start, 4, generator=torch.Generator().manual_seed(0))
    for rule in ("per_component", "em"):
        method = MixtureREPS(1.0, update=rule, fit_options={"min_variance": 1e-6})
        episodes = method.sample(mixture, 100, torch.Generator().manual_seed(1))
        owners = method.owners
        returns = obstacle(episodes)
        if rule == "per_component":
            groups = [(episodes[owners == k], returns[owners == k]) for k in range(4)]

            def separate(groups=groups):
                """The work it contains: K single-Gaussian REPS updates on their episodes."""
                return [weighted_fit(th, reps_weights(r, 1.0)[0], min_variance=1e-6)
                        for th, r in groups]
        else:
            def separate(episodes=episodes, returns=returns):
                """One REPS dual and K weighted fits of all episodes."""
                w = reps_weights(returns, 1.0)[0]
                return [weighted_fit(episodes, w, min_variance=1e-6) for _ in range(4)]
        t_mix, t_sep = timeit_pair(
            lambda m=method, e=episodes, r=returns, o=owners: m.update(mixture, e, r, owners=o),
            separate, number=20, repeat=15)
        label = "K REPS updates on their own episodes" if rule == "per_component" else \
            "one dual and K weighted fits"
        report(label, t_sep)
        report(f"MixtureREPS(update={rule!r}).update", t_mix, baseline=t_sep,
               baseline_name="those")

    header("Matched budget on the 49-dim quadratic: 30 iterations x 150 samples, 5 seeds")
    dmp = DMP(7, 6)
    target = torch.linspace(-1, 1, dmp.num_params, dtype=torch.float64)

    def task(th):
        return -(th - target).pow(2).sum(-1)

    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0,
                                 y0=torch.zeros(7, dtype=torch.float64))
    variants = (("REPS (paper)", {}), ("REPS, KL-bounded M-step 1.0", {"kl_bound": 1.0}),
                ("REPS, decoupled bounds 1.0 / 0.5", {"kl_bound": 1.0,
                                                       "covariance_kl_bound": 0.5}))
    for name, kwargs in variants:
        finals = []
        for seed in range(5):
            search = PolicySearch(prior, task, samples=150, epsilon=0.5, seed=seed, **kwargs)
            search.run(30, progress=False)
            finals.append(search.rewards[-1])
        print(f"   {name:<34s} final reward of the mean: {np.mean(finals):9.4f} "
              f"± {np.std(finals):.4f}")
    finals = [cma_on_quadratic(30 * 150, seed) for seed in range(5)]
    print(f"   {'CMA-ES (cma, popsize 150, σ0 = 1)':<34s} final reward of the mean: "
          f"{np.mean(finals):9.4f} ± {np.std(finals):.4f}")
    print("   (initial reward -17.01; reported, not tuned)")


if __name__ == "__main__":
    main()
