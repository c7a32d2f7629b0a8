"""Smoke runs of every script in train/ with a tiny budget."""

import importlib.util
import sys
from pathlib import Path

TRAIN = Path(__file__).resolve().parents[1] / "train"


def load(name):
    spec = importlib.util.spec_from_file_location(f"train_{name}", TRAIN / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_demo_writes_a_figure(tmp_path):
    out = tmp_path / "demo.png"
    summary = load("demo").main(["--out", str(out), "--samples", "3"])
    assert out.stat().st_size > 10_000
    assert max(summary["posterior"]["distance"]) < 0.05 < min(summary["prior"]["distance"][:3])
