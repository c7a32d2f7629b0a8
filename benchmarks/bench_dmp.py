"""DMP closed form and via-point conditioning: speed as ratios against same-run baselines.

Run: ``python benchmarks/bench_dmp.py`` (add ``--threads N``; default 1 thread, which is
what the rollouts use and gives stable timings on a 2-core machine).
"""

from __future__ import annotations

import numpy as np
import torch
from _timing import header, report, set_threads, timeit, timeit_pair

from vptorch import DMP, DMPPolicy, ViaPoint, observation_model
from vptorch.dmp import _nbytes


def euler_rollout(dmp: DMP, theta, y0, duration, dt):
    """A batched torch Euler integration of Eq. (1): the per-step baseline."""
    K1 = dmp.num_basis + 1
    blocks = theta.unflatten(-1, (dmp.num_dofs, K1))
    y, v = y0.expand(theta.shape[:-1] + y0.shape).clone(), torch.zeros_like(blocks[..., 0])
    tau2 = dmp.tau**2
    steps = int(round(duration / dt))
    times = torch.arange(steps, dtype=theta.dtype) * dt
    u = dmp.basis(times)  # (steps, K + 1)
    out = []
    for n in range(steps):
        forcing = blocks @ u[n]  # αβ g + f(z)
        acc = tau2 * forcing - tau2 * dmp.alpha * dmp.beta * y - dmp.tau * dmp.alpha * v
        y, v = y + dt * v, v + dt * acc
        if n % 10 == 0:
            out.append(y)
    return torch.stack(out, -2)


def per_dof_blocks(dmp, prior, vias) -> torch.Tensor:
    """The matrices conditioning factorises, rebuilt from the public observation model:
    per DoF d, [I, 0; G_d J, w_d] (P_d + R_d, P_d + 1) with G_d = S^{-1/2} H_d L_d and
    w_d the whitened innovation (every via-point here observes both DoFs)."""
    H, c, B, noise = observation_model(dmp, vias, prior.y0)
    D, P = dmp.num_dofs, dmp.num_params // dmp.num_dofs
    blocks = []
    for d in range(D):
        rows, cols = torch.arange(d, H.shape[0], D), slice(d * P, (d + 1) * P)
        Hd, inv_std = H[rows][:, cols], noise[rows].rsqrt().unsqueeze(-1)
        gj = (Hd @ prior.scale_tril[cols, cols]).flip(-1) * inv_std
        w = (B[rows, -1] - c[rows] - Hd @ prior.mean[cols]).unsqueeze(-1) * inv_std
        top = torch.eye(P, P + 1, dtype=H.dtype)
        blocks.append(torch.cat([top, torch.cat([gj, w], -1)]))
    return torch.stack(blocks)


def qr_route(dmp, prior, vias, t_joint: float, t_one_shot: float) -> None:
    """What is left of the 1x goal: the QR of the per-DoF blocks, by torch (MKL's geqrf)
    and by LAPACK's triangular-pentagonal QR (dtpqrt, through scipy), which skips the
    identity on top. Not used: other arithmetic, so every stored run would move in its
    last digits and need rerunning (benchmarks/README.md); measured here as the route."""
    from scipy.linalg import lapack

    stacked = per_dof_blocks(dmp, prior, vias)
    P = stacked.shape[-1] - 1
    top = np.zeros((P + 1, P + 1))
    top[:P, :P] = np.eye(P)
    lowers = [np.asfortranarray(b[P:].numpy()) for b in stacked]

    def tpqrt():
        return [lapack.dtpqrt(0, 16, top, lower)[0] for lower in lowers]

    t_tpqrt, t_geqrf = timeit_pair(tpqrt, lambda: torch.geqrf(stacked), number=50, repeat=15)
    report("  of which: torch.geqrf of the 2 per-DoF blocks (111, 62)", t_geqrf)
    report("  LAPACK dtpqrt (scipy, nb 16) of the same blocks", t_tpqrt, baseline=t_geqrf,
           baseline_name="geqrf")
    ours = torch.geqrf(stacked)[0][:, :P].triu()
    theirs = torch.from_numpy(np.stack(tpqrt()))[:, :P]
    signs = (ours.diagonal(dim1=-2, dim2=-1) * theirs.diagonal(dim1=-2, dim2=-1)).sign()
    agree = float((ours - signs.unsqueeze(-1) * theirs).abs().max() / ours.abs().max())
    projected = (t_joint - t_geqrf + t_tpqrt) / t_one_shot
    print(f"   their R factors agree to {agree:.1e} (relative, up to row signs); conditioning "
          f"with dtpqrt would take about {projected:.2f}x the one-shot dense solve (not used)")


def main() -> None:
    set_threads(__doc__)
    header("DMP closed form: 150 samples x 7 DoF x 6 basis x 100 times")

    dmp = DMP(7, 6)
    times = dmp.time_grid(100)
    theta = torch.randn(150, dmp.num_params, dtype=torch.float64) * 50
    y0 = torch.zeros(7, dtype=torch.float64)
    dmp.positions(theta, times, y0)  # fill the cache
    block_t = dmp.basis_map(times).T.contiguous()
    flat = theta.reshape(150 * 7, 7)
    t_pos, t_gemm = timeit_pair(lambda: dmp.positions(theta, times, y0), lambda: flat @ block_t,
                                number=100, repeat=30)
    t_euler = timeit(lambda: euler_rollout(dmp, theta, y0, 1.0, 1e-3), number=1, repeat=3)
    report("bare GEMM of the same shape", t_gemm)
    report("positions (cached grid)", t_pos, baseline=t_gemm, baseline_name="GEMM",
           target="<= 1.5x the time of the GEMM")
    # The GEMM positions itself runs: θ with the start state (y0, ẏ0) as 2 more columns.
    augmented = torch.cat([theta.unflatten(-1, (7, 7)), torch.zeros(150, 7, 2,
                                                                   dtype=torch.float64)], -1)
    rows_t = dmp.affine_rows(times).mT
    t_pos_9, t_gemm_9 = timeit_pair(lambda: dmp.positions(theta, times, y0),
                                    lambda: augmented @ rows_t, number=100, repeat=30)
    report("  (its own 9-column GEMM, for the overhead)", t_gemm_9)
    report("  positions against that GEMM", t_pos_9, baseline=t_gemm_9,
           baseline_name="9-column GEMM")
    report("batched torch Euler roll-out, dt = 1 ms", t_euler)
    print(f"   closed form vs Euler: {t_euler / t_pos:.0f}x faster (target >= 50x)")
    y_exact = dmp.positions(theta, times, y0)
    y_euler = euler_rollout(dmp, theta, y0, 1.0 + 1e-3, 1e-3)[..., :100, :]
    err = (y_euler - y_exact).abs().max() / y_exact.abs().max()
    print(f"   Euler's relative error against the closed form: {err:.2e}")

    def build():
        dmp._cache.clear()
        dmp.basis_map(times)

    report("building the map for the 100-step grid", timeit(build, number=5),
           target="<= 50 ms")

    big = DMP(7, 60)
    grid_times = big.time_grid(10_000)
    big.basis_map(grid_times)
    mib = sum(_nbytes(g) for g in big._cache.values()) / 2**20
    print(f"   map for T = 10,000, D = 7, K = 60: {mib:.2f} MiB stored (target <= 10 MB)")

    header("Conditioning a 2-DoF, 60-basis policy on 50 via-points")
    dmp = DMP(2, 60)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5,
                                 y0=torch.zeros(2, dtype=torch.float64))
    ts = np.linspace(0.02, 1.0, 50)
    vias = [ViaPoint(t, [np.sin(6 * t), np.cos(3 * t)], 1e-4) for t in ts]

    def one_by_one_dense():
        cov = prior.covariance_matrix.clone()
        mean = prior.mean.clone()
        for via in vias:
            M, c = dmp.linear_map(torch.tensor([via.time], dtype=torch.float64), prior.y0)
            H = M[0]
            gain = cov @ H.T @ torch.linalg.inv(H @ cov @ H.T + torch.diag(via.variance))
            mean = mean + gain @ (via.position - c[0] - H @ mean)
            cov = cov - gain @ H @ cov
        return mean, cov

    t_dense = timeit(one_by_one_dense, number=5)
    report("one by one, dense inverses", t_dense)

    def one_shot_dense():
        """The floor: one dense solve on the same observation matrix H (R, P),
        Cholesky of H Σ Hᵀ + S, then the posterior mean and covariance (Eqs. 20-21)."""
        H, c, B, noise = observation_model(dmp, vias, prior.y0)
        S = prior.covariance_matrix
        HS = H @ S
        L = torch.linalg.cholesky(HS @ H.T + torch.diag(noise))
        gain = torch.cholesky_solve(HS, L)  # (H Σ Hᵀ + S)⁻¹ H Σ
        mean = prior.mean + gain.T @ (B[:, -1] - c - H @ prior.mean)
        return mean, S - HS.T @ gain

    t_joint, t_one_shot = timeit_pair(lambda: prior.condition(vias), one_shot_dense,
                                      number=20, repeat=30)
    report("one shot, dense Cholesky of H Σ Hᵀ + S", t_one_shot)
    mean_1, cov_1 = one_shot_dense()
    posterior = prior.condition(vias)
    print(f"   one-shot vs vptorch: mean differs by "
          f"{(mean_1 - posterior.mean).abs().max():.2e}, covariance by "
          f"{(cov_1 - posterior.covariance_matrix).abs().max():.2e} (the one-shot's error: "
          "vptorch's matches 50-digit arithmetic to 1e-13, tests/test_viapoints.py)")
    report("joint, square-root (vptorch)", t_joint, baseline=t_one_shot,
           baseline_name="one-shot dense", target="<= 1x the one-shot dense solve")
    print(f"   vptorch is {t_dense / t_joint:.1f}x faster than one by one with dense inverses")
    qr_route(dmp, prior, vias, t_joint, t_one_shot)
    # After policy search the DoFs are correlated: no per-DoF split, one 122-dim update.
    rng = np.random.default_rng(0)
    X = torch.tensor(rng.normal(size=(dmp.num_params, dmp.num_params)), dtype=torch.float64)
    correlated = DMPPolicy(dmp, prior.mean_matrix, prior.covariance_matrix + X @ X.T,
                           y0=prior.y0)
    t_correlated = timeit(lambda: correlated.condition(vias), number=50)
    report("joint, correlated DoFs (no per-DoF split)", t_correlated, baseline=t_dense,
           baseline_name="one-by-one dense")
    header("A via-point at an uncertain time (33-node grid) against one at a fixed time")
    policy = prior.condition(vias[::5])  # a taught policy, as a correction would meet it
    fixed_via = ViaPoint(0.5, [0.2, 0.3], 1e-2)
    blurred_via = ViaPoint(0.5, [0.2, 0.3], 1e-2, time_std=0.05)
    t_blurred, t_fixed = timeit_pair(lambda: policy.condition([blurred_via]),
                                     lambda: policy.condition([fixed_via]), number=10, repeat=20)
    report("fixed time", t_fixed)
    report("time ~ N(0.5, 0.05²), 33 Gauss-Legendre nodes", t_blurred, baseline=t_fixed,
           baseline_name="fixed time", target="<= 10x the fixed time")
    mean_d, cov_d = one_by_one_dense()
    eig = torch.linalg.eigvalsh(cov_d).min().item()
    diag = prior.condition(vias).scale_tril.diagonal().min()
    print(f"   smallest eigenvalue of the dense one-by-one covariance: {eig:.3e}; "
          f"vptorch's Cholesky diagonal min: {diag:.3e}")
    header("Near-exact via-points (σ_y = 1e-30): the covariance form against the information form")
    exact_vias = [ViaPoint(0.3, [0.2, 0.3], 1e-30), ViaPoint(0.7, [0.5, 0.1], 1e-30)]
    loose_vias = [ViaPoint(0.3, [0.2, 0.3], 1e-2), ViaPoint(0.7, [0.5, 0.1], 1e-2)]
    t_exact, t_loose = timeit_pair(lambda: prior.condition(exact_vias),
                                   lambda: prior.condition(loose_vias), number=20, repeat=20)
    report("2 via-points, σ_y = 1e-2 (information form)", t_loose)
    report("2 via-points, σ_y = 1e-30 (covariance form)", t_exact, baseline=t_loose,
           baseline_name="information form")

    header("A mixture of 4 on one via-point (the obstacle studio's drag) against its 4 components")
    from vptorch import MixturePolicy
    from vptorch.envs import ObstacleTask

    obstacle = ObstacleTask()
    start = DMPPolicy.from_prior(obstacle.dmp, goal_variance=0.01, weight_variance=400.0,
                                 y0=obstacle.y0, goal_mean=[1.0, 0.0])
    mixture = MixturePolicy.around_samples(start, 4, generator=torch.Generator().manual_seed(0))
    drag = ViaPoint(0.11, [0.5, 0.25], 6.25e-6)
    t_mixture, t_parts = timeit_pair(
        lambda: mixture.condition([drag]),
        lambda: [c.condition([drag]) for c in mixture.components], number=20, repeat=20)
    report("the 4 components, each conditioned", t_parts)
    report("the mixture (posteriors and their evidence)", t_mixture, baseline=t_parts,
           baseline_name="the components")
    unsure = ViaPoint(0.11, [0.5, 0.25], 6.25e-6, time_std=0.05)
    t_unsure = timeit(lambda: mixture.condition([unsure], max_components=8), number=5)
    report("the same at an uncertain time (σ_t = 0.05 s, 8 kept)", t_unsure, baseline=t_mixture,
           baseline_name="a fixed time")


if __name__ == "__main__":
    main()
