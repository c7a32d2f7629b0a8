"""Trials on Ray against the same trials in-process: the overhead of a Ray run.

The experiment: ``benchmarks/policy_search.py --tasks letters --methods reps --trials 4
--budget 10`` (8 trials of 150 episodes x 10 updates), serial, then on a local Ray
cluster with 2 CPUs (``ray.init`` timed apart: a cluster is started once and reused, and so
are its workers, which import torch and vptorch once each: a task on each worker first,
timed apart too). The two runs write the same JSON but for the measured wall times (checked
here too).

Run: ``python benchmarks/bench_ray.py``
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ARGS = ["--tasks", "letters", "--methods", "reps", "--trials", "4", "--budget", "10",
        "--no-plot"]


def _import_the_suite() -> int:
    """In a Ray worker: import what every trial needs (torch, vptorch, the tasks); its pid."""
    import os

    import policy_search  # noqa: F401  (on the workers' PYTHONPATH, as the trials find it)

    return os.getpid()


def main() -> None:
    import ray

    spec = importlib.util.spec_from_file_location("policy_search", HERE / "policy_search.py")
    suite = importlib.util.module_from_spec(spec)
    sys.modules["policy_search"] = suite
    spec.loader.exec_module(suite)
    print("== Ray: 8 letter trials (150 episodes x 10 updates), serial vs a local cluster")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        serial = suite.main([*ARGS, "--out", f"{tmp}/serial.json"])
        t_serial = time.perf_counter() - start
        start = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {"PYTHONPATH": f"{HERE}:{HERE.parent / 'train'}"}})
        t_init = time.perf_counter() - start
        start = time.perf_counter()
        warm = ray.remote(num_cpus=1)(_import_the_suite)
        workers = set(ray.get([warm.remote() for _ in range(2)]))  # both at once: 2 workers
        t_warm = time.perf_counter() - start
        start = time.perf_counter()
        on_ray = suite.main([*ARGS, "--out", f"{tmp}/ray.json", "--ray"])
        t_ray = time.perf_counter() - start
        ray.shutdown()
    same = all(a["rewards"] == b["rewards"]
               for t in serial["tasks"]
               for a, b in zip(serial["tasks"][t]["methods"].values(),
                               on_ray["tasks"][t]["methods"].values(), strict=True))
    print(f"   serial                         {t_serial:8.2f} s")
    print(f"   Ray, 2 CPUs (cluster running)  {t_ray:8.2f} s   {t_ray / t_serial:5.2f}x the "
          f"serial time (goal <= 1.15x)")
    print(f"   ray.init                       {t_init:8.2f} s   (once per cluster)")
    print(f"   the workers' imports           {t_warm:8.2f} s   (once per worker; "
          f"{len(workers)} workers)")
    print(f"   same rewards: {same}")


if __name__ == "__main__":
    main()
