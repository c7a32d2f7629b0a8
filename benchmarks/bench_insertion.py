"""Insertion roll-outs: 150 roll-outs of a 1-s movement (500 physics steps).

Measured in the same run: the task's overhead (DMP joint targets, reward) on top of bare
``mujoco.rollout`` with the same threads, and the task against a Python ``mj_step`` loop.

Run: ``python benchmarks/bench_insertion.py``
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import mujoco
import mujoco.rollout
import numpy as np
import torch
from _timing import header, report, timeit, timeit_pair

from vptorch.envs.insertion import InsertionTask


def python_loop(task: InsertionTask, control: np.ndarray) -> np.ndarray:
    """The baseline: one MjData, mj_step per physics step, sensor read per step."""
    model, data = task.model, mujoco.MjData(task.model)
    out = np.empty((control.shape[0], control.shape[1], 3))
    for i in range(control.shape[0]):
        mujoco.mj_setState(model, data, task._initial_state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        for k in range(control.shape[1]):
            data.ctrl[:] = control[i, k]
            mujoco.mj_step(model, data)
            out[i, k] = data.sensordata[:3]
    return out


def threaded_loop(task: InsertionTask, control: np.ndarray, threads: int = 2) -> np.ndarray:
    """The same loop over ``threads`` Python threads, each with its share of the roll-outs and
    its own MjData (how much they overlap under the GIL is what this measures)."""
    chunks = np.array_split(np.arange(control.shape[0]), threads)
    with ThreadPoolExecutor(threads) as pool:
        parts = list(pool.map(lambda idx: python_loop(task, control[idx]), chunks))
    return np.concatenate(parts)


def main() -> None:
    torch.set_num_threads(1)
    header("Insertion: 150 roll-outs x 500 steps (1 s at dt = 2 ms)")
    task = InsertionTask(threads=2)
    g = torch.Generator().manual_seed(0)
    theta = torch.zeros(150, task.num_params, dtype=torch.float64)
    theta.view(150, 7, -1)[:, :, 0] = task.y0
    theta += torch.randn(theta.shape, generator=g, dtype=torch.float64) * 0.3
    control = task.joint_targets(theta).numpy()
    state0 = np.tile(task._initial_state, (150, 1))
    pool = mujoco.rollout.Rollout(nthread=2)
    data = [mujoco.MjData(task.model) for _ in range(2)]
    # The overhead is a ratio of two similar times: timed in alternating rounds, so that the
    # VM's drift (2x over seconds here) does not enter it.
    t_task, t_bare = timeit_pair(lambda: task(theta),
                                 lambda: pool.rollout(task.model, data, state0, control),
                                 number=2, repeat=8)
    t_loop = timeit(lambda: python_loop(task, control), number=1, repeat=2)
    t_loop2 = timeit(lambda: threaded_loop(task, control), number=1, repeat=2)
    report("Python mj_step loop (1 thread)", t_loop)
    report("Python mj_step loop on 2 threads", t_loop2, baseline=t_loop,
           baseline_name="1 thread")
    report("bare mujoco.rollout, 2 threads", t_bare, baseline=t_loop, baseline_name="the loop")
    report("InsertionTask(theta) -> rewards, 2 threads", t_task, baseline=t_loop,
           baseline_name="the loop", target=">= 1.9x faster than the loop")
    report("the same against the loop on 2 threads", t_task, baseline=t_loop2,
           baseline_name="the 2-thread loop")
    print(f"   task overhead on top of bare rollout: {100 * (t_task / t_bare - 1):.1f} % "
          "(target <= 10 %)")
    ours = task.rollout(theta).tip.numpy()
    ref = python_loop(task, control[:5])
    print(f"   tip paths, rollout vs mj_step loop: max |difference| "
          f"{np.abs(ours[:5] - ref).max():.2e} m")


if __name__ == "__main__":
    main()
