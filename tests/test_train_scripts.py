"""Smoke runs of every script in train/ with a tiny budget."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from conftest import offscreen_rendering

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


TINY = ["--trials", "2", "--iterations", "2", "--samples", "30"]


def check_results(path, experiment, methods, samples=30):
    results = json.loads(path.read_text())
    assert results["experiment"] == experiment
    assert set(methods) <= set(results["methods"])
    for name in methods:
        entry = results["methods"][name]
        per_iteration = samples[name] if isinstance(samples, dict) else samples
        assert entry["samples"] == [0, per_iteration, 2 * per_iteration]
        assert len(entry["rewards"]) == 2 and all(len(r) == 3 for r in entry["rewards"])
    return results


def test_letters_script_runs_plots_and_resumes(tmp_path):
    out = tmp_path / "letters.json"
    module = load("letters")
    module.main(["--out", str(out), *TINY])
    results = check_results(out, "letters", ["via_points", "demonstration"])
    assert (tmp_path / "letters_fig3.png").exists() and (tmp_path / "letters_fig4.png").exists()
    seconds = results["seconds"]
    again = module.main(["--out", str(out), *TINY, "--no-plot"])  # nothing left to run
    assert again["methods"] == results["methods"]
    assert again["seconds"] - seconds < 1.0


def test_letters_late_script(tmp_path):
    out = tmp_path / "late.json"
    load("letters_late").main(["--out", str(out), *TINY, "--late", "1"])
    results = check_results(out, "letters_late", ["all_at_start", "half_only", "late_1"])
    assert results["methods"]["late_1"]["added_at_iteration"] == 1
    assert (tmp_path / "late_fig6.png").exists()


def test_letters_contextual_script(tmp_path):
    out = tmp_path / "ctx.json"
    load("letters_contextual").main(["--out", str(out), *TINY, "--evaluation-contexts", "4",
                                     "--contextual-samples", "60", "--kl-bound", "4",
                                     "--covariance-kl-bound", "1", "--slope-prior", "300"])
    results = check_results(out, "letters_contextual", ["contextual_reps", "single_context"],
                            samples={"contextual_reps": 60, "single_context": 30})
    assert results["goals"]["episodes"] == {"contextual_reps": 120, "single_context": 60}
    assert (tmp_path / "ctx_fig8.png").exists()


def test_plot_rejects_unknown_experiments(tmp_path):
    path = tmp_path / "x.json"
    path.write_text(json.dumps({"experiment": "nope", "methods": {}}))
    with pytest.raises(ValueError, match="nope"):
        load("plot").plot_results(path)


def test_insertion_script_runs_a_method_subset_then_the_rest(tmp_path):
    out = tmp_path / "ins.json"
    module = load("insertion")
    module.main(["--out", str(out), *TINY, "--methods", "via_points"])
    results = check_results(out, "insertion", ["via_points"])
    assert set(results["methods"]) == {"via_points"}
    first = results["methods"]["via_points"]
    assert len(first["final_distance"]) == 2 and all(d > 0 for d in first["final_distance"])
    both = module.main(["--out", str(out), *TINY])  # resumes: only no_via_points runs
    assert both["methods"]["via_points"]["rewards"] == first["rewards"]
    check_results(out, "insertion", ["via_points", "no_via_points"])
    assert (tmp_path / "ins_fig2.png").exists()
    assert (tmp_path / "ins_render.png").exists() == offscreen_rendering()
