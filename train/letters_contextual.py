"""Letter writing across rotations and scales with contextual via-point models: Fig 8.

    python train/letters_contextual.py --quick
    python train/letters_contextual.py              # 10 trials, the paper's settings
    python train/letters_contextual.py --via-points 15 --kl-bound 4 --iterations 40 \
        --covariance-kl-bound 1 --slope-prior 300   # within 10 % at equal episodes

Methods (Sec. 4.2.3):
- ``contextual_reps``: a linear-Gaussian policy θ ~ N(A Φ, Σ) over features
  Φ = (s_x cos θ, s_y cos θ, s_x sin θ, s_y sin θ, 1), conditioned on linear via-point models
  y* = B Φ fitted by least squares from via-points shown on 20 random contexts (exact here,
  since the transform is linear in Φ), then contextual REPS with a fresh context per episode
  (rotation in [−45°, 45°], scales in [0.6, 1.4]); its reward is averaged over fresh contexts.
- ``single_context``: the same word, untransformed, via-points and plain REPS.

C-REPS fits a mean matrix A of F = 5 columns from the same episodes that fit single-context
REPS's one column, so at equal episodes its step is noisier. ``--slope-prior`` damps that
noise with a prior on A's context columns at the sampling policy's; it pays only when
``--covariance-kl-bound`` keeps Σ from collapsing first (README, "The contextual goal").
``--contextual-samples`` gives C-REPS more episodes per iteration instead (the plot's x-axis
counts them).

C-REPS's value baseline uses the features and their pairwise products by default
(``--baseline linear`` for Φ alone): the reward depends on the context non-linearly (a word
scaled by s has ~s more pixels to hit, and s = |(Φ₁, Φ₃)| is not linear in Φ), and a linear
baseline leaves that in the weights, which then favour easy contexts over good parameters.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

from vptorch import DMPPolicy, PolicySearch  # noqa: E402
from vptorch.envs import LetterTask  # noqa: E402
from vptorch.envs.letters import (  # noqa: E402
    PAPER_GOAL_VARIANCE,
    PAPER_WEIGHT_VARIANCE,
    context_features,
)


def build_parser():
    p = common.parser(__doc__, out="results/letters_contextual.json", trials=10, iterations=13,
                      samples=150, quick={"trials": 2})
    common.add_letter_options(p)
    p.add_argument("--ridge", type=common.non_negative_float, default=1e-6,
                   help="ridge of the weighted regression on the context features")
    p.add_argument("--slope-prior", type=common.non_negative_float, default=0.0,
                   help="C-REPS: pseudo-episodes of a prior on A's context columns at the "
                        "sampling policy's (weighted_fit's prior_episodes; 0: none)")
    p.add_argument("--contextual-samples", type=common.at_least(2), default=None,
                   help="episodes per iteration of contextual REPS (default: --samples)")
    p.add_argument("--evaluation-contexts", type=common.at_least(1), default=64,
                   help="fresh contexts over which the mean policy's reward is averaged")
    p.add_argument("--baseline", choices=["quadratic", "linear"], default="quadratic",
                   help="features of C-REPS's value baseline")
    return p


def quadratic_features(phi: torch.Tensor) -> torch.Tensor:
    """(Φ₁…Φ₄, all products Φ_i Φ_j, 1): the value baseline's features, (N, 15)."""
    i, j = torch.triu_indices(4, 4)
    return torch.cat([phi[:, :4], phi[:, i] * phi[:, j], phi[:, 4:]], 1)


def iou_at_contexts(task: LetterTask, policy, contexts: torch.Tensor) -> list[float]:
    """The IoU of the policy's mean at each context (F,) of ``contexts`` (N, F) with the word
    as that context transforms it."""
    return task.iou(contexts @ policy.mean_matrix.mT, contexts).tolist()


def _relative(change: float, worse: str, better: str) -> str:
    """``change``, a relative change of a cost (the negated reward: > 0 is worse), in words:
    "30% below" rather than "+30% of" (the letters' rewards are negative, so their ratio
    minus one has the cost's sign)."""
    return f"{abs(change):.0%} {worse if change > 0 else better}"


def main(argv=None) -> dict:
    args = common.parse(build_parser(), argv)
    config = {k: v for k, v in vars(args).items() if k not in ("out", "fresh", "no_plot")}
    task = LetterTask(args.word, reward=args.reward, contextual=True)
    identity = context_features(0.0, 1.0, 1.0)
    contextual_prior = DMPPolicy.from_prior(
        task.dmp, goal_variance=PAPER_GOAL_VARIANCE, weight_variance=PAPER_WEIGHT_VARIANCE,
        y0=task.y0, num_features=5, context=identity)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                 weight_variance=PAPER_WEIGHT_VARIANCE, y0=task.y0)
    # The teacher shows the via-points on 20 random contexts; B is regressed from them.
    models = task.fit_via_point_models(args.via_points, args.via_variance,
                                       generator=torch.Generator().manual_seed(args.seed))
    fixed = task.via_points(args.via_points, args.via_variance)
    fit = {"min_variance": args.min_variance}

    methods = {
        "contextual_reps": lambda seed: PolicySearch(
            contextual_prior, task, samples=args.contextual_samples or args.samples,
            epsilon=args.epsilon,
            via_points=models, contexts=task.sample_contexts,
            evaluation_contexts=args.evaluation_contexts, **common.kl_bounds(args),
            baseline_features=quadratic_features if args.baseline == "quadratic" else None,
            fit_options=fit | {"ridge": args.ridge, "prior_episodes": args.slope_prior},
            seed=seed),
        "single_context": lambda seed: PolicySearch(
            prior, task, samples=args.samples, epsilon=args.epsilon, via_points=fixed,
            **common.kl_bounds(args), fit_options=fit, seed=seed),
    }
    out = Path(args.out)
    results = common.load_or_start(out, "letters_contextual", config, args.fresh)
    examples = [("-40°, s = (0.7, 1.3)", -40, 0.7, 1.3), ("0°, s = (1, 1)", 0, 1.0, 1.0),
                ("+30°, s = (1.4, 0.6)", 30, 1.4, 0.6)]

    # Legibility on fresh contexts, the same for every trial (their own stream).
    iou_contexts = task.sample_contexts(args.evaluation_contexts,
                                        torch.Generator().manual_seed(7_000_000 + args.seed))

    def on_trial(name, trial, search, entry):
        if name == "contextual_reps":
            final = iou_at_contexts(task, search.policy, iou_contexts)
            entry.setdefault("final_iou_contexts", []).append(final)
            entry.setdefault("final_iou", []).append(sum(final) / len(final))
            initial_iou = iou_at_contexts(task, contextual_prior.condition(models), iou_contexts)
            entry.setdefault("initial_iou", []).append(sum(initial_iou) / len(initial_iou))
        else:
            entry.setdefault("final_iou", []).append(float(task.iou(search.policy.mean)))
            entry.setdefault("initial_iou", []).append(float(task.iou(
                prior.condition(fixed).mean)))
        if name != "contextual_reps" or trial != 0:
            return
        initial = contextual_prior.condition(models)
        shown = []
        for label, degrees, sx, sy in examples:
            phi = context_features(math.radians(degrees), sx, sy)
            shown.append({
                "label": label,
                "target": common.image_rows(task.render_target(phi[None])[0]),
                "initial_path": initial.with_context(phi).mean_trajectory(task.times).tolist(),
                "final_path": search.policy.with_context(phi).mean_trajectory(task.times).tolist(),
            })
        results["figure"] = {"examples": shown}

    common.run_trials(results, out, methods, trials=args.trials, iterations=args.iterations,
                      seed=args.seed, on_trial=on_trial)
    print(common.summary(results))
    ctx = torch.tensor(results["methods"]["contextual_reps"]["rewards"]).mean(0)
    single = torch.tensor(results["methods"]["single_context"]["rewards"]).mean(0)
    improvement = 1 - float(ctx[-1] / ctx[0])
    gap = float(ctx[-1] / single[-1]) - 1
    episodes = {name: entry["samples"][-1] for name, entry in results["methods"].items()}
    iou = np.asarray(results["methods"]["contextual_reps"]["final_iou_contexts"])
    results["goals"] = {"improvement": improvement, "gap_to_single_context": gap,
                        "episodes": episodes, "final_iou": float(iou.mean()),
                        "share_of_contexts_iou_0.6": float((iou >= 0.6).mean())}
    common.save(out, results)
    print(f"contextual REPS: {ctx[0]:.4g} -> {ctx[-1]:.4g}, "
          f"{_relative(-improvement, 'worse', 'better')} than its initial mean; "
          f"{_relative(gap, 'below', 'above')} the single-context curve's {single[-1]:.4g} "
          f"(episodes: {episodes['contextual_reps']} contextual, "
          f"{episodes['single_context']} single)")
    width = common.name_width(results["methods"])
    for name, entry in results["methods"].items():
        print(f"{name:>{width}}: IoU with the word {np.mean(entry['initial_iou']):.3f} -> "
              f"{np.mean(entry['final_iou']):.3f}")
    print(f"contextual REPS: IoU >= 0.6 in {results['goals']['share_of_contexts_iou_0.6']:.0%} "
          f"of {iou.shape[1]} fresh contexts x {iou.shape[0]} trials")
    common.write_figures(out, args)
    return results


if __name__ == "__main__":
    common.run_main(main)
