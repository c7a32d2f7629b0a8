"""Letter writing, via-points vs a continuous demonstration: the paper's Figs 3–4.

    python train/letters.py --quick                 # ~15 s: 5 trials, prints, writes figures
    python train/letters.py                         # 30 trials x 13 iterations x 150 samples

Methods (Sec. 4.2.1):
- ``via_points``: prior N(0, diag(500 goals, 10⁵ weights)) conditioned on points of the word
  at equidistant times, then REPS.
- ``demonstration``: least-squares fit of a continuous, imperfect demonstration (smooth noise,
  uneven speed) with variance 10³ on weights and 5 on goals, then REPS.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from vptorch import DMPPolicy, PolicySearch, ViaPoint  # noqa: E402
from vptorch.envs import LetterTask  # noqa: E402
from vptorch.envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE  # noqa: E402
from vptorch.methods import CMAES, PIBB  # noqa: E402


def build_parser():
    p = common.parser(__doc__, out="results/letters.json", trials=30, iterations=13,
                      samples=150, quick={"trials": 5})
    common.add_letter_options(p)
    p.add_argument("--method", choices=["reps", "pibb", "cmaes"], default="reps",
                   help="the policy search (vptorch.methods): the paper's REPS (--epsilon, "
                        "--kl-bound, --min-variance apply), or PI^BB or pycma's CMA-ES with "
                        "their defaults")
    p.add_argument("--font", default="cursive", help="a Hershey font of hershey-fonts")
    p.add_argument("--demo-noise", type=common.non_negative_float, default=1.5,
                   help="demonstration noise, pixels")
    p.add_argument("--via-time-std", type=common.non_negative_float, default=0.0,
                   help="the teacher's timing uncertainty, as a fraction of the movement: the "
                        "via-points are the word's points at t + N(0, S²), given with "
                        "time_std = S (and, as method via_points_fixed_time, as if exact)")
    return p


def teacher_via_points(task: LetterTask, args, seed: int):
    """The via-points a teacher gives; with --via-time-std S > 0, the word's points at
    jittered times (seeded per trial) and the two ways of stating their times."""
    vias = task.via_points(args.via_points, args.via_variance)
    S = args.via_time_std * task.dmp.duration
    if S <= 0:
        return {"via_points": vias}
    g = torch.Generator().manual_seed(10_000 + seed)
    jitter = S * torch.randn(len(vias), generator=g, dtype=torch.float64)
    true_times = (torch.tensor([v.time for v in vias]) + jitter).clamp(0, task.dmp.duration)
    points = task.clean_path(true_times)
    return {"via_points": [ViaPoint(v.time, p, v.variance, time_std=S)
                           for v, p in zip(vias, points, strict=True)],
            "via_points_fixed_time": [ViaPoint(v.time, p, v.variance)
                                      for v, p in zip(vias, points, strict=True)]}


def initial_policies(task: LetterTask, args):
    """The two initial policies of Sec. 4.2.1 and what they were made from."""
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                 weight_variance=PAPER_WEIGHT_VARIANCE, y0=task.y0)
    times, demo = task.demonstration(seed=args.seed, noise=args.demo_noise)
    theta = task.fit_demonstration(times, demo)
    demonstration = DMPPolicy(task.dmp, theta[:, None],
                              torch.diag(task.demonstration_prior_variances()), y0=task.y0)
    # Via-point methods take their via-points per trial seed (they differ only when jittered).
    starts = {name: (prior, name) for name in teacher_via_points(task, args, args.seed)}
    starts["demonstration"] = (demonstration, None)
    return starts, teacher_via_points(task, args, args.seed)["via_points"], demo


def main(argv=None) -> dict:
    args = common.parse(build_parser(), argv)
    config = {k: v for k, v in vars(args).items() if k not in ("out", "fresh", "no_plot")}
    if args.method == "reps":  # the runs from before --method existed keep their config
        del config["method"]
    task = LetterTask(args.word, font=args.font, reward=args.reward)
    starts, vias, demo = initial_policies(task, args)
    out = Path(args.out)
    results = common.load_or_start(out, "letters", config, args.fresh)

    def vias_of(name, seed):
        _, key = starts[name]
        return None if key is None else teacher_via_points(task, args, seed)[key]

    def method(name):
        policy, _ = starts[name]
        if args.method != "reps":
            search_method = {"pibb": PIBB, "cmaes": CMAES}[args.method]
            return lambda seed: PolicySearch(policy, task, samples=args.samples,
                                             method=search_method(),
                                             via_points=vias_of(name, seed), seed=seed)
        return lambda seed: PolicySearch(
            policy, task, samples=args.samples, epsilon=args.epsilon,
            via_points=vias_of(name, seed), fit_options={"min_variance": args.min_variance},
            **common.kl_bounds(args), seed=seed)

    def on_trial(name, trial, search, entry):
        entry.setdefault("final_iou", []).append(float(task.iou(search.policy.mean)))
        if trial == 0:
            policy, _ = starts[name]
            via_points = vias_of(name, args.seed)
            initial = policy.condition(via_points) if via_points else policy
            entry["initial_path"] = initial.mean_trajectory(task.times).tolist()
            entry["final_path"] = search.policy.mean_trajectory(task.times).tolist()

    common.run_trials(results, out, {name: method(name) for name in starts},
                      trials=args.trials, iterations=args.iterations, seed=args.seed,
                      on_trial=on_trial)
    results["figure"] = {
        "target": common.image_rows(task.target),
        "via_points": [v.position.tolist() for v in vias],
        "demonstration": demo.tolist(),
        "word_path": task.clean_path(task.times).tolist(),
    }
    common.save(out, results)
    report(results)
    common.write_figures(out, args)
    return results


def report(results: dict) -> None:
    methods = results["methods"]
    print(common.summary(results, at_samples=1000))
    via = np.asarray(methods["via_points"]["rewards"])
    demo = np.asarray(methods["demonstration"]["rewards"])
    n = min(len(via), len(demo))
    samples = methods["via_points"]["samples"]
    wins = float(np.mean(via[:n, -1] > demo[:n, -1]))
    print(f"via-points beat the demonstration at {samples[-1]} samples in {wins:.0%} of "
          f"{n} trials (paired by seed)")
    reach = np.nonzero(via.mean(0) >= demo[:, -1].mean())[0]
    when = ("never" if not len(reach) else "from the start (0 samples)" if reach[0] == 0
            else f"after {samples[reach[0]]} samples")
    print(f"via-points reach the demonstration's final mean reward {when}")
    width = common.name_width(methods)
    for name in methods:
        print(f"{name:>{width}}: final IoU with the word {np.mean(methods[name]['final_iou']):.3f}")


if __name__ == "__main__":
    common.run_main(main)
