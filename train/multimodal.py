"""Two solutions around an obstacle: a single Gaussian, a mixture, and a via-point that picks.

    python train/multimodal.py --quick
    python train/multimodal.py --seed 200          # the reported run: 20 trials
    python train/multimodal.py --task gaps --seed 400  # writes results/multimodal_gaps.json

Tasks (``--task``): ``obstacle`` (``vptorch.envs.ObstacleTask``: pass a disc above or below)
and ``gaps`` (``vptorch.envs.GapsTask``: pass a wall through the gap above or the one below;
its prior explores wider, weight variance 6400 against 400, so that its paths' spread at the
wall, 0.15, exceeds the gaps' spacing, 0.1).

Methods:
- ``single``: REPS on one Gaussian from the prior (mean: the straight line, into the disc);
  ``single_pibb`` and ``single_cmaes`` the same Gaussian searched by PI^BB and pycma's CMA-ES,
  ``single_pibb_held`` by PI^BB with its exploration held (learning rate 0: the mean moves, the
  covariance stays the prior's) (does any single Gaussian end between the two solutions?).
  ``single_demonstrations``: REPS
  on the Gaussian imitated from a teacher's 10 demonstrations, 5 above and 5 below (the
  paper's initial policy comes from demonstrations): its mean is their average, into the disc.
- ``mixture``: a MixturePolicy of ``--components`` Gaussians started at prior samples, each
  refined by REPS on its own episodes (``vptorch.methods.MixtureREPS``, per component).
- ``mixture_via_point``: the same, and after ``--via-after`` iterations the teacher gives one
  via-point above the obstacle; its marginal likelihoods move the weight to the upper
  solution, and learning goes on.
- ``mixture_via_point_fallback``: the same, with the prior as a fallback component of weight
  0.01 (``PolicySearch(correction_fallback=prior)``): when no component passes above, the
  via-point is explained by the prior conditioned on it instead.
- ``mixture_window_via_point`` and ``mixture_window_via_point_fallback``: the two above with
  the teacher's point at an uncertain time, uniform on [0.2, 0.8] s ("over here, somewhere in
  the middle"; each component moment-matched over the time, ``max_components=4``).

Per trial: the side each component's mean passes on, the components' rewards and weights,
and for ``mixture_via_point`` the weight on the upper side after the via-point and how far
the other components' means moved afterwards.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from vptorch import DMPPolicy, MixturePolicy, PolicySearch, ScheduledTeacher, ViaPoint  # noqa: E402
from vptorch.envs import GapsTask, ObstacleTask  # noqa: E402
from vptorch.methods import CMAES, PIBB  # noqa: E402
from vptorch.objectives import weighted_fit  # noqa: E402

ABOVE = ViaPoint(0.5, [0.5, 0.35], 1e-3)  # the teacher: "go over it"
ABOVE_SOMETIME = ViaPoint(0.5, [0.5, 0.35], 1e-3, time_window=(0.2, 0.8))  # ... not saying when


def task_setting(name: str) -> dict:
    """The task, its prior's weight variance, the teacher's two via-points, the demonstrations'
    height (mean, std) at x = 0.5, the |y| at the wall below which a mean path is between the
    modes (half the way to either), what a reward below −0.5 means there, and the obstacle's
    fields of the results' figure."""
    if name == "obstacle":
        task = ObstacleTask()
        return {"task": task, "weight_variance": 400.0, "via_points": (ABOVE, ABOVE_SOMETIME),
                "height": (0.3, 0.05), "between": 0.5 * task.radius,
                "blocked": "in the disc or grazing it",
                "figure": task.geometry()}
    task = GapsTask()
    # The teacher: "through the upper gap", when the prior's mean crosses the wall (t = 0.13
    # s), or some time in its first half.
    wall = float(task.center[0])
    through = ViaPoint(0.13, [wall, task.gap_offset], 1e-3)
    sometime = ViaPoint(0.13, [wall, task.gap_offset], 1e-3, time_window=(0.05, 0.5))
    return {"task": task, "weight_variance": 6400.0, "via_points": (through, sometime),
            "height": (task.gap_offset, 0.5 * task.half_width),
            "between": 0.5 * task.gap_offset, "blocked": "on the wall",
            "figure": task.geometry() | {"via_window": list(sometime.time_window)}}


OUT = {"obstacle": "results/multimodal.json", "gaps": "results/multimodal_gaps.json"}


def build_parser():
    p = common.parser(__doc__, out=None, trials=20, iterations=30, samples=100,
                      quick={"trials": 3},
                      out_help=f"without it {OUT['obstacle']}, or {OUT['gaps']} for --task gaps")
    p.add_argument("--components", type=common.at_least(2), default=4,
                   help="mixture components, started at prior samples")
    p.add_argument("--via-after", type=common.at_least(1), default=15,
                   help="mixture_via_point: the via-point arrives after this iteration")
    p.add_argument("--epsilon", type=common.positive_float, default=1.0,
                   help="REPS's KL bound on the weights")
    p.add_argument("--task", choices=("obstacle", "gaps"), default="obstacle",
                   help="what blocks the straight line: a disc, or a wall with two gaps")
    return p


def main(argv=None) -> dict:
    p = build_parser()
    args = common.parse(p, argv, within_iterations={"via_after": True})
    if args.out is None:  # each task its own file: the gaps in the disc's would be refused
        args.out = OUT[args.task]
        common.check_out(p, args.out)
    config = {k: v for k, v in vars(args).items() if k not in ("out", "fresh", "no_plot")}
    if args.task == "obstacle":  # the stored obstacle runs predate --task: their config has none
        del config["task"]
    setting = task_setting(args.task)
    task, (above, above_sometime) = setting["task"], setting["via_points"]
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=0.01,
                                 weight_variance=setting["weight_variance"], y0=task.y0,
                                 goal_mean=[1.0, 0.0])
    fit = {"min_variance": 1e-6}

    def mixture(seed):
        return MixturePolicy.around_samples(prior, args.components,
                                            generator=torch.Generator().manual_seed(50_000 + seed))

    def imitation(seed):
        demos = demonstrations(prior, seed, *setting["height"])
        mean_matrix, covariance = weighted_fit(demos, torch.ones(len(demos)), **fit)
        return DMPPolicy(task.dmp, mean_matrix, covariance, y0=task.y0)

    via_k = min(args.via_after, args.iterations)
    methods = {
        "single": lambda seed: PolicySearch(prior, task, samples=args.samples,
                                            epsilon=args.epsilon, fit_options=fit, seed=seed),
        "single_pibb": lambda seed: PolicySearch(prior, task, samples=args.samples,
                                                 method=PIBB(), seed=seed),
        "single_cmaes": lambda seed: PolicySearch(prior, task, samples=args.samples,
                                                  method=CMAES(seed=seed), seed=seed),
        "single_pibb_held": lambda seed: PolicySearch(prior, task, samples=args.samples,
                                                      method=PIBB(learning_rate=0.0),
                                                      seed=seed),
        "single_demonstrations": lambda seed: PolicySearch(
            imitation(seed), task, samples=args.samples, epsilon=args.epsilon,
            fit_options=fit, seed=seed),
        "mixture": lambda seed: PolicySearch(mixture(seed), task, samples=args.samples,
                                             epsilon=args.epsilon, fit_options=fit, seed=seed),
        "mixture_via_point": lambda seed: PolicySearch(
            mixture(seed), task, samples=args.samples, epsilon=args.epsilon, fit_options=fit,
            teacher=ScheduledTeacher({via_k: [above]}), seed=seed),
        "mixture_via_point_fallback": lambda seed: PolicySearch(
            mixture(seed), task, samples=args.samples, epsilon=args.epsilon, fit_options=fit,
            teacher=ScheduledTeacher({via_k: [above]}), seed=seed,
            correction_fallback=prior, correction_fallback_weight=0.01),
        "mixture_window_via_point": lambda seed: PolicySearch(
            mixture(seed), task, samples=args.samples, epsilon=args.epsilon, fit_options=fit,
            teacher=ScheduledTeacher({via_k: [above_sometime]}), seed=seed, max_components=4),
        "mixture_window_via_point_fallback": lambda seed: PolicySearch(
            mixture(seed), task, samples=args.samples, epsilon=args.epsilon, fit_options=fit,
            teacher=ScheduledTeacher({via_k: [above_sometime]}), seed=seed, max_components=4,
            correction_fallback=prior, correction_fallback_weight=0.01),
    }

    def on_trial(name, trial, search, entry):
        policy = search.policy
        if name.startswith("single"):
            entry.setdefault("sides", []).append([float(task.side(policy.mean[None]))])
            entry.setdefault("collides", []).append(bool(task(policy.mean[None])[0] < -0.5))
            entry.setdefault("offset_at_obstacle", []).append(float(task.offset(policy.mean)))
            entry.setdefault("final_paths", []).append(task.paths(policy.mean)[::2].tolist())
            if name == "single_demonstrations":  # where imitation put it: the average
                start = search.initial_policy.mean
                entry.setdefault("start_offset", []).append(float(task.offset(start)))
                if trial == 0:
                    entry["start_path"] = task.paths(start)[::2].tolist()
                    entry["demonstration_paths"] = task.paths(demonstrations(
                        prior, search.seed, *setting["height"]))[:, ::2].tolist()  # the trial's
            return
        sides = [float(task.side(c.mean[None])) for c in policy.components]
        entry.setdefault("sides", []).append(sides)
        # The best component's mean per iteration (the rewards list holds the heaviest's).
        entry.setdefault("best_component_rewards", []).append(
            [search.rewards[0]] + [max(h["component_rewards"]) for h in search.history[1:]])
        entry.setdefault("component_rewards", []).append(search.component_rewards)
        entry.setdefault("weights", []).append(policy.weights.tolist())
        if is_taught(name):
            after = search.history[via_k]["weights"]
            entry.setdefault("upper_weight_after_via_point", []).append(
                sum(w for w, s in zip(after, sides, strict=True) if s > 0))
            # "Then learning refines that mode only": was a lower component still updated?
            lower = {k for k, s in enumerate(sides) if s < 0}
            updated = any(lower - set(h["lost_support"]) for h in search.history[via_k + 1:])
            entry.setdefault("lower_updated_after_via_point", []).append(updated)
        if name.endswith("_fallback"):
            used = policy.num_components > args.components  # the fallback was kept
            entry.setdefault("fallback_weight_after_via_point", []).append(
                search.history[via_k]["weights"][-1] if used else 0.0)
            entry.setdefault("fallback_used", []).append(used)
            # For the figure: the first trial in which no learnt component passes above
            # and the fallback took the weight (the learnt ones are not updated afterwards).
            rescued = used and all(x < 0 for x in sides[:-1]) and \
                search.history[via_k]["weights"][-1] >= 0.5
            if rescued and "rescue" not in entry:
                entry["rescue"] = {
                    "trial": trial, "weights": policy.weights.tolist(),
                    "mean_paths": [task.paths(c.mean).tolist() for c in policy.components],
                    "std_paths": [c.trajectory_moments(task.times)[1].diagonal(
                        dim1=-2, dim2=-1).sqrt().tolist() for c in policy.components]}
        if trial == 0:
            entry["mean_paths"] = [task.paths(c.mean).tolist() for c in policy.components]
            entry["std_paths"] = [c.trajectory_moments(task.times)[1].diagonal(
                dim1=-2, dim2=-1).sqrt().tolist() for c in policy.components]
            entry["weights_over_iterations"] = [h.get("weights") for h in search.history[1:]]

    out = Path(args.out)
    results = common.load_or_start(out, "multimodal", config, args.fresh)
    common.run_trials(results, out, methods, trials=args.trials, iterations=args.iterations,
                      seed=args.seed, on_trial=on_trial, checkpoints=True)
    results["goals"] = goals(results, float(task(prior.mean[None])[0]), setting["between"])
    results["figure"] = {"via_point": above.position.tolist(), "via_time": above.time,
                         "duration": task.dmp.duration} | setting["figure"]
    common.save(out, results)
    print(common.summary(results))
    print(report(results["goals"], args.trials, setting))
    common.write_figures(out, args)
    return results


def demonstrations(prior: DMPPolicy, seed: int, height: float = 0.3,
                   spread: float = 0.05) -> torch.Tensor:
    """A teacher's 10 demonstrations θ (10, P): 5 arcs over the obstacle, 5 under it.

    Each traces y = ±h sin(π x) at the pace of the prior's mean (its x(t)), with
    h ~ N(height, spread²) (a person draws the detour each time a little differently; the
    disc's 0.3 and 0.05, the gaps' a and h / 2): the prior's mean through its points at
    t = 0.1, …, 1.
    """
    g = torch.Generator().manual_seed(60_000 + seed)
    times = torch.linspace(0.1, 1.0, 10, dtype=torch.float64)
    x = prior.dmp.positions(prior.mean, times, prior.y0)[:, 0]
    demos = []
    for side in (1.0, -1.0):
        for _ in range(5):
            h = side * (height + spread * torch.randn((), generator=g, dtype=torch.float64))
            arc = torch.stack([x, h * torch.sin(torch.pi * x)], -1)
            demos.append(prior.condition([ViaPoint(float(t), y, 1e-4)
                                          for t, y in zip(times, arc, strict=True)]).mean)
    return torch.stack(demos)


def is_taught(method: str) -> bool:
    """Whether the method's mixture gets the teacher's via-point (the mixture_*via_point*)."""
    return "via_point" in method


def goals(results: dict, prior_reward: float, between: float) -> dict:
    """The issue's measures: how often each single Gaussian ends in the obstacle (its mean's
    reward below −0.5: in the disc or grazing it, or on the wall) and between the modes (its
    |y| at x = 0.5 below ``between``: half the disc's radius, or half the gaps' offset),
    how often the mixture keeps both solutions (a component on each side, each with weight
    ≥ 0.1 and reward within 0.1 |prior mean's reward| of the best), and where the via-point
    puts the weight."""
    m = results["methods"]
    out = {}
    for name in (n for n in m if n.startswith("single")):
        # In the disc or grazing it: the final mean's reward below −0.5.
        final = np.asarray([rewards[-1] for rewards in m[name]["rewards"]])
        out[f"{name}_ends_in_the_obstacle"] = float(np.mean(final < -0.5))
        # Between the modes: its mean path near the straight line at the obstacle.
        out[f"{name}_ends_between_the_modes"] = float(np.mean(
            np.abs(m[name]["offset_at_obstacle"]) < between))
    kept = []
    for sides, rewards, weights in zip(m["mixture"]["sides"], m["mixture"]["component_rewards"],
                                       m["mixture"]["weights"], strict=True):
        good = [s for s, r, w in zip(sides, rewards, weights, strict=True)
                if w >= 0.1 and r >= max(rewards) - 0.1 * abs(prior_reward)]
        kept.append(1 in good and -1 in good)
    out["mixture_keeps_both_solutions"] = float(np.mean(kept))
    for name in filter(is_taught, m):
        suffix = name.removeprefix("mixture").replace("_via_point", "")  # "", "_window", …
        upper = np.asarray(m[name]["upper_weight_after_via_point"])
        out[f"via_point_upper_weight_min{suffix}"] = float(upper.min())
        out[f"via_point_upper_weight_0.99_share{suffix}"] = float(np.mean(upper >= 0.99))
        out[f"lower_components_updated_after_via_point{suffix}"] = float(np.mean(
            m[name]["lower_updated_after_via_point"]))
    return out


SINGLE = {"single": "REPS", "single_pibb": "PI^BB", "single_cmaes": "pycma's CMA-ES",
          "single_pibb_held": "PI^BB, exploration held",
          "single_demonstrations": "REPS from both demonstrations"}


def report(goals: dict, trials: int, setting: dict | None = None) -> str:
    """The measures of :func:`goals` as a person reads them: what each share counts.
    ``setting`` is the task's (:func:`task_setting`, the disc's by default): its teacher's
    via-points (a fixed time, a window) and what a reward below −0.5 means there."""
    setting = task_setting("obstacle") if setting is None else setting
    (fixed, window), blocked = setting["via_points"], setting["blocked"]
    at = f"at t = {fixed.time:g}"
    within = "t in [{:g}, {:g}]".format(*window.time_window)
    labels = {"": at, "_fallback": f"{at}, the prior as fallback", "_window": within,
              "_window_fallback": f"{within}, the prior as fallback"}
    singles = [(label, f"{goals[f'{name}_ends_between_the_modes']:.0%} "
                       f"({goals[f'{name}_ends_in_the_obstacle']:.0%})")
               for name, label in SINGLE.items() if f"{name}_ends_between_the_modes" in goals]
    taught = [(label, f"{goals[f'via_point_upper_weight_0.99_share{suffix}']:.0%} "
                      f"({goals[f'via_point_upper_weight_min{suffix}']:.3f}; "
                      f"{goals[f'lower_components_updated_after_via_point{suffix}']:.0%})")
              for suffix, label in labels.items()
              if f"via_point_upper_weight_min{suffix}" in goals]
    width = max(len(label) for label, _ in singles + taught)
    lines = [f"over {trials} trials:",
             f"  a single Gaussian ends between the modes (in brackets: {blocked}):"]
    lines += [f"    {label + ':':<{width + 1}} {value}" for label, value in singles]
    lines.append(f"  the mixture keeps both solutions: {goals['mixture_keeps_both_solutions']:.0%}")
    if taught:
        lines.append("  the via-point moves >= 0.99 of the weight to the upper solution (in "
                     "brackets: the least\n  upper weight; the trials where learning then "
                     "moved a lower component):")
        lines += [f"    {label + ':':<{width + 1}} {value}" for label, value in taught]
    return "\n".join(lines)


if __name__ == "__main__":
    common.run_main(main)
