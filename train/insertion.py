"""Peg insertion with a 7-DoF arm over MuJoCo roll-outs: the paper's Fig 2 (Sec. 4.1).

    python train/insertion.py --quick           # 2 trials x 30 iterations, ~45 s
    python train/insertion.py                   # the paper's 20 trials x 30 x 150

Methods: ``via_points``, a zero-mean prior conditioned on the teacher's via-point just above
the hole, and ``no_via_points`` (the same prior, REPS only). ``--via-point`` says how the
teacher gives it:

- ``cartesian`` (default): where the peg's tip must be, in metres, with the peg pointing down
  (:class:`vptorch.kinematics.CartesianViaPoint`, conditioned through the Jacobian); the
  method ``via_points_position`` gives the position only and leaves the orientation free;
- ``joint``: a joint configuration (the peg pointing down, found by IK), as the paper's
  teacher moves the robot there.

Each method's entry also has ``final_distance``: per trial, the minimum peg-tip-to-goal
distance (m) of the final mean.
"""

from __future__ import annotations

import dataclasses
import inspect
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from vptorch import DMPPolicy, PolicySearch, ViaPoint  # noqa: E402
from vptorch.envs.insertion import (  # noqa: E402
    GOAL_VARIANCE,
    PEG_DOWN,
    WEIGHT_VARIANCE,
    InsertionTask,
)
from vptorch.kinematics import CartesianViaPoint  # noqa: E402

METHODS = ("via_points", "via_points_position", "no_via_points")


def build_parser():
    p = common.parser(__doc__, out="results/insertion.json", trials=20, iterations=30,
                      samples=150, quick={"trials": 2})
    p.add_argument("--goal-variance", type=common.positive_float, default=GOAL_VARIANCE,
                   help="prior, rad²")
    p.add_argument("--weight-variance", type=common.positive_float, default=WEIGHT_VARIANCE,
                   help="prior")
    duration = inspect.signature(InsertionTask).parameters["duration"].default  # the task's
    p.add_argument("--via-time", type=common.movement_time(duration), default=0.5,
                   help="t* of the via-point, s")
    p.add_argument("--via-height", type=common.finite_float, default=0.03,
                   help="the tip's height above the lid at the via-point, m")
    p.add_argument("--via-point", choices=["cartesian", "joint"], default="cartesian",
                   help="how the teacher gives the via-point: the tip's place (and the peg "
                        "down) in metres, or a joint configuration")
    p.add_argument("--via-variance", type=common.positive_float, default=None,
                   help="σ² of the via-point: m² for cartesian, rad² for joint (default 1e-3 "
                        "for both; chosen on seeds 0-3)")
    p.add_argument("--orientation-variance", type=common.positive_float, default=1e-2,
                   help="σ_ω² of the cartesian via-point's orientation, rad²")
    p.add_argument("--epsilon", type=common.positive_float, default=0.5,
                   help="REPS's KL bound on the weights")
    common.add_kl_bounds(p)
    p.add_argument("--min-variance", type=common.non_negative_float, default=1e-8,
                   help="floor on the fitted covariance's diagonal")
    p.add_argument("--threads", type=common.at_least(1), default=2,
                   help="MuJoCo roll-out threads")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=None,
                   help="which methods to run (default: all; via_points_position only "
                        "with --via-point cartesian)")
    return p


def main(argv=None) -> dict:
    args = common.parse(build_parser(), argv)
    config = {k: v for k, v in vars(args).items()
              if k not in ("out", "fresh", "no_plot", "threads", "methods")}
    task = InsertionTask(threads=args.threads)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=args.goal_variance,
                                 weight_variance=args.weight_variance, y0=task.y0)
    if args.via_variance is None:
        args.via_variance = 1e-3
    config["via_variance"] = args.via_variance
    if args.via_point == "joint":  # the paper's teacher: the robot moved there, IK's angles
        vias = {"via_points": [ViaPoint(args.via_time,
                                        task.hole_via_point_configuration(args.via_height),
                                        args.via_variance)]}
    else:
        above = task.above_hole(args.via_height)
        pose = CartesianViaPoint(args.via_time, above, args.via_variance, task.kinematics,
                                 orientation=PEG_DOWN,
                                 orientation_variance=args.orientation_variance)
        vias = {"via_points": [pose],
                "via_points_position": [CartesianViaPoint(args.via_time, above,
                                                          args.via_variance, task.kinematics)]}
    vias["no_via_points"] = None
    names = args.methods or list(vias)
    unknown = [n for n in names if n not in vias]
    if unknown:
        sys.exit(f"insertion.py: {unknown} needs --via-point cartesian")
    def method(name):
        return lambda seed: PolicySearch(
            prior, task, samples=args.samples, epsilon=args.epsilon, via_points=vias[name],
            **common.kl_bounds(args), fit_options={"min_variance": args.min_variance}, seed=seed)

    def on_trial(name, trial, search, entry):
        mean = search.policy.mean[None]
        tip = task.rollout(mean).tip
        entry.setdefault("final_distance", []).append(float(task.distance(tip)[0]))
        if trial == 0:
            entry["tip_path"] = tip[0, ::5].tolist()
            closest = int((tip[0] - task.goal).norm(dim=-1).argmin())
            entry["arm_pose"] = task.joint_paths(mean)[0, closest].tolist()  # for the picture

    out = Path(args.out)
    results = common.load_or_start(out, "insertion", config, args.fresh)
    common.run_trials(results, out, {name: method(name) for name in names},
                      trials=args.trials, iterations=args.iterations, seed=args.seed,
                      on_trial=on_trial, checkpoints=True)
    results["scene"] = {"box": dataclasses.asdict(task.box), "goal": task.goal.tolist(),
                        "via_height": args.via_height}
    common.save(out, results)
    print(common.summary(results))
    width = common.name_width(results["methods"])
    for name, entry in results["methods"].items():
        d = np.asarray(entry["final_distance"])
        print(f"{name:>{width}}: {int((d <= 0.02).sum())} / {len(d)} trials end within 2 cm of the "
              f"goal (median {100 * np.median(d):.2f} cm)")
    print(f"time: {results['seconds']:.0f} s for {len(results['methods'])} methods")
    common.write_figures(out, args)
    return results


if __name__ == "__main__":
    common.run_main(main)
