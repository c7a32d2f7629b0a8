"""Peg insertion with a late correction, through each correction prior (the arm's Figs 5–6).

    python train/insertion_late.py --quick
    python train/insertion_late.py --seed 400        # the reported run: 10 trials

The hole via-point (the tip 3 cm over the hole with the peg down, t = 0.5 s, as
``train/insertion.py``) is given from the start. After ``--late`` iterations a scheduled
teacher gives one correction, as the reference teaching session does: the tip in the hole's
shaft, 3 cm above the goal, at t = 0.8 s (position only, σ = 1 cm). Methods:

- ``hole_only``: never corrected (the counterfactual the correction is measured against);
- ``late_<prior>`` for each correction prior of :mod:`vptorch.corrections`: ``policy`` (the
  paper's conditioning of the learnt policy), ``widened`` (ρ = 1), ``deformed`` and
  ``deformed-posterior``. The arm's Cartesian via-point enters them linearised at the mean.

Per trial: the reward just before the correction (``reward_before``) and right after it
(``corrected_reward``, the rewards' entry k), how far the mean tip passes from the correction
at its time right after it (``corrected_miss``, m; by the kinematics) and at the end
(``final_miss``), and ``final_distance``, the final mean's closest approach to the goal (in
MuJoCo).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from vptorch import DMPPolicy, PolicySearch, ScheduledTeacher  # noqa: E402
from vptorch.corrections import PRIORS, prior_options  # noqa: E402
from vptorch.envs.insertion import (  # noqa: E402
    GOAL_VARIANCE,
    PEG_DOWN,
    WEIGHT_VARIANCE,
    InsertionTask,
)
from vptorch.kinematics import CartesianViaPoint  # noqa: E402

HOLE_TIME, SHAFT_TIME = 0.5, 0.8
SHAFT_HEIGHT = 0.03  # above the goal (the lid's underside), so 3 cm down the 6 cm shaft
SHAFT_VARIANCE = 1e-4  # σ = 1 cm


class RecordingTeacher(ScheduledTeacher):
    """A scheduled teacher that keeps the policy it corrected (to measure the correction)."""

    def correct(self, policy, iteration: int):
        vias = super().correct(policy, iteration)
        if vias:
            self.corrected = policy
        return vias


def build_parser():
    p = common.parser(__doc__, out="results/insertion_late.json", trials=10, iterations=30,
                      samples=150, quick={"trials": 1, "iterations": 4})
    p.add_argument("--late", type=common.at_least(1), default=10,
                   help="the correction arrives after this iteration")
    p.add_argument("--priors", nargs="+", choices=PRIORS, default=list(PRIORS),
                   help="the correction priors to run (one method late_<prior> each)")
    p.add_argument("--epsilon", type=common.positive_float, default=0.5,
                   help="REPS's KL bound on the weights (as train/insertion.py)")
    p.add_argument("--threads", type=common.at_least(1), default=2,
                   help="MuJoCo roll-out threads")
    return p


def shaft_point(task: InsertionTask) -> torch.Tensor:
    """The correction's point (3,): 3 cm down the hole's shaft, below the goal's lid."""
    return task.goal + torch.tensor([0.0, 0.0, SHAFT_HEIGHT], dtype=torch.float64)


def shaft_miss(task: InsertionTask, policy) -> float:
    """How far (m) the mean's tip, by the arm's kinematics, is from the correction's point
    at the correction's time."""
    tip, _ = task.kinematics.forward(policy.mean_trajectory(torch.tensor([SHAFT_TIME])))
    return float((tip[0] - shaft_point(task)).norm())


def main(argv=None) -> dict:
    args = common.parse(build_parser(), argv, within_iterations={"late": True})
    config = {k: v for k, v in vars(args).items()
              if k not in ("out", "fresh", "no_plot", "threads")}
    task = InsertionTask(threads=args.threads)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=GOAL_VARIANCE,
                                 weight_variance=WEIGHT_VARIANCE, y0=task.y0)
    above = task.above_hole(0.03)
    hole = CartesianViaPoint(HOLE_TIME, above, 1e-3, task.kinematics, orientation=PEG_DOWN,
                             orientation_variance=1e-2)
    shaft_position = shaft_point(task)
    shaft = CartesianViaPoint(SHAFT_TIME, shaft_position, SHAFT_VARIANCE, task.kinematics)
    late = min(args.late, args.iterations)

    def search(name, seed):
        options = {} if name == "hole_only" else prior_options(name.removeprefix("late_"))
        teacher = None if name == "hole_only" else RecordingTeacher({late: [shaft]})
        return PolicySearch(prior, task, samples=args.samples, epsilon=args.epsilon,
                            via_points=[hole], teacher=teacher,
                            fit_options={"min_variance": 1e-8}, seed=seed, **options)

    names = ["hole_only"] + [f"late_{p}" for p in args.priors]

    def on_trial(name, trial, run, entry):
        mean = run.policy.mean[None]
        tip = task.rollout(mean).tip
        entry.setdefault("final_distance", []).append(float(task.distance(tip)[0]))
        entry.setdefault("final_miss", []).append(shaft_miss(task, run.policy))
        if trial == 0:
            entry["tip_path"] = tip[0, ::5].tolist()
        if name == "hole_only":
            return
        entry["added_at_iteration"] = late
        entry.setdefault("reward_before", []).append(
            run.history[late]["reward_before_corrections"])
        # The correction again, as the search made it (deterministic), to measure it.
        corrected = run.corrected(run.teacher.corrected, [shaft])
        entry.setdefault("corrected_miss", []).append(shaft_miss(task, corrected))
        entry.setdefault("corrected_reward", []).append(float(task(corrected.mean[None])[0]))
        if trial == 0:
            entry["corrected_tip_path"] = task.rollout(corrected.mean[None]).tip[0, ::5].tolist()

    out = Path(args.out)
    results = common.load_or_start(out, "insertion_late", config, args.fresh)
    common.run_trials(results, out, {name: (lambda seed, n=name: search(n, seed))
                                     for name in names},
                      trials=args.trials, iterations=args.iterations, seed=args.seed,
                      on_trial=on_trial, checkpoints=True)
    results["scene"] = {"box": dataclasses.asdict(task.box), "goal": task.goal.tolist(),
                        "hole_via_point": above.tolist(), "correction": shaft_position.tolist()}
    results["summary"] = summary(results)
    common.save(out, results)
    print(common.summary(results))
    for name, row in results["summary"].items():
        print(f"{name:>24}: " + ", ".join(f"{k} {v:.4g}" for k, v in row.items()))
    common.write_figures(out, args)
    return results


def summary(results: dict) -> dict:
    """Medians over the trials: final reward, the gain over the reward just before the
    correction, the correction's miss right after it and at the end (cm)."""
    out = {}
    for name, entry in results["methods"].items():
        R = np.asarray(entry["rewards"])
        row = {"final_reward": float(np.median(R[:, -1])),
               "final_distance_cm": 100 * float(np.median(entry["final_distance"])),
               "final_miss_cm": 100 * float(np.median(entry["final_miss"]))}
        if "reward_before" in entry:
            row["gain"] = float(np.median(R[:, -1] - np.asarray(entry["reward_before"])))
            row["corrected_miss_cm"] = 100 * float(np.median(entry["corrected_miss"]))
        out[name] = row
    return out


if __name__ == "__main__":
    common.run_main(main)
