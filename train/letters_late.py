"""Letter writing with late via-points: the paper's Figs 5–6 (Sec. 4.2.2).

    python train/letters_late.py --quick
    python train/letters_late.py                    # 30 trials

Every second via-point is given from the start; a scheduled teacher gives the rest after k
iterations (methods ``late_<k>``, with ``"added_at_iteration": k``). ``--late-prior widened``,
``deformed`` or ``deformed-posterior`` gives them through a correction prior of
:mod:`vptorch.corrections`.
``all_at_start`` gets every via-point at once; ``half_only`` never gets the rest (the
counterfactual each jump is measured against).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from vptorch import DMPPolicy, PolicySearch, ScheduledTeacher  # noqa: E402
from vptorch.corrections import PRIORS, prior_options  # noqa: E402
from vptorch.envs import LetterTask  # noqa: E402
from vptorch.envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE  # noqa: E402


def build_parser():
    p = common.parser(__doc__, out="results/letters_late.json", trials=30, iterations=13,
                      samples=150, quick={"trials": 4})
    p.add_argument("--late", type=common.at_least(1), nargs="+", default=[1, 3, 6, 9],
                   help="iterations after which the rest of the via-points arrive")
    p.add_argument("--late-prior", choices=PRIORS,
                   default="policy",
                   help="policy: condition the current policy (the paper's); widened: widen "
                        "it first where the late via-points need; deformed: move its mean "
                        "first by the deformation the initial policy makes most likely; "
                        "deformed-posterior: the same mean, with the deformation model's exact "
                        "posterior covariance (exploration regained; all in vptorch.corrections)")
    p.add_argument("--late-radius", type=common.positive_float, default=1.0,
                   help="with --late-prior widened: the radius, in predictive standard "
                        "deviations, the late via-points are brought within")
    common.add_letter_options(p)
    return p


def main(argv=None) -> dict:
    args = common.parse(build_parser(), argv, within_iterations={"late": False})
    config = {k: v for k, v in vars(args).items() if k not in ("out", "fresh", "no_plot")}
    task = LetterTask(args.word, reward=args.reward)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                 weight_variance=PAPER_WEIGHT_VARIANCE, y0=task.y0)
    vias = task.via_points(args.via_points, args.via_variance)
    half, rest = vias[0::2], vias[1::2]
    late = sorted(k for k in args.late if 1 <= k <= args.iterations)

    def search(start, teacher, seed):
        return PolicySearch(prior, task, samples=args.samples, epsilon=args.epsilon,
                            via_points=start, teacher=teacher,
                            fit_options={"min_variance": args.min_variance},
                            **prior_options(args.late_prior, args.late_radius),
                            **common.kl_bounds(args), seed=seed)

    methods = {"all_at_start": lambda seed: search(vias, None, seed),
               "half_only": lambda seed: search(half, None, seed)}
    for k in late:
        methods[f"late_{k}"] = lambda seed, k=k: search(half, ScheduledTeacher({k: rest}), seed)

    out = Path(args.out)
    results = common.load_or_start(out, "letters_late", config, args.fresh)

    def on_trial(name, trial, run, entry):
        entry.setdefault("final_iou", []).append(float(task.iou(run.policy.mean)))
        if trial == 0:  # the word it ends with, for the figure of every method's
            entry["final_path"] = run.policy.mean_trajectory(task.times).tolist()
        if not name.startswith("late_"):
            return
        k = int(name.split("_")[1])
        entry["added_at_iteration"] = k
        # The mean policy's reward after iteration k's update, before the late via-points.
        entry.setdefault("reward_before", []).append(run.history[k]["reward_before_corrections"])
        if trial == 0:  # Fig 5: the policy before and right after the correction
            again = search(half, ScheduledTeacher({k: rest}), args.seed)
            entry["initial_path"] = again.policy.mean_trajectory(task.times).tolist()
            again.run(k, progress=False)
            entry["corrected_path"] = again.policy.mean_trajectory(task.times).tolist()

    common.run_trials(results, out, methods, trials=args.trials, iterations=args.iterations,
                      seed=args.seed, on_trial=on_trial)
    results["figure"] = {
        "target": common.image_rows(task.target),
        "via_points_at_start": [v.position.tolist() for v in half],
        "via_points_late": [v.position.tolist() for v in rest],
        "shown": f"late_{late[len(late) // 2]}" if late else None,
    }
    results["gains"] = gains(results)
    common.save(out, results)
    print(common.summary(results))
    width = common.name_width(results["methods"])
    for name, gain in results["gains"].items():
        print(f"{name:>{width}}: jump when the rest arrives {gain['jump']:+.3f} (vs half_only at "
              f"that iteration {gain['over_half_only']:+.3f}); final reward minus the reward "
              f"just before them {gain['final_gain']:+.3f}")
    for name, entry in results["methods"].items():
        if "final_iou" in entry:
            print(f"{name:>{width}}: final IoU with the word {np.mean(entry['final_iou']):.3f}")
    common.write_figures(out, args)
    return results


def gains(results: dict) -> dict:
    """Per late variant: the mean jump R_k − R_{k−1}, and R_k minus half_only's R_k."""
    methods = results["methods"]
    base = np.asarray(methods["half_only"]["rewards"]).mean(0)
    out = {}
    for name, entry in methods.items():
        if not name.startswith("late_"):
            continue
        k = entry["added_at_iteration"]
        R = np.asarray(entry["rewards"]).mean(0)
        before = np.mean(entry.get("reward_before", [np.nan]))
        out[name] = {"added_at_iteration": k, "jump": float(R[k] - R[k - 1]),
                     "over_half_only": float(R[k] - base[k]),
                     "final_gain": float(R[-1] - before), "before": float(before)}
    return out


if __name__ == "__main__":
    common.run_main(main)
