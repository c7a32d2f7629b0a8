"""Import time of ``vptorch`` against ``import torch``, each in fresh interpreters.

    python benchmarks/bench_import.py [--repeats 7]

``import vptorch`` must not load torchrl, tensordict or MuJoCo (they load on first use of the
loss modules and the tasks). Goal: at most 1.3x torch's own import. Prints the medians over
``--repeats`` fresh processes of each, interleaved so that disk caches favour neither.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys

PROBE = ("import time; t = time.perf_counter(); import {module}; "
         "print(time.perf_counter() - t)")


def import_seconds(module: str) -> float:
    out = subprocess.run([sys.executable, "-c", PROBE.format(module=module)], check=True,
                         capture_output=True, text=True).stdout
    return float(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    repeats = parser.parse_args().repeats
    import_seconds("vptorch")  # warm the file cache for both
    torch_times, ours = [], []
    for _ in range(repeats):
        torch_times.append(import_seconds("torch"))
        ours.append(import_seconds("vptorch"))
    base, mine = statistics.median(torch_times), statistics.median(ours)
    loaded = subprocess.run(
        [sys.executable, "-c", "import sys, vptorch; print(' '.join(m for m in "
         "('torchrl', 'tensordict', 'mujoco', 'pytorch_kinematics') if m in sys.modules))"],
        check=True, capture_output=True, text=True).stdout.strip()
    print("== import time, fresh processes, median of", repeats)
    print(f"   import torch     {base * 1e3:8.1f} ms")
    print(f"   import vptorch   {mine * 1e3:8.1f} ms   {mine / base:5.2f}x torch (target <= 1.3x)")
    print(f"   heavy modules loaded by import vptorch: {loaded or 'none'}")


if __name__ == "__main__":
    main()
