"""Every method, with and without via-points, at matched episode budgets.

    python benchmarks/policy_search.py --quick                       # a smoke run, ~1 min
    python benchmarks/policy_search.py                               # the reference table
    python benchmarks/policy_search.py --tasks viapoint_1d viapoint_2d --methods reps cmaes

Methods (``vptorch.methods``): ``reps`` (the paper's), ``reps_kl`` (with the decoupled
trust region, mean 1.0 / covariance 0.5), ``cmaes`` (pycma), ``pibb``; ``creps`` and
``creps_kl`` on the contextual task. ``NAME+via_points`` starts from the prior conditioned
on the task's via-point(s), as a teacher would give them. Every trial of every method sees the same
episodes per update and the same number of updates; each trial seeds itself, so a rerun
(or a resumed one) gives the same numbers. The curves are the reward of the mean policy
after each update (the contextual task: averaged over 64 fixed contexts).

Tasks:

- ``viapoint_1d`` / ``viapoint_2d``: dmpbbo's via-point task, rebuilt from its definition
  (``demos/python/bbo_of_dmps``): τ = 0.5 s, start 1.8 (2-D (1.8, 2.0)), goal 4.0
  ((4.0, 3.0)), 10 basis functions per dimension, weights only searched (the goal fixed)
  from N(0, 1000 I), roll-out over 1.5 τ at dt = 0.01 (76 steps), cost
  max(0, ‖y(t*) − v‖ − 0.1) with v = 3 at t* = 0.3 s (2-D: (3, 3) at the closest time step)
  plus 5e-5 Σ ÿ² / (D · 76); 10 samples × 40 updates. Our DMP's dynamics are not dmpbbo's
  (see ``vptorch.dmp``), so its own numbers stand beside ours, not in the same row. The
  teacher's via-point: v at 0.3 s (2-D: at 0.25 s, half-way).
- ``contextual_sphere``: −‖θ + G s‖², θ ∈ R²⁰, s ~ U[1, 2)², G fixed (seeded), features
  Φ = (s, 1), 50 samples × 30 updates: the C-REPS benchmark of bolero's C-CMA-ES study.
  Non-contextual methods learn one θ for all contexts (no via-points here: no teacher).
- ``letters`` (Fig 4: 30 via-points, the paper's prior, the distance reward) and
  ``insertion`` (Fig 2: the Cartesian via-point over the hole, peg down), 150 × 30.

Writes ``--out`` (JSON: the DESIGN.md results schema per task), a markdown table beside it
and one learning-curve figure per task.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
import common  # noqa: E402

from vptorch import CMAES, CREPS, DMP, PIBB, REPS, DMPPolicy, PolicySearch, ViaPoint  # noqa: E402

ALL_TASKS = ("viapoint_1d", "viapoint_2d", "contextual_sphere", "letters", "insertion")
ALL_METHODS = ("reps", "reps_kl", "cmaes", "pibb", "creps", "creps_kl")
DMPBBO = {  # dmpbbo's PI^BB-style updater on its own DMPs, 20 seeds (from the issue)
    "viapoint_1d": {"after_10": 0.150, "after_40": "0.107 ± 0.038"},
    "viapoint_2d": {"after_10": 0.132, "after_40": "0.099 ± 0.027"},
}


class Task:
    """What the suite needs of a task: a prior, rewards, an evaluation, a teacher's via-points."""

    contextual = False
    via_points: list | None = None
    fit_options = {"min_variance": 1e-8}

    def evaluate(self, policy) -> float:
        """Reward of the mean policy."""
        return float(self.reward(policy.mean_matrix[..., -1][None])[0])

    def measures(self, policy) -> dict:
        """Per-trial figures of the final policy besides its reward (stored per trial)."""
        return {}


class Viapoint(Task):
    """dmpbbo's via-point task with our DMP."""

    def __init__(self, dims: int) -> None:
        self.name = f"viapoint_{dims}d"
        self.samples, self.updates = 10, 40
        self.threshold = -0.107 if dims == 1 else -0.099  # dmpbbo's cost after 40 updates
        tau = 0.5
        instants = torch.linspace(0, tau, 10, dtype=torch.float64)
        alpha_z = math.log(100.0) / tau
        self.dmp = DMP(dims, 10, duration=1.5 * tau, alpha_z=alpha_z,
                       centers=torch.exp(-alpha_z * instants))
        self.times = torch.arange(76, dtype=torch.float64) * 0.01
        self.y0 = torch.tensor([1.8, 2.0][:dims], dtype=torch.float64)
        goal = torch.tensor([4.0, 3.0][:dims], dtype=torch.float64)
        self.viapoint = torch.full((dims,), 3.0, dtype=torch.float64)
        self.dims = dims
        # Weights only: the goal is fixed (a variance of 1e-12 keeps Σ positive definite).
        self.prior = DMPPolicy.from_prior(self.dmp, goal_variance=1e-12, weight_variance=1000.0,
                                          y0=self.y0, goal_mean=goal)
        self.via_points = [ViaPoint(0.3 if dims == 1 else 0.25, self.viapoint, 1e-4)]

    def reward(self, theta, context=None):
        y = self.dmp.positions(theta, self.times, self.y0)  # (N, 76, D)
        acc = self.dmp.accelerations(theta, self.times, self.y0)
        if self.dims == 1:
            at = y[:, 30]  # t* = 0.3 s
        else:  # the closest time step
            at = y.gather(1, (y - self.viapoint).norm(dim=-1).argmin(1)[:, None, None]
                          .expand(-1, 1, self.dims))[:, 0]
        miss = ((at - self.viapoint).norm(dim=-1) - 0.1).clamp_min(0)
        return -(miss + 5e-5 * acc.pow(2).sum((-1, -2)) / (self.dims * 76))


class ContextualSphere(Task):
    name = "contextual_sphere"
    contextual = True
    threshold = -1.0

    def __init__(self) -> None:
        self.samples, self.updates = 50, 30
        self.dmp = DMP(2, 9)  # only as the carrier of a 20-dimensional θ
        g = torch.Generator().manual_seed(20160509)
        self.G = torch.randn(20, 2, generator=g, dtype=torch.float64)
        self.prior = DMPPolicy.from_prior(self.dmp, goal_variance=1.0, weight_variance=1.0,
                                          y0=torch.zeros(2, dtype=torch.float64),
                                          num_features=3,
                                          context=torch.tensor([1.5, 1.5, 1.0],
                                                               dtype=torch.float64))
        g = torch.Generator().manual_seed(7)
        self.test_contexts = self.contexts(64, g)

    def contexts(self, n, generator):
        s = 1 + torch.rand(n, 2, generator=generator, dtype=torch.float64)
        return torch.cat([s, torch.ones(n, 1, dtype=torch.float64)], -1)

    def reward(self, theta, context):
        return -(theta + context[:, :2] @ self.G.mT).pow(2).sum(-1)

    def evaluate(self, policy) -> float:
        phi = self.test_contexts
        theta = phi @ policy.mean_matrix.mT if policy.num_features > 1 else \
            policy.loc.expand(len(phi), -1)
        return float(self.reward(theta, phi).mean())


class Letters(Task):
    name = "letters"
    threshold = -1.0  # px: the distance reward of a legible word

    def __init__(self) -> None:
        from vptorch.envs import LetterTask
        from vptorch.envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE

        self.samples, self.updates = 150, 30
        self.task = LetterTask(reward="distance")
        self.prior = DMPPolicy.from_prior(self.task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                          weight_variance=PAPER_WEIGHT_VARIANCE, y0=self.task.y0)
        self.via_points = self.task.via_points(30)
        self.fit_options = {"min_variance": 1e-6}

    def reward(self, theta, context=None):
        return self.task(theta)

    def measures(self, policy) -> dict:
        return {"final_iou": float(self.task.iou(policy.mean))}  # legibility, as train/letters


class Insertion(Task):
    name = "insertion"
    threshold = -4.0  # cm²: within 2 cm

    def __init__(self) -> None:
        from vptorch.envs.insertion import (
            GOAL_VARIANCE,
            PEG_DOWN,
            WEIGHT_VARIANCE,
            InsertionTask,
        )
        from vptorch.kinematics import CartesianViaPoint

        self.samples, self.updates = 150, 30
        self.task = InsertionTask(threads=2)
        self.prior = DMPPolicy.from_prior(self.task.dmp, goal_variance=GOAL_VARIANCE,
                                          weight_variance=WEIGHT_VARIANCE, y0=self.task.y0)
        above = self.task.above_hole(0.03)
        self.via_points = [CartesianViaPoint(0.5, above, 1e-3, self.task.kinematics,
                                             orientation=PEG_DOWN, orientation_variance=1e-2)]

    def reward(self, theta, context=None):
        return self.task(theta)


def make_task(name: str) -> Task:
    return {"viapoint_1d": lambda: Viapoint(1), "viapoint_2d": lambda: Viapoint(2),
            "contextual_sphere": ContextualSphere, "letters": Letters,
            "insertion": Insertion}[name]()


def make_method(name: str, task: Task):
    epsilon = 0.5 if task.name == "insertion" else 1.0
    # ``_kl``: the decoupled trust region of benchmarks/bench_reps.py's matched budget
    # (mean 1.0, covariance 0.5; chosen there on the 49-dimensional quadratic, not here).
    bounds = {"kl_bound": 1.0, "covariance_kl_bound": 0.5} if name.endswith("_kl") else {}
    if name.startswith("reps"):
        return REPS(epsilon, fit_options=task.fit_options, **bounds)
    if name.startswith("creps"):
        return CREPS(epsilon, fit_options=task.fit_options, **bounds)
    if name == "cmaes":
        return CMAES()
    if name == "pibb":
        return PIBB()
    raise ValueError(name)


def configurations(task: Task, methods) -> list[tuple[str, str, bool]]:
    """(entry name, method, with via-points) for the methods that apply to the task."""
    out = []
    for m in methods:
        if m.startswith("creps") and not task.contextual:
            continue  # CREPS needs contexts; the others run on the contextual task blind
        out.append((m, m, False))
        if task.via_points:
            out.append((f"{m}+via_points", m, True))
    return out


def run_trial(task: Task, method: str, via: bool, seed: int):
    """(curve, seconds, history, measures) of one trial: the reward of the mean after each
    update, and the task's :meth:`Task.measures` of the final policy."""
    contextual_method = method.startswith("creps")
    prior = task.prior
    if task.contextual and not contextual_method:
        # One θ for every context: a non-contextual policy; the task draws the contexts.
        prior = DMPPolicy(task.dmp, prior.mean_matrix[..., -1:], scale_tril=prior.scale_tril,
                          y0=prior.y0)
        g = torch.Generator().manual_seed(seed + 10_000)

        def reward(theta):
            return task.reward(theta, task.contexts(theta.shape[0], g))
    else:
        reward = task.reward
    search = PolicySearch(prior, reward, samples=task.samples, seed=seed,
                          method=make_method(method, task),
                          via_points=task.via_points if via else None,
                          contexts=task.contexts if contextual_method else None)
    curve = [task.evaluate(search.policy)]
    start = time.perf_counter()
    for _ in range(task.updates):
        search.step()
        curve.append(task.evaluate(search.policy))
    return curve, time.perf_counter() - start, search.history, task.measures(search.policy)


_TASKS: dict = {}


def run_named_trial(task_name: str, updates: int, method: str, via: bool, seed: int):
    """:func:`run_trial` by names: what a Ray worker runs (it builds the task once)."""
    torch.set_num_threads(1)
    if task_name not in _TASKS:
        _TASKS[task_name] = make_task(task_name)
    task = _TASKS[task_name]
    task.updates = updates
    return run_trial(task, method, via, seed)


def ray_runner(address: str):
    """A function like :func:`run_named_trial` that returns a Ray future, and ``ray.get``."""
    ray = common.start_ray(address, Path(__file__).resolve().parent)
    return ray.remote(num_cpus=1)(run_named_trial).remote, ray.get


def episodes_to(curve, samples: int, threshold: float):
    hit = [i for i, r in enumerate(curve) if r >= threshold]
    return None if not hit else hit[0] * samples


def table(results: dict) -> str:
    lines = ["| task | method | final reward of the mean | episodes to the threshold | "
             "wall time per trial |", "|---|---|---|---|---|"]
    for task_name, entry in results["tasks"].items():
        for name, m in entry["methods"].items():
            finals = np.array([r[-1] for r in m["rewards"]])
            hits = [h for h in m["episodes_to_threshold"] if h is not None]
            reached = (f"{int(np.median(hits))} (median, {len(hits)} / {len(finals)} reach "
                       f"{entry['threshold']:g})") if hits else \
                f"never ({entry['threshold']:g})"
            iou = f" (IoU {np.mean(m['final_iou']):.3f})" if "final_iou" in m else ""
            lines.append(f"| {task_name} | {name} | {finals.mean():.4g} ± {finals.std():.2g}"
                         f"{iou} | {reached} | {np.mean(m['seconds']):.2f} s |")
    return "\n".join(lines)


def plot(results: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for task_name, entry in results["tasks"].items():
        fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
        bases = list(dict.fromkeys(name.split("+")[0] for name in entry["methods"]))
        for name, m in entry["methods"].items():
            r = -np.asarray(m["rewards"])
            median = np.median(r, 0)
            low, high = np.percentile(r, 25, 0), np.percentile(r, 75, 0)
            color = f"C{bases.index(name.split('+')[0])}"  # a method's colour, ± via-points
            style = "-" if "+via_points" in name else "--"
            ax.plot(m["samples"], median, style, color=color, label=name)
            ax.fill_between(m["samples"], low, high, color=color, alpha=0.15)
        ax.axhline(-entry["threshold"], color="0.5", lw=0.8, ls=":", label="threshold")
        ax.set(xlabel="episodes", ylabel="cost of the mean (−reward, log)", yscale="log",
               title=f"{task_name}: median and quartiles over {results['config']['trials']} "
                     "trials")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        png = out.with_name(f"{out.stem}_{task_name}.png")
        fig.savefig(png, dpi=110)
        plt.close(fig)
        written.append(png)
    return written


def build_parser():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=common.HelpFormatter)
    p.add_argument("--tasks", nargs="+", choices=ALL_TASKS, default=list(ALL_TASKS))
    p.add_argument("--methods", nargs="+", choices=ALL_METHODS, default=list(ALL_METHODS))
    p.add_argument("--trials", type=common.at_least(1), default=10)
    p.add_argument("--budget", type=common.at_least(1), default=None,
                   help="updates per trial (default: the task's)")
    p.add_argument("--seed", type=common.seed, default=1000, help="trial t uses seed + t")
    p.add_argument("--quick", action="store_true",
                   help="2 trials, 5 updates, the cheap tasks only unless --tasks")
    p.add_argument("--out", default="results/policy_search.json")
    p.add_argument("--fresh", action="store_true", help="start over (ignore --out)")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks: on a local cluster, or at ADDRESS (e.g. "
                        "auto after `ray start --head`); the same JSON as a serial run")
    common.add_logger(p)
    return p


def main(argv=None) -> dict:
    p = build_parser()
    args = p.parse_args(argv)
    common.check_out(p, args.out)
    if args.quick:
        args.trials, args.budget = 2, args.budget or 5
        if argv is None or "--tasks" not in argv:
            args.tasks = ["viapoint_1d", "viapoint_2d", "contextual_sphere"]
    torch.set_num_threads(1)
    out = Path(args.out)
    config = {"trials": args.trials, "budget": args.budget, "seed": args.seed,
              "methods": args.methods}
    results = {"experiment": "policy_search", "config": config, "tasks": {}}
    if out.exists() and not args.fresh:
        stored = json.loads(out.read_text())
        if stored.get("config") == config:
            results = stored  # resume: finished trials are skipped
        else:
            sys.exit(f"{out} holds a run with other settings ({stored.get('config')}); "
                     "pass --fresh or another --out")
    if args.ray is not None:
        submit, get = ray_runner(args.ray)
    else:
        submit, get = run_named_trial, (lambda x: x)
    logger = common.make_logger(args.logger, out, "policy_search")
    # Submit every missing trial first (Ray runs them in parallel), then collect in order,
    # so a Ray run fills the JSON exactly as a serial one.
    todo = []
    for task_name in args.tasks:
        task = make_task(task_name)
        if args.budget:
            task.updates = args.budget
        entry = results["tasks"].setdefault(task_name, {
            "samples_per_update": task.samples, "updates": task.updates,
            "threshold": task.threshold, "methods": {}})
        if task_name in DMPBBO:
            entry["dmpbbo_pibb_cost"] = DMPBBO[task_name]
        for name, method, via in configurations(task, args.methods):
            m = entry["methods"].setdefault(name, {
                "samples": [task.samples * k for k in range(task.updates + 1)],
                "rewards": [], "seconds": [], "episodes_to_threshold": []})
            for trial in range(len(m["rewards"]), args.trials):
                job = submit(task_name, task.updates, method, via, args.seed + trial)
                todo.append((task_name, task.samples, task.threshold, name, trial, m, job))
    for task_name, samples, threshold, name, trial, m, job in todo:
        curve, seconds, history, measures = get(job)
        for key, value in measures.items():
            m.setdefault(key, []).append(value)
        m["rewards"].append(curve)
        m["seconds"].append(seconds)
        m["episodes_to_threshold"].append(episodes_to(curve, samples, threshold))
        if logger is not None:
            common.log_history(logger, f"{task_name}/{name}/trial{trial}", history)
        print(f"{task_name:>17} {name:>17} trial {trial}: {curve[0]:.4g} -> {curve[-1]:.4g} "
              f"({seconds:.1f} s)", flush=True)
        common.save(out, results)
    common.save(out, results)
    markdown = table(results)
    out.with_suffix(".md").write_text(markdown + "\n")
    print(markdown)
    if not args.no_plot:
        for png in plot(results, out):
            print(f"figure: {png}")
    return results


if __name__ == "__main__":
    main()
