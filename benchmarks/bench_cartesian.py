"""Cartesian via-points: conditioning the insertion prior on the tip over the hole.

Measured in the same run: today's joint via-point (the IK's configuration, then exact
conditioning), and the undamped Gauss–Newton that the issue measured diverging (its miss
after 20 linearisations). The goal: one far Cartesian via-point to < 0.01 mm in well under
5 s.

Run: ``python benchmarks/bench_cartesian.py``
"""

from __future__ import annotations

import torch
from _timing import header, report, set_threads, timeit

from vptorch import DMPPolicy, ViaPoint
from vptorch.envs.insertion import PEG_DOWN, InsertionTask
from vptorch.kinematics import CartesianViaPoint, condition_cartesian
from vptorch.viapoints import condition_gaussian


def plain_gauss_newton(prior, via, iterations: int = 20) -> list[float]:
    """Undamped Gauss–Newton from the prior's mean: the tip's miss (m) after each of
    ``iterations`` linearisations."""
    dmp, kin = prior.dmp, via.kinematics
    W = dmp.num_basis + 1
    rows = dmp.affine_rows(torch.tensor([via.time], dtype=torch.float64))[0]
    m, e = rows[:W], rows[W:]
    c = dmp.start_columns(prior.y0, prior.yd0, prior.loc) @ e
    theta = prior.loc
    misses = []
    for _ in range(iterations):
        q = theta.view(dmp.num_dofs, W) @ m + c
        p, _ = kin.forward(q)
        J = kin.jacobian(q)[:3]
        H = (J[:, :, None] * m).flatten(-2)
        r = via.position - p
        mean, _ = condition_gaussian(prior.mean_matrix, prior.scale_tril, H,
                                     torch.zeros(3, dtype=torch.float64),
                                     (H @ theta + r)[:, None], via.variance)
        theta = mean[:, 0]
        q = theta.view(dmp.num_dofs, W) @ m + c
        misses.append(float((via.position - kin.forward(q)[0]).norm()))
    return misses


def main() -> None:
    set_threads(__doc__)
    header("Cartesian via-point: the insertion prior, the tip 1.2 m away, sigma^2 = 1e-8 m^2")
    task = InsertionTask(threads=1)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=0.5, weight_variance=100.0,
                                 y0=task.y0)
    above = task.goal + torch.tensor([0.0, 0.0, task.box.lid + 0.03], dtype=torch.float64)
    position = CartesianViaPoint(0.5, above, 1e-8, task.kinematics)
    pose = CartesianViaPoint(0.5, above, 1e-8, task.kinematics, orientation=PEG_DOWN,
                             orientation_variance=1e-8)

    def joint():
        q = task.hole_via_point_configuration(0.03)
        return prior.condition([ViaPoint(0.5, q, 1e-8)])

    t_joint = timeit(joint, number=1, repeat=5)
    report("joint via-point from the IK's configuration (today)", t_joint)
    for name, via in (("position only", position), ("position and peg down", pose)):
        t = timeit(lambda v=via: condition_cartesian(prior, [v]), number=1, repeat=5)
        _, fit = condition_cartesian(prior, [via])
        report(f"Cartesian, {name}: {fit.iterations} linearisations, miss "
               f"{1e3 * float(fit.position_error[0]):.1e} mm", t, baseline=t_joint,
               baseline_name="the joint via-point", target="< 5 s")
    # It wanders, so where it stands after 20 is luck of the arithmetic (9 cm on one CPU,
    # 0.03 mm on another): the misses along the way say more than the last one.
    misses = plain_gauss_newton(prior, position)
    print("   undamped Gauss-Newton, the tip's miss after 1, 2, …, 20 linearisations (mm): "
          + ", ".join(f"{1e3 * x:.3g}" for x in misses))

    # The studio's correction of a learnt, narrow policy (tests/test_teach_insertion.py):
    # Gauss-Newton's homotopy cycles, so Levenberg-Marquardt finds the mode, then it is
    # polished at sigma.
    header("A correction of a learnt policy: 5 cm aside at sigma = 1 mm (2 iterations x 20)")
    from vptorch import PolicySearch

    hole = CartesianViaPoint(0.5, [0.55, 0.0, 0.33], 1e-4, task.kinematics)
    learnt = PolicySearch(prior, task, samples=20, epsilon=0.5, via_points=[hole],
                          fit_options={"min_variance": 1e-8}, seed=0)
    learnt.run(2, progress=False)
    correction = CartesianViaPoint(0.7, [0.55, 0.04, 0.30], 1e-6, task.kinematics)
    t = timeit(lambda: condition_cartesian(learnt.policy, [correction]), number=1, repeat=3)
    _, fit = condition_cartesian(learnt.policy, [correction])
    report(f"{fit.iterations} linearisations (converged: {fit.converged}), miss "
           f"{1e3 * float(fit.position_error[0]):.1f} mm", t, baseline=t_joint,
           baseline_name="the joint via-point", target="< 5 s")


if __name__ == "__main__":
    main()
