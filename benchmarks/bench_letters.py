"""Letter-task rewards: 150 samples x 300-step pen paths, against a per-sample PIL loop.

Run: ``python benchmarks/bench_letters.py`` (``--threads N``, default 1).
"""

from __future__ import annotations

import numpy as np
import torch
from _timing import header, report, set_threads, timeit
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


if __name__ == "__main__":
    main()
