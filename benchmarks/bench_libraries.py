"""Our code against the maintained library that could replace it, in the same run.

    python benchmarks/bench_libraries.py [--threads N]

- Inverse kinematics of the insertion via-point (peg down over the hole): our damped least
  squares (``ArmKinematics.inverse``) against pytorch-kinematics' ``PseudoInverseIK``.
- The rasteriser's disc dilation (150 pen paths of the letter task): our row-wise OR of
  shifted slices against ``F.conv2d`` with the disc as kernel and ``F.max_pool2d`` (exact
  only where the disc fills its square).

A library replaces ours where it is as exact and at least as fast; the figures say which.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from _timing import header, report, set_threads, timeit


def inverse_kinematics() -> None:
    import pytorch_kinematics as pk

    from vptorch.envs.insertion import PEG_DOWN, BoxGeometry
    from vptorch.kinematics import ArmKinematics

    header("IK: the peg pointing down, 3 cm over the hole")
    kinematics = ArmKinematics()
    box = BoxGeometry()
    target = torch.tensor(box.goal, dtype=torch.float64) + torch.tensor([0, 0, box.lid + 0.03])
    down = torch.tensor(PEG_DOWN, dtype=torch.float64)
    guess = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0], dtype=torch.float64)

    def ours():
        return kinematics.inverse(target, down, q0=guess)[0]

    limits = torch.stack([kinematics.lower, kinematics.upper], -1)
    solver = pk.PseudoInverseIK(kinematics.chain, retry_configs=guess[None],
                                joint_limits=limits, max_iterations=300, pos_tolerance=1e-5,
                                rot_tolerance=1e-4, early_stopping_any_converged=True, lr=0.5)
    pose = pk.Transform3d(pos=target[None], rot=pk.matrix_to_quaternion(down)[None],
                          dtype=torch.float64)

    def library():
        return solver.solve(pose).solutions[0, 0]

    t_lib = timeit(library, number=1, repeat=5)
    t_ours = timeit(ours, number=1, repeat=5)
    report("pytorch-kinematics PseudoInverseIK", t_lib)
    report("ArmKinematics.inverse (damped least squares)", t_ours, baseline=t_lib,
           baseline_name="pytorch-kinematics")
    for name, q in (("pytorch-kinematics", library()), ("ours", ours())):
        p, R = kinematics.forward(q)
        angle = pk.matrix_to_axis_angle(down @ R.mT).norm()
        print(f"   {name:<20s} position error {float((p - target).norm()):.1e} m, "
              f"rotation error {float(angle):.1e} rad")


def dilation() -> None:
    from vptorch import DMPPolicy
    from vptorch.envs import LetterTask

    header("Rasteriser's disc dilation: 150 pen paths, the letter task's canvas")
    task = LetterTask()
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=500.0, weight_variance=1e5,
                                 y0=task.y0).condition(task.via_points(30))
    paths = task.pen_paths(prior.sample((150,), generator=torch.Generator().manual_seed(0)))
    single = task.rasterizer.__class__(task.height, task.width, 1.0)  # no dilation: the hits
    hits = single(paths)
    raster = task.rasterizer
    span = max(abs(dx) for _, dx in raster.disc)
    kernel = torch.zeros(1, 1, 2 * span + 1, 2 * span + 1)
    for dy, dx in raster.disc:
        kernel[0, 0, dy + span, dx + span] = 1.0
    padded = F.pad(hits.unsqueeze(1).float(), (span, span, span, span))

    def conv():
        return F.conv2d(padded, kernel)[:, 0] > 0

    def pool():
        return F.max_pool2d(padded, 2 * span + 1, stride=1)[:, 0] > 0

    ours = raster(paths)
    t_ours = timeit(lambda: raster(paths), number=10)
    t_scatter = timeit(lambda: single(paths), number=10)
    t_conv = timeit(conv, number=5)
    t_pool = timeit(pool, number=5)
    report("F.conv2d with the disc (after the scatter)", t_conv)
    report("F.max_pool2d, square window (after the scatter)", t_pool)
    report("ours: row-wise dilation (after the scatter)", max(t_ours - t_scatter, 1e-9),
           baseline=t_conv, baseline_name="conv2d")
    print(f"   conv2d equals ours: {torch.equal(conv(), ours)}; max_pool2d equals ours: "
          f"{torch.equal(pool(), ours)} (disc of {len(raster.disc)} pixels)")


def main() -> None:
    set_threads(__doc__)
    inverse_kinematics()
    dilation()


if __name__ == "__main__":
    main()
