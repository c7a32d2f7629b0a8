"""Timing helpers shared by the benchmarks: best-of-repeats, medians, thread counts."""

from __future__ import annotations

import argparse
import platform
import time

import torch


def timeit(fn, *, number: int = 20, repeat: int = 7) -> float:
    """Best mean time of ``number`` calls over ``repeat`` rounds, in seconds."""
    fn()  # warm-up (caches, allocator)
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def timeit_pair(fn, baseline, *, number: int = 20, repeat: int = 15) -> tuple[float, float]:
    """Best mean times (seconds) of ``fn`` and ``baseline``, measured in alternating rounds.

    On a shared VM the speed drifts over seconds; timing the two one after the other lets
    the drift into their ratio (±30 % here). Alternating rounds expose both to the same
    conditions, and the best round of each is the figure least disturbed by neighbours.
    """
    fn()
    baseline()
    best_fn = best_base = float("inf")
    for _ in range(repeat):
        for which in (0, 1):
            call = fn if which == 0 else baseline
            start = time.perf_counter()
            for _ in range(number):
                call()
            elapsed = (time.perf_counter() - start) / number
            if which == 0:
                best_fn = min(best_fn, elapsed)
            else:
                best_base = min(best_base, elapsed)
    return best_fn, best_base


def set_threads(description: str) -> int:
    """Parse the benchmarks' one option, ``--threads N`` (default 1), and use N threads."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--threads", type=int, default=1)
    threads = parser.parse_args().threads
    torch.set_num_threads(threads)
    return threads


def header(title: str) -> None:
    print(f"== {title}")
    print(f"   torch {torch.__version__}, {torch.get_num_threads()} intra-op thread(s), "
          f"{platform.processor() or platform.machine()}")


def report(name: str, seconds: float, *, baseline: float | None = None,
           baseline_name: str = "", target: str = "") -> None:
    line = f"   {name:<48s} {seconds * 1e3:9.3f} ms"
    if baseline is not None:
        # Near 1x, as a ratio to two decimals: "1.0x faster" hid whether 0.996 met "<= 1x".
        if seconds * 1.5 <= baseline:
            line += f"   {baseline / seconds:8.1f}x faster than {baseline_name}"
        else:
            line += f"   {seconds / baseline:8.2f}x the time of {baseline_name}"
    if target:
        line += f"   (target {target})"
    print(line)
