"""Letter writing trained through torchrl: its Collector, our actor, REPSLoss and a logger.

    python train/torchrl_loop.py --iterations 13 --seed 0

The same run as ``PolicySearch(prior.condition(via_points), task, samples=150, epsilon=1,
seed=0)`` (tests/test_train_scripts.py checks that both end at the same policy, to the last
digit): the actor samples from the policy with the search's seed, one Collector batch is
one iteration's episodes, ``fit_`` is the closed-form M-step.
"""

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402  (the option types the train/ scripts share)

from vptorch import DMPPolicy, LinearGaussianModule  # noqa: E402
from vptorch.envs import LetterTask  # noqa: E402
from vptorch.envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE  # noqa: E402


def main(argv=None) -> LinearGaussianModule:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    # Checked here: torchrl's Collector reads a negative total_frames as "run forever".
    p.add_argument("--iterations", type=common.at_least(1), default=13)
    p.add_argument("--samples", type=common.at_least(2), default=150,
                   help="episodes per iteration")
    p.add_argument("--seed", type=common.seed, default=0)
    p.add_argument("--log-dir", default="results/torchrl_loop", help="the CSV logger's folder")
    args = p.parse_args(argv)
    # torchrl (and the env and loss built on it) once the options are read: it takes ~4 s,
    # which --help and a usage error need not wait for.
    from torchrl.collectors import Collector
    from torchrl.record.loggers import CSVLogger

    from vptorch.envs import EpisodicEnv
    from vptorch.objectives import REPSLoss

    torch.set_num_threads(1)

    task = LetterTask()  # the paper's prior, conditioned on 30 points of the word
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                 weight_variance=PAPER_WEIGHT_VARIANCE, y0=task.y0)
    start = prior.condition(task.via_points(30))
    policy = LinearGaussianModule(task.dmp.num_params)
    policy.set(mean_matrix=start.mean_matrix, scale_tril=start.scale_tril)

    env = EpisodicEnv(task, task.dmp.num_params, batch_size=(args.samples,))
    actor = policy.as_actor(generator=torch.Generator().manual_seed(args.seed))
    loss_fn = REPSLoss(policy, epsilon=1.0)
    logger = CSVLogger("letters", log_dir=args.log_dir)
    # use_buffers=False: no trial call of the actor at construction, so the first batch is
    # the seed's first draw (as PolicySearch's).
    collector = Collector(env, actor, frames_per_batch=args.samples,
                          total_frames=args.samples * args.iterations, use_buffers=False)
    for iteration, batch in enumerate(collector, start=1):  # one batch: one iteration
        metrics = loss_fn.fit_(batch, min_variance=1e-6)  # the closed-form M-step
        reward = float(task(policy.mean_matrix.detach().T)[0])  # the mean policy's reward
        logger.log_scalar("reward", reward, step=iteration)
        for key in ("eta", "kl", "ess", "policy_kl"):
            logger.log_scalar(key, float(metrics[key]), step=iteration)
        print(f"iteration {iteration:3d}: reward of the mean {reward:9.4f}, "
              f"ESS {float(metrics['ess']):6.1f}")
    collector.shutdown()
    return policy


if __name__ == "__main__":
    main()
