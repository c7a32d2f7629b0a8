"""The matched-budget suite (benchmarks/policy_search.py): a smoke run, resuming, the CSV
and TensorBoard loggers, and Ray runs that equal serial ones (a real local cluster)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_suite():
    spec = importlib.util.spec_from_file_location("policy_search",
                                                  ROOT / "benchmarks" / "policy_search.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


QUICK = ["--quick", "--no-plot", "--tasks", "viapoint_1d", "contextual_sphere",
         "--methods", "reps", "cmaes", "pibb", "creps"]


def timeless(results):
    """The JSON without the measured wall times (the only fields a rerun may change)."""
    for entry in results["tasks"].values():
        for m in entry["methods"].values():
            m.pop("seconds")
    return results


def test_the_kl_variants_bound_the_m_step_and_the_threshold_counts_updates():
    """``reps_kl`` is REPS with the decoupled trust region (mean 1, covariance 0.5) and plain
    ``reps`` without; a curve first at the threshold after k updates took k × N episodes."""
    suite = load_suite()
    task = suite.make_task("viapoint_1d")
    bounded, plain = suite.make_method("reps_kl", task), suite.make_method("reps", task)
    assert (bounded.kl_bound, bounded.covariance_kl_bound) == (1.0, 0.5)
    assert (plain.kl_bound, plain.covariance_kl_bound) == (None, None)
    assert bounded.epsilon == plain.epsilon
    assert suite.episodes_to([-3.0, -2.0, -0.5, -0.1], 10, -1.0) == 20
    assert suite.episodes_to([-0.5], 10, -1.0) == 0  # the start already there
    assert suite.episodes_to([-3.0, -2.0], 10, -1.0) is None


def test_smoke_run_writes_the_schema_the_table_and_resumes(tmp_path):
    suite = load_suite()
    out = tmp_path / "ps.json"
    results = suite.main([*QUICK, "--out", str(out)])
    assert results["experiment"] == "policy_search"
    tasks = results["tasks"]
    assert set(tasks["viapoint_1d"]["methods"]) == {
        "reps", "reps+via_points", "cmaes", "cmaes+via_points", "pibb", "pibb+via_points"}
    assert set(tasks["contextual_sphere"]["methods"]) == {"reps", "cmaes", "pibb", "creps"}
    for entry in tasks.values():
        for m in entry["methods"].values():
            assert len(m["rewards"]) == 2 and len(m["rewards"][0]) == len(m["samples"]) == 6
            assert np.isfinite(m["rewards"]).all()
    # The teacher's via-point is dmpbbo's: conditioning on it already meets its threshold.
    assert all(r[0] >= -0.107 for r in tasks["viapoint_1d"]["methods"]["reps+via_points"]
               ["rewards"])
    assert "| viapoint_1d | cmaes+via_points |" in out.with_suffix(".md").read_text()
    again = suite.main([*QUICK, "--out", str(out)])  # everything done: nothing reruns
    assert again["tasks"] == results["tasks"]


def test_letters_trials_measure_legibility(tmp_path):
    out = tmp_path / "letters.json"
    results = load_suite().main(["--tasks", "letters", "--methods", "pibb", "--trials", "1",
                                 "--budget", "1", "--no-plot", "--out", str(out)])
    for m in results["tasks"]["letters"]["methods"].values():
        assert len(m["final_iou"]) == 1 and 0 < m["final_iou"][0] < 1
    assert "(IoU 0." in out.with_suffix(".md").read_text()


def test_csv_logger_logs_every_iteration(tmp_path):
    suite = load_suite()
    out = tmp_path / "ps.json"
    suite.main(["--quick", "--no-plot", "--tasks", "viapoint_1d", "--methods", "reps",
                "--out", str(out), "--logger", "csv"])
    scalars = tmp_path / "ps_logs" / "policy_search" / "scalars" / "viapoint_1d"
    for name in ("reps", "reps+via_points"):
        for field in ("reward", "eta", "kl", "policy_kl", "ess", "entropy", "corrections"):
            rows = (scalars / name / "trial0" / f"{field}.csv").read_text().split()
            assert len(rows) == 5, (name, field)  # one per update
    stored = json.loads(out.read_text())["tasks"]["viapoint_1d"]["methods"]["reps"]
    logged = [float(r.split(",")[1]) for r in
              (scalars / "reps" / "trial1" / "reward.csv").read_text().split()]
    # The search's own reward of the mean (the suite's curve re-evaluates the same policy).
    assert logged[-1] == pytest.approx(stored["rewards"][1][-1], rel=1e-12)


def test_tensorboard_logger(tmp_path):
    pytest.importorskip("tensorboard")
    suite = load_suite()
    out = tmp_path / "ps.json"
    suite.main(["--quick", "--no-plot", "--tasks", "viapoint_1d", "--methods", "reps",
                "--out", str(out), "--logger", "tensorboard"])
    assert list((tmp_path / "ps_logs").rglob("events.out.tfevents*"))


def test_ray_run_equals_the_serial_run(tmp_path, ray_cluster):
    suite = load_suite()
    args = ["--quick", "--no-plot", "--tasks", "viapoint_1d", "--methods", "reps", "cmaes"]
    serial = suite.main([*args, "--out", str(tmp_path / "serial.json")])
    on_ray = suite.main([*args, "--out", str(tmp_path / "ray.json"), "--ray"])
    assert timeless(on_ray) == timeless(serial)
    assert timeless(json.loads((tmp_path / "ray.json").read_text())) == \
        timeless(json.loads((tmp_path / "serial.json").read_text()))


def test_the_stored_tables_are_those_of_the_stored_runs():
    """``results/reference/policy_search*.md`` is the suite's table of the JSON beside it,
    and benchmarks/README.md quotes each of its rows as it is."""
    suite = load_suite()
    quoted = (ROOT / "benchmarks" / "README.md").read_text().splitlines()
    for name in ("policy_search", "policy_search_envs"):
        stored = ROOT / "results" / "reference" / name
        results = json.loads(stored.with_suffix(".json").read_text())
        table = suite.table(results)
        assert stored.with_suffix(".md").read_text().startswith(table + "\n"), name
        rows = table.splitlines()[2:]
        assert rows and all(row in quoted for row in rows), name
