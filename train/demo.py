"""Condition a 2-D DMP policy on a few taught via-points and plot it before and after.

    python train/demo.py --out results/demo.png

Prints, for the prior and the posterior, the mean trajectory's distance to each via-point
and the trajectory's standard deviation there; writes a PNG with mean ± 2σ bands and
samples over time for each DoF, and the 2-D paths.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (the option types the train/ scripts share)

from vptorch import DMP, DMPPolicy, ViaPoint  # noqa: E402


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--out", default="results/demo.png", help="PNG to write")
    parser.add_argument("--seed", type=common.seed, default=0)
    parser.add_argument("--samples", type=common.at_least(1), default=12,
                        help="sample paths to draw")
    parser.add_argument("--variance", type=common.positive_float, default=1e-4,
                        help="σ_y of the via-points")
    args = parser.parse_args(argv)
    common.check_out(parser, args.out, example="demo.png")

    dmp = DMP(num_dofs=2, num_basis=20)
    # The paper's letter-task prior (Sec. 4.2.1): wide, so the via-points shape the policy.
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5,
                                 y0=torch.zeros(2, dtype=torch.float64))
    # A teacher's keyframes along a loop: (time, x, y).
    keyframes = [(0.2, 0.5, 0.6), (0.45, 1.2, 0.2), (0.7, 0.6, -0.5), (1.0, 0.0, 0.0)]
    vias = [ViaPoint(t, [x, y], args.variance) for t, x, y in keyframes]
    posterior = prior.condition(vias)

    times = dmp.time_grid(200)
    via_times = torch.tensor([k[0] for k in keyframes], dtype=torch.float64)
    targets = torch.tensor([k[1:] for k in keyframes], dtype=torch.float64)
    summary = {}
    for name, policy in (("prior", prior), ("posterior", posterior)):
        mean, cov = policy.trajectory_moments(via_times)
        dist = (mean - targets).norm(dim=-1)
        std = cov.diagonal(dim1=-2, dim2=-1).sqrt().max(-1).values
        summary[name] = {"distance": dist.tolist(), "std": std.tolist()}
        print(f"{name:>9}: distance of the mean to each via-point "
              + " ".join(f"{d:.4f}" for d in dist.tolist())
              + " | std there " + " ".join(f"{s:.4f}" for s in std.tolist()))

    generator = torch.Generator().manual_seed(args.seed)
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
    for row, (name, policy) in enumerate((("prior", prior), ("posterior", posterior))):
        mean, cov = policy.trajectory_moments(times)
        std = cov.diagonal(dim1=-2, dim2=-1).sqrt()
        paths = policy.sample_trajectories(times, (args.samples,), generator=generator)
        for dof in range(2):
            ax = axes[row, dof]
            ax.fill_between(times, mean[:, dof] - 2 * std[:, dof], mean[:, dof] + 2 * std[:, dof],
                            alpha=0.25, label="mean ± 2σ")
            ax.plot(times, paths[..., dof].T, lw=0.6, color="0.5")
            ax.plot(times, mean[:, dof], lw=2, label="mean")
            ax.plot(via_times, targets[:, dof], "k*", ms=10, label="via-points")
            ax.set(title=f"{name}: DoF {dof}", xlabel="t [s]")
            if name == "prior":
                ax.set_ylim(-3, 3)
        ax = axes[row, 2]
        ax.plot(paths[..., 0].T, paths[..., 1].T, lw=0.6, color="0.5")
        ax.plot(mean[:, 0], mean[:, 1], lw=2)
        ax.plot(targets[:, 0], targets[:, 1], "k*", ms=10)
        ax.set(title=f"{name}: path", xlabel="y₀", ylabel="y₁", aspect="equal")
        if name == "prior":
            ax.set(xlim=(-3, 3), ylim=(-3, 3))
    axes[0, 0].legend(loc="upper left")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    worst = max(summary["posterior"]["distance"])
    print(f"posterior passes every via-point within {worst:.4f} "
          f"(σ_y = {args.variance:g}, i.e. σ = {math.sqrt(args.variance):.4f}); figure: {out}")
    return summary


if __name__ == "__main__":
    main()
