"""Letter-task rewards: 150 samples x 300-step pen paths, against a per-sample PIL loop
(the paper's overlap reward) and against torch.cdist (the distance reward, the default).

Run: ``python benchmarks/bench_letters.py`` (``--threads N``, default 1).
"""

from __future__ import annotations

import numpy as np
import torch
from _timing import header, report, set_threads, timeit, timeit_pair
from PIL import Image, ImageDraw

from vptorch import DMPPolicy
from vptorch.envs import LetterTask


def pil_rewards(task: LetterTask, paths: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The per-sample baseline: draw each pen path with PIL, count overlapping pixels."""
    out = np.empty(len(paths))
    width = int(task.rasterizer.thickness)
    for i, path in enumerate(paths):
        image = Image.new("1", (task.width, task.height), 0)
        ImageDraw.Draw(image).line([tuple(p) for p in path], fill=1, width=width, joint="curve")
        on = np.count_nonzero(np.asarray(image) & target)
        out[i] = -1e4 / (on + 1)
    return out


def main() -> None:
    set_threads(__doc__)
    header("Letter rewards: 150 samples x 300 steps, default canvas")
    task = LetterTask()
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=500.0, weight_variance=1e5, y0=task.y0)
    policy = prior.condition(task.via_points(30, 1.0))
    theta = policy.sample((150,), generator=torch.Generator().manual_seed(0))
    t_ours = timeit(lambda: task(theta), number=10)
    paths = task.pen_paths(theta).numpy()
    target = task.target.numpy()
    t_pil = timeit(lambda: pil_rewards(task, paths, target), number=3)
    print(f"   canvas {task.height} x {task.width} px, thickness {task.rasterizer.thickness:g} px")
    report("per-sample PIL ImageDraw loop (paths given)", t_pil)
    report("LetterTask rewards (DMP paths + raster)", t_ours, baseline=t_pil,
           baseline_name="PIL", target="<= 20 ms")
    diff = np.abs(task(theta).numpy() - pil_rewards(task, paths, target))
    print(f"   |reward difference| to PIL: median {np.median(diff):.3f}, max {diff.max():.3f} "
          "(edge conventions differ)")

    header("Distance reward: the same 150 pen paths against the word's points")
    distance = LetterTask(reward="distance")
    pens = distance.pen_paths(theta)
    word = distance.word_points.expand(len(pens), *distance.word_points.shape)

    def cdist_distances():
        """The baseline: every pairwise distance by torch.cdist, then the minima, in the
        reward's chunks of 16 samples (one call on all 150 takes 112 MB and is slower)."""
        parts = []
        for start in range(0, len(pens), 16):
            d = torch.cdist(pens[start : start + 16], word[start : start + 16])
            parts.append((d.min(-1).values.mean(-1), d.min(-2).values.mean(-1)))
        return tuple(torch.cat(side) for side in zip(*parts, strict=True))

    t_reward, t_cdist = timeit_pair(lambda: distance.path_distances(pens), cdist_distances,
                                    number=5, repeat=10)
    print(f"   {pens.shape[1]} pen points x {word.shape[1]} word points per sample")
    report("torch.cdist, then min both ways (16 at a time)", t_cdist)
    report("LetterTask.path_distances", t_reward, baseline=t_cdist, baseline_name="cdist")
    same = all(torch.equal(a, b) for a, b in zip(distance.path_distances(pens),
                                                  cdist_distances(), strict=True))
    print(f"   equal to cdist's bit for bit: {same}")


if __name__ == "__main__":
    main()
