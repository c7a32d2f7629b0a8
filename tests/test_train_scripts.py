"""Smoke runs of every script in train/ with a tiny budget."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import (
    arm_mujoco,
    assert_json_close,
    departures,
    mujoco_tip,
    offscreen_rendering,
)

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
    # What it prints, recomputed: the Euclidean distance of the posterior's mean to each
    # keyframe, and the larger DoF's standard deviation there, from 40,000 sampled paths.
    from vptorch import DMP, DMPPolicy, ViaPoint

    keyframes = np.array([(0.2, 0.5, 0.6), (0.45, 1.2, 0.2), (0.7, 0.6, -0.5), (1.0, 0.0, 0.0)])
    prior = DMPPolicy.from_prior(DMP(num_dofs=2, num_basis=20), goal_variance=500.0,
                                 weight_variance=1e5, y0=torch.zeros(2, dtype=torch.float64))
    posterior = prior.condition([ViaPoint(t, [x, y], 1e-4) for t, x, y in keyframes])
    times = torch.tensor(keyframes[:, 0])
    mean = posterior.mean_trajectory(times).numpy()
    np.testing.assert_allclose(summary["posterior"]["distance"],
                               np.sqrt(((mean - keyframes[:, 1:]) ** 2).sum(-1)), rtol=1e-9)
    paths = posterior.sample_trajectories(times, (40_000,),
                                          generator=torch.Generator().manual_seed(0)).numpy()
    np.testing.assert_allclose(summary["posterior"]["std"], paths.std(0).max(-1), rtol=0.02)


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


def test_letters_script_runs_plots_and_resumes(tmp_path, capsys):
    out = tmp_path / "letters.json"
    module = load("letters")
    module.main(["--out", str(out), *TINY])
    results = check_results(out, "letters", ["via_points", "demonstration"])
    # When the via-points' mean curve first reaches the demonstration's final mean reward,
    # said in words ("after 0 samples" where it starts above it).
    via = np.mean(results["methods"]["via_points"]["rewards"], 0)
    goal = np.mean([c[-1] for c in results["methods"]["demonstration"]["rewards"]])
    first = next((i for i, r in enumerate(via) if r >= goal), None)
    when = ("never" if first is None else "from the start (0 samples)" if first == 0 else
            f"after {results['methods']['via_points']['samples'][first]} samples")
    assert f"reach the demonstration's final mean reward {when}\n" in capsys.readouterr().out
    assert (tmp_path / "letters_fig3.png").exists() and (tmp_path / "letters_fig4.png").exists()
    seconds = results["seconds"]
    again = module.main(["--out", str(out), *TINY, "--no-plot"])  # nothing left to run
    assert again["methods"] == results["methods"]
    assert again["seconds"] - seconds < 1.0
    # Each trial's final IoU is of its final mean: trial 0's, from its stored path.
    from vptorch.envs import LetterTask

    task = LetterTask("robot")
    for entry in results["methods"].values():
        ink = task.rasterizer(torch.tensor(entry["final_path"], dtype=torch.float64))
        on = int((ink & task.target).sum())
        union = int(task.target.sum()) + int(ink.sum()) - on
        assert entry["final_iou"][0] == pytest.approx(on / union, rel=1e-12)


def test_letters_via_points_at_uncertain_times_are_the_words_points_at_jittered_times():
    """With --via-time-std S, each trial's teacher gives the word's points at its own
    jittered times (seeded per trial), stated at the nominal times with time_std = S."""
    from argparse import Namespace

    from vptorch.envs import LetterTask

    module = load("letters")
    task = LetterTask("robot")
    args = Namespace(via_points=8, via_variance=1.0, via_time_std=0.05)
    nominal = task.via_points(8, 1.0)
    trials = [module.teacher_via_points(task, args, seed) for seed in (0, 1)]
    fine = torch.linspace(0, task.dmp.duration, 20_001, dtype=torch.float64)
    word = task.clean_path(fine)
    for given in trials:
        assert [v.time for v in given["via_points"]] == [v.time for v in nominal]
        assert all(v.time_std == pytest.approx(0.05 * task.dmp.duration)
                   for v in given["via_points"])
        for v, fixed in zip(given["via_points"], given["via_points_fixed_time"], strict=True):
            assert torch.equal(v.position, fixed.position) and fixed.time_std is None
            on_the_word = (word - v.position).norm(dim=-1)
            assert float(on_the_word.min()) < 0.05  # a point of the word (pixels) ...
        moved = torch.stack([(v.position - e.position).norm()
                             for v, e in zip(given["via_points"], nominal, strict=True)])
        assert float(moved.max()) > 1.0  # ... but not at the stated times
    other = torch.stack([(a.position - b.position).norm() for a, b in zip(
        trials[0]["via_points"], trials[1]["via_points"], strict=True)])
    assert float(other.max()) > 1.0  # another trial, other jitter


def test_letters_script_takes_another_method(tmp_path):
    out = tmp_path / "pibb.json"
    results = load("letters").main(["--out", str(out), *TINY, "--method", "pibb", "--no-plot"])
    assert results["config"]["method"] == "pibb"
    check_results(out, "letters", ["via_points", "demonstration"])
    # REPS, the default, keeps the config the runs before --method wrote.
    assert "method" not in load("letters").main(["--out", str(tmp_path / "reps.json"), *TINY,
                                                 "--no-plot"])["config"]


def test_letters_late_script(tmp_path):
    out = tmp_path / "late.json"
    load("letters_late").main(["--out", str(out), *TINY, "--late", "1",
                               "--late-prior", "deformed-posterior"])
    results = check_results(out, "letters_late", ["all_at_start", "half_only", "late_1"])
    assert results["methods"]["late_1"]["added_at_iteration"] == 1
    for entry in results["methods"].values():  # legibility, measured per trial
        assert len(entry["final_iou"]) == 2 and all(0 < x < 1 for x in entry["final_iou"])
    assert (tmp_path / "late_fig6.png").exists() and (tmp_path / "late_words.png").exists()
    # Until the late via-points arrive, late_1 is half_only's search (same seed, same
    # episodes): the reward of iteration 1's update alone is half_only's reward there.
    methods = results["methods"]
    half = np.asarray(methods["half_only"]["rewards"])
    assert methods["late_1"]["reward_before"] == pytest.approx(half[:, 1], rel=1e-12)
    R = np.mean(methods["late_1"]["rewards"], 0)
    gain = results["gains"]["late_1"]
    assert gain["jump"] == pytest.approx(R[1] - R[0], rel=1e-12)
    assert gain["over_half_only"] == pytest.approx(R[1] - half.mean(0)[1], rel=1e-12)
    assert gain["final_gain"] == pytest.approx(R[-1] - half[:, 1].mean(), rel=1e-12)


def test_insertion_late_script(tmp_path):
    """The correction measured again (deterministic) is the one the search made."""
    out = tmp_path / "late.json"
    load("insertion_late").main(["--out", str(out), *TINY, "--late", "1", "--threads", "1",
                                 "--priors", "policy", "deformed-posterior"])
    results = check_results(out, "insertion_late",
                            ["hole_only", "late_policy", "late_deformed-posterior"])
    for name in ("late_policy", "late_deformed-posterior"):
        entry = results["methods"][name]
        assert entry["added_at_iteration"] == 1
        assert [r[1] for r in entry["rewards"]] == entry["corrected_reward"]
        assert all(0 < m < 1 for m in entry["corrected_miss"] + entry["final_miss"])
    assert "corrected_miss_cm" in results["summary"]["late_policy"]
    for name, row in results["summary"].items():  # medians over the trials, as defined
        entry = results["methods"][name]
        R = np.asarray(entry["rewards"])
        assert row["final_reward"] == pytest.approx(np.median(R[:, -1]), rel=1e-12)
        assert row["final_miss_cm"] == pytest.approx(100 * np.median(entry["final_miss"]))
        if name != "hole_only":
            gain = np.median(R[:, -1] - np.asarray(entry["reward_before"]))
            assert row["gain"] == pytest.approx(gain, rel=1e-12)
    assert (tmp_path / "late_rewards.png").exists() and (tmp_path / "late_paths.png").exists()


def test_the_insertion_corrections_miss_is_measured_at_its_time_by_mujoco():
    """shaft_miss: the mean's tip at t = 0.8 s (MuJoCo's kinematics of its joints there)
    from the point 3 cm below the goal."""

    from vptorch import DMPPolicy, ViaPoint
    from vptorch.envs.insertion import InsertionTask

    module = load("insertion_late")
    task = InsertionTask(threads=1)
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=module.GOAL_VARIANCE,
                                 weight_variance=module.WEIGHT_VARIANCE, y0=task.y0)
    hole = task.hole_via_point_configuration(0.03)
    policy = prior.condition([ViaPoint(0.8, hole, 1e-6)])
    tip, _ = mujoco_tip(arm_mujoco(), policy.mean_trajectory(torch.tensor([0.8]))[0].numpy())
    point = task.goal.numpy() + [0.0, 0.0, 0.03]
    expected = np.linalg.norm(tip - point)
    assert module.shaft_miss(task, policy) == pytest.approx(expected, abs=1e-6)
    assert 0.05 < expected < 0.07  # at the via-point 3 cm over the lid: 6 cm above it


def test_letters_contextual_script(tmp_path, capsys):
    out = tmp_path / "ctx.json"
    load("letters_contextual").main(["--out", str(out), *TINY, "--evaluation-contexts", "4",
                                     "--contextual-samples", "60", "--kl-bound", "4",
                                     "--covariance-kl-bound", "1", "--slope-prior", "300"])
    results = check_results(out, "letters_contextual", ["contextual_reps", "single_context"],
                            samples={"contextual_reps": 60, "single_context": 30})
    assert results["goals"]["episodes"] == {"contextual_reps": 120, "single_context": 60}
    assert (tmp_path / "ctx_fig8.png").exists()
    # The goals, recomputed from the stored curves and IoUs by their definitions.
    methods, goals = results["methods"], results["goals"]
    ctx = np.mean(methods["contextual_reps"]["rewards"], 0)
    single = np.mean(methods["single_context"]["rewards"], 0)
    iou = np.asarray(methods["contextual_reps"]["final_iou_contexts"])  # (trials, contexts)
    assert iou.shape == (2, 4)
    assert goals["improvement"] == pytest.approx(1 - ctx[-1] / ctx[0], rel=1e-12)
    assert goals["gap_to_single_context"] == pytest.approx(ctx[-1] / single[-1] - 1, rel=1e-12)
    assert methods["contextual_reps"]["final_iou"] == pytest.approx(iou.mean(1), rel=1e-12)
    assert goals["final_iou"] == pytest.approx(iou.mean(), rel=1e-12)
    assert goals["share_of_contexts_iou_0.6"] == np.mean(iou >= 0.6)
    # What it prints says which way each figure goes (it said "+30% of the single-context
    # curve's" for a final reward 30 % below it).
    gap, change = ctx[-1] / single[-1] - 1, ctx[-1] / ctx[0] - 1
    printed = capsys.readouterr().out
    assert (f"{abs(change):.0%} {'worse' if change > 0 else 'better'} than its initial mean; "
            f"{abs(gap):.0%} {'below' if gap > 0 else 'above'} the single-context curve's "
            f"{single[-1]:.4g}") in printed


def test_a_results_images_rows_read_back_as_the_image():
    """common.image_rows writes a boolean image as 0/1 strings; the plots read "1" as ink."""
    image = torch.rand(5, 7, generator=torch.Generator().manual_seed(0)) > 0.5
    rows = load("common").image_rows(image)
    assert rows[0] == "".join("1" if v else "0" for v in image[0].tolist())
    assert np.array_equal(load("plot")._target({"target": rows}), image.numpy())


def test_the_contextual_legibility_is_each_contexts_own_iou():
    """iou_at_contexts: the mean at each context against the word that context transforms,
    one context at a time, the union counted here."""
    from vptorch import DMPPolicy
    from vptorch.envs import LetterTask
    from vptorch.envs.letters import context_features

    task = LetterTask("robot", contextual=True)
    models = task.fit_via_point_models(8, 1.0, generator=torch.Generator().manual_seed(0))
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=500.0, weight_variance=1e5,
                                 y0=task.y0, num_features=5,
                                 context=context_features(0.0, 1.0, 1.0))
    policy = prior.condition(models)
    contexts = task.sample_contexts(3, torch.Generator().manual_seed(1))
    ours = load("letters_contextual").iou_at_contexts(task, policy, contexts)
    for phi, value in zip(contexts, ours, strict=True):
        ink = task.ink(policy.with_context(phi).mean)
        target = task.render_target(phi[None])[0]
        on = int((ink & target).sum())
        assert value == pytest.approx(on / (int(ink.sum()) + int(target.sum()) - on),
                                      rel=1e-12)
    assert max(ours) - min(ours) > 0.01  # the contexts differ, and so do their words


def test_the_contextual_baselines_features_are_every_monomial_up_to_degree_two():
    """(Φ₁…Φ₄, Φ_i Φ_j for i ≤ j, 1): 15 columns, listed here with itertools."""
    from itertools import combinations_with_replacement

    phi = torch.cat([torch.rand(6, 4, dtype=torch.float64), torch.ones(6, 1,
                                                                   dtype=torch.float64)], 1)
    by_hand = [phi[:, i] for i in range(4)]
    by_hand += [phi[:, i] * phi[:, j] for i, j in combinations_with_replacement(range(4), 2)]
    by_hand.append(phi[:, 4])
    features = load("letters_contextual").quadratic_features(phi)
    torch.testing.assert_close(features, torch.stack(by_hand, 1), rtol=0, atol=0)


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
    # The picture's arm pose is trial 0's closest approach: MuJoCo's tip there is at the
    # final distance; the tip path is every fifth step of the roll-out, from its start.
    mj = arm_mujoco()
    goal = np.asarray(results["scene"]["goal"])
    assert np.linalg.norm(mujoco_tip(mj, first["arm_pose"])[0] - goal) == pytest.approx(
        first["final_distance"][0], abs=1e-4)  # the arm's pose vs the simulated tip
    np.testing.assert_allclose(first["tip_path"][0],
                               mujoco_tip(mj, module.InsertionTask().y0.numpy())[0], atol=1e-4)
    assert len(first["tip_path"]) == -(-module.InsertionTask().num_steps // 5)
    both = module.main(["--out", str(out), *TINY])  # resumes: only no_via_points runs
    assert both["methods"]["via_points"]["rewards"] == first["rewards"]
    check_results(out, "insertion", ["via_points", "no_via_points"])
    assert (tmp_path / "ins_fig2.png").exists()
    assert (tmp_path / "ins_render.png").exists() == offscreen_rendering()


INTERRUPTIBLE = ["--trials", "1", "--iterations", "25", "--samples", "30", "--methods",
                 "via_points", "--no-plot"]


def interruptible(args, **kwargs):
    """``subprocess.Popen(args)`` of a script that SIGINT stops as Ctrl-C does, even where
    these tests run in a shell's background job: it starts its commands with SIGINT
    ignored, and Python then installs no KeyboardInterrupt (both tests below failed so)."""
    import signal
    import subprocess

    return subprocess.Popen(args, **kwargs, preexec_fn=lambda: signal.signal(
        signal.SIGINT, signal.SIG_DFL))


def test_an_interrupted_run_resumes_to_the_uninterrupted_numbers(tmp_path):
    """A real interruption: SIGINT to the script mid-trial, rerun, compare the final JSON
    with an uninterrupted run of the same seed (to the last digit)."""
    import signal
    import subprocess
    import time

    import torch

    script = str(TRAIN / "insertion.py")
    reference = tmp_path / "reference.json"
    subprocess.run([sys.executable, script, "--out", str(reference), *INTERRUPTIBLE],
                   check=True, capture_output=True)

    out = tmp_path / "interrupted.json"
    checkpoint = tmp_path / "interrupted.via_points.0.ckpt.pt"
    proc = interruptible([sys.executable, script, "--out", str(out), *INTERRUPTIBLE],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not checkpoint.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.01)
    time.sleep(0.3)  # a few iterations in
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted; rerun the same command to resume" in stderr
    assert "Traceback" not in stderr
    done = torch.load(checkpoint, weights_only=True)["iteration"]
    assert 1 <= done < 25  # interrupted mid-trial, with a checkpoint to resume from
    assert not out.exists() or not json.loads(out.read_text())["methods"]

    subprocess.run([sys.executable, script, "--out", str(out), *INTERRUPTIBLE], check=True,
                   capture_output=True)
    assert json.loads(out.read_text())["methods"] == json.loads(reference.read_text())["methods"]
    assert not checkpoint.exists()  # removed once the trial is in the JSON


def test_checkpoints_of_other_settings_are_refused_and_fresh_removes_them(tmp_path):
    """A trial checkpoint that another run left behind is refused, not resumed silently;
    ``--fresh`` removes it (it used to survive --fresh and be picked up)."""
    import subprocess

    import torch

    from vptorch import DMP, DMPPolicy, PolicySearch

    script = str(TRAIN / "insertion.py")
    out = tmp_path / "ins.json"
    stale = tmp_path / "ins.via_points.0.ckpt.pt"
    prior = DMPPolicy.from_prior(DMP(7, 6), goal_variance=0.5, weight_variance=100.0,
                                 y0=torch.zeros(7))
    other = PolicySearch(prior, lambda th: -th.pow(2).sum(-1), samples=30, epsilon=0.7,
                         fit_options={"min_variance": 1e-8})
    other.run(1, checkpoint=stale, progress=False)
    tiny = ["--out", str(out), "--trials", "1", "--iterations", "1", "--samples", "30",
            "--methods", "via_points", "--no-plot"]
    refused = subprocess.run([sys.executable, script, *tiny], capture_output=True, text=True)
    assert refused.returncode != 0
    assert f"checkpoint {stale} does not fit this run" in refused.stderr
    assert "epsilon: checkpoint 0.7, this run 0.5" in refused.stderr
    fresh = subprocess.run([sys.executable, script, *tiny, "--fresh"], capture_output=True,
                           text=True)
    assert fresh.returncode == 0, fresh.stderr
    assert not stale.exists() and len(json.loads(out.read_text())["methods"]["via_points"]
                                       ["rewards"]) == 1


def test_only_the_trial_count_extends_a_results_file(tmp_path):
    """Another trial count (or --quick) keeps the trials done. Any other option, such as
    the iterations, or another experiment, is refused naming what differs: it started over
    and replaced the file, so a rerun with one option changed lost the results. --fresh
    starts over."""
    common = load("common")
    path = tmp_path / "run.json"
    done = {"m": {"samples": [0, 10], "rewards": [[-2.0, -1.0]]}}
    common.save(path, {"experiment": "x", "config": {"iterations": 1, "trials": 1},
                       "methods": done})
    kept = common.load_or_start(path, "x", {"iterations": 1, "trials": 4}, fresh=False)
    assert kept["methods"] == done and kept["config"]["trials"] == 4
    before = path.read_text()
    for experiment, config, differing in [
            ("x", {"iterations": 2, "trials": 1}, "iterations: 1 there, 2 here"),
            ("x", {"iterations": 1, "epsilon": 2.0}, "epsilon: None there, 2.0 here"),
            ("y", {"iterations": 1, "trials": 1}, "experiment 'x', not 'y'")]:
        with pytest.raises(SystemExit) as exit_:
            common.load_or_start(path, experiment, config, fresh=False)
        assert str(exit_.value.code) == (f"{path} holds another run ({differing}): pass --out "
                                         "for a new file, or --fresh to replace it")
        assert path.read_text() == before
    assert common.load_or_start(path, "x", {"iterations": 2, "trials": 1},
                                fresh=True)["methods"] == {}


def test_a_trial_checkpoint_belongs_to_its_scripts_settings(tmp_path):
    """A trial interrupted under one script config (here a reward only the script knows of)
    is not resumed under another, even with the results file gone; the same one resumes."""
    from vptorch import DMP, DMPPolicy, PolicySearch
    from vptorch.checkpoint import CheckpointMismatchError

    common = load("common")
    prior = DMPPolicy.from_prior(DMP(1, 3), goal_variance=1.0, weight_variance=1.0,
                                 y0=torch.zeros(1))
    calls = {"n": 0, "stop_at": 4}

    def task(theta):
        calls["n"] += 1
        if calls["n"] == calls["stop_at"]:
            raise KeyboardInterrupt  # Ctrl-C in the second iteration
        return -theta.pow(2).sum(-1)

    methods = {"m": lambda seed: PolicySearch(prior, task, samples=10, epsilon=0.5,
                                              seed=seed, fit_options={"min_variance": 1e-8})}
    path = tmp_path / "run.json"

    def results(reward):
        return {"experiment": "x", "config": {"reward": reward, "trials": 1}, "methods": {}}

    with pytest.raises(KeyboardInterrupt):
        common.run_trials(results("paper"), path, methods, trials=1, iterations=5, seed=0,
                          checkpoints=True)
    assert len(common.checkpoint_paths(path)) == 1
    path.unlink(missing_ok=True)
    with pytest.raises(CheckpointMismatchError, match="run_config"):
        common.run_trials(results("distance"), path, methods, trials=1, iterations=5,
                          seed=0, checkpoints=True)
    resumed = common.run_trials(results("paper"), path, methods, trials=1, iterations=5,
                                seed=0, checkpoints=True)
    assert len(resumed["methods"]["m"]["rewards"][0]) == 6 and not common.checkpoint_paths(
        path)


def test_more_trials_extend_a_finished_run_and_a_finished_run_says_so(tmp_path, capsys):
    out = tmp_path / "letters.json"
    module = load("letters")
    tiny = ["--out", str(out), "--iterations", "1", "--samples", "30", "--no-plot"]
    one = module.main([*tiny, "--trials", "1"])["methods"]["via_points"]["rewards"]
    two = module.main([*tiny, "--trials", "2"])["methods"]["via_points"]["rewards"]
    assert len(two) == 2 and two[0] == one[0]  # extended, not replaced
    capsys.readouterr()
    module.main([*tiny, "--trials", "2"])
    assert "all 2 trials of via_points, demonstration already done" in capsys.readouterr().out


def test_the_command_lines_give_usage_errors_not_tracebacks():
    import subprocess

    for script, args, message in [
        ("plot.py", ["--help"], "usage: plot.py"),
        ("letters.py", ["--help"], "(default: 30)"),
        ("letters.py", ["--trials", "0"], "argument --trials: must be >= 1, got 0"),
        ("letters.py", ["--epsilon", "-1"], "argument --epsilon: must be finite and > 0"),
        ("plot.py", ["missing.json"], "missing.json is not a file"),
    ]:
        done = subprocess.run([sys.executable, str(TRAIN / script), *args], capture_output=True,
                              text=True, timeout=60)
        assert message in done.stdout + done.stderr, (script, args, done.stderr)
        assert "Traceback" not in done.stderr


HELP_PROBE = """
import runpy, sys
sys.argv = [{script!r}, "--help"]
try:
    runpy.run_path({script!r}, run_name="__main__")
except SystemExit:
    pass
print("LOADED", *[m for m in ("torchrl", "tensordict", "pytorch_kinematics") if m in sys.modules])
"""


def test_every_script_answers_help_without_loading_torchrl_or_pytorch_kinematics():
    """--help took 7.2 s for torchrl_loop.py (torchrl, 4 s) and 4.6 s for insertion.py
    (pytorch_kinematics and the matplotlib it loads, 1 s), against ~3 s for the others: they
    load on first use now."""
    import subprocess

    scripts = sorted(p for p in TRAIN.glob("*.py") if p.name != "common.py")
    # One fresh interpreter per script (its own sys.modules), all started at once.
    procs = [subprocess.Popen([sys.executable, "-c", HELP_PROBE.format(script=str(path))],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=TRAIN.parent) for path in scripts]
    for path, proc in zip(scripts, procs, strict=True):
        out, err = proc.communicate(timeout=120)
        assert "usage:" in out, (path.name, err)
        assert out.strip().splitlines()[-1] == "LOADED", (path.name, out.splitlines()[-1])


@pytest.mark.parametrize("script, args, message", [
    ("letters", ["--seed", "-3"], "argument --seed: must be >= 0, got -3"),
    ("letters", ["--demo-noise", "nan"], "argument --demo-noise: must be finite, got nan"),
    ("letters", ["--via-time-std", "-1"], "argument --via-time-std: must be >= 0, got -1"),
    ("letters", ["--min-variance", "inf"], "argument --min-variance: must be finite"),
    ("letters", ["--font", "nofont"], "unknown font 'nofont'"),
    ("letters", ["--word", ""], "word must be a non-empty string"),
    ("letters", ["--word", "é"], "font 'cursive' has no glyph for 'é'"),
    ("letters_late", ["--late", "0"], "argument --late: must be >= 1, got 0"),
    ("letters_contextual", ["--evaluation-contexts", "0"], "--evaluation-contexts: must be >= 1"),
    ("insertion", ["--via-height", "nan"], "argument --via-height: must be finite, got nan"),
    ("insertion", ["--goal-variance", "0"], "argument --goal-variance: must be finite and > 0"),
    ("teach", ["letters", "--word", "é"], "font 'cursive' has no glyph for 'é'"),
    ("teach", ["letters", "--seed", "-1"], "argument --seed: must be >= 0, got -1"),
    ("teach", ["obstacle", "--fallback-weight", "1.5"],
     "argument --fallback-weight: must be in (0, 1), got 1.5"),
    ("teach", ["obstacle", "--components", "0"], "argument --components: must be >= 1, got 0"),
    # Named before anything runs (they gave tracebacks after the first trial, or none at all).
    ("letters", ["--out", "."], "argument --out: . is a directory; give a file's path"),
    ("multimodal", ["--out", "/proc/vptorch/x.json"],
     "argument --out: cannot write /proc/vptorch/x.json"),
    ("insertion", ["--seed", str(2**63)], f"argument --seed: must be < 2**63, got {2**63}"),
    ("teach", ["letters", "--log", "."], "argument --log: . is a directory"),
    ("demo", ["--out", "."], "argument --out: . is a directory; give a file's path, e.g. "
                             "demo.png"),
    ("demo", ["--variance", "0"], "argument --variance: must be finite and > 0, got 0"),
    # A correction after the last iteration never arrived (left out, or moved, silently);
    # a via-point time beyond the movement was a traceback after the first trial.
    ("letters_late", ["--late", "5", "--iterations", "2"],
     "argument --late: 5 is beyond --iterations 2: nothing would arrive"),
    ("insertion_late", ["--late", "40"], "argument --late: 40 is beyond --iterations 30"),
    ("multimodal", ["--via-after", "5", "--iterations", "2"],
     "argument --via-after: 5 is beyond --iterations 2"),
    ("insertion", ["--via-time", "2.0"], "argument --via-time: must be in (0, 1.0] s"),
    ("insertion", ["--via-time", "0"], "argument --via-time: must be in (0, 1.0] s"),
    # torchrl's Collector reads a negative total_frames as "forever": it ran without end.
    ("torchrl_loop", ["--iterations", "-1"], "argument --iterations: must be >= 1, got -1"),
    ("torchrl_loop", ["--samples", "1"], "argument --samples: must be >= 2, got 1"),
])
def test_options_out_of_range_are_usage_errors(script, args, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        load(script).main(args)
    assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_plotting_a_damaged_results_file_is_an_error_message_not_a_traceback(tmp_path):
    reference = json.loads((REFERENCE / "letters.json").read_text())
    del reference["methods"]["demonstration"]
    cases = {"not JSON": ("{oops", "is not JSON"),
             "no experiment": (json.dumps({"a": 1}), "no figures for experiment None"),
             "a list": ("[1, 2]", "no figures for experiment None"),
             "a method short": (json.dumps(reference),
                                "lacks 'demonstration', which the figures of experiment "
                                "'letters' draw")}
    for name, (text, message) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.json"
        path.write_text(text)
        with pytest.raises(SystemExit) as exit_:
            load("plot").main([str(path)])
        assert f"plot.py: error: {path}" in str(exit_.value.code), name
        assert message in str(exit_.value.code), name


def test_replaying_a_damaged_log_is_an_error_message_not_a_traceback(tmp_path, capsys):
    log = tmp_path / "session.jsonl"
    log.write_text("{not a log\n")
    with pytest.raises(SystemExit) as exit_:
        load("teach").main(["letters", "--replay", str(log), "--no-plot"])
    assert f"teach.py: error: --replay {log}: log {log} line 1 is not JSON" in str(
        exit_.value.code)
    with pytest.raises(SystemExit, match="No such file"):
        load("teach").main(["letters", "--replay", str(tmp_path / "missing.jsonl")])


def test_a_replay_refuses_settings_that_its_log_decides(tmp_path, capsys):
    """``--replay LOG --word hello`` replayed the log's "robot" without a word; every setting
    of the session is the log's. What a replay may choose (its output, figures, threads)
    is still taken."""
    log = tmp_path / "session.jsonl"
    log.write_text("{not a log\n")  # never read: the options are refused first
    for options, named in [(["--word", "hello"], "--word"),
                           (["--seed", "3", "--samples", "20"], "--seed, --samples"),
                           (["--contextual"], "--contextual"),
                           (["--log", str(tmp_path / "other.jsonl")], "--log")]:
        with pytest.raises(SystemExit) as exit_:
            load("teach").main(["letters", "--replay", str(log), *options])
        assert exit_.value.code == 2
        assert f"error: {named}: a replay takes the session's settings from its " \
               "log" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # these reach the log, which is damaged here
        load("teach").main(["letters", "--replay", str(log), "--no-plot", "--no-browser",
                            "--threads", "1", "--out", str(tmp_path / "out.json")])
    assert "line 1 is not JSON" in str(exit_.value.code)


REFERENCE = Path(__file__).resolve().parents[1] / "results" / "reference"


def test_teach_serves_and_prints_its_address(tmp_path):
    import signal
    import subprocess
    import urllib.request

    log = tmp_path / "session.jsonl"
    proc = interruptible([sys.executable, str(TRAIN / "teach.py"), "letters", "--port", "0",
                          "--no-browser", "--log", str(log)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("serving on http://127.0.0.1:"), line
        url = line.split()[-1]
        with urllib.request.urlopen(url + "/api/state", timeout=30) as response:
            assert json.loads(response.read())["task"] == "letters"
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=30)
    assert json.loads(log.read_text().splitlines()[0])["action"] == "start"


def test_teach_on_a_busy_port_says_so_and_leaves_no_log(tmp_path):
    """It said so, but left a log of a session that never served (its start entry only)."""
    import socket
    import subprocess

    log = tmp_path / "session.jsonl"
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        result = subprocess.run([sys.executable, str(TRAIN / "teach.py"), "letters", "--port",
                                 str(port), "--no-browser", "--log", str(log)],
                                capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert f"cannot serve on 127.0.0.1:{port}" in result.stderr
    assert "(try --port 0)" in result.stderr and "Traceback" not in result.stderr
    assert not log.exists()


def test_teach_never_overwrites_a_log(tmp_path, capsys):
    """``--log`` of an existing file truncated it at the start: a second session on the same
    path lost the first session's teaching. It is a usage error, before any task is built."""
    log = tmp_path / "session.jsonl"
    log.write_text('{"action": "start"}\n')
    with pytest.raises(SystemExit) as exit_:
        load("teach").main(["letters", "--no-browser", "--log", str(log)])
    assert exit_.value.code == 2
    assert f"error: --log {log} already exists (another session's log is never overwritten)" \
        in capsys.readouterr().err
    assert log.read_text() == '{"action": "start"}\n'


def replay_reference(tmp_path, task, *extra):
    """Replay ``results/reference/teach_TASK.jsonl`` (in ``tmp_path``): the results, the
    stored ones, and whether the replay departed from the log (another machine's arithmetic:
    the log's rewards are compared with the replay's at every iteration)."""
    import shutil
    import warnings

    log = tmp_path / f"teach_{task}.jsonl"
    shutil.copy(REFERENCE / f"teach_{task}.jsonl", log)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results = load("teach").main([task, "--replay", str(log), "--no-browser", "--no-plot",
                                      *extra])
    stored = json.loads((REFERENCE / f"teach_{task}.json").read_text())
    results = json.loads(json.dumps(results))  # tuples as lists, as in the stored file
    return log, results, stored, bool(departures(caught))


def test_replaying_the_reference_log_reproduces_its_results_and_draws_fig7(tmp_path):
    log, results, stored, departed = replay_reference(tmp_path, "letters")
    if departed:
        assert_json_close(results["methods"], stored["methods"], 1e-6)
    else:
        assert results["methods"] == stored["methods"]  # the same rewards, to the last digit
    # The mean after 32 near-exact via-points amplifies the BLAS's last digits: 2e-8 relative
    # where MKL took other kernels (an AMD EPYC's AVX2 path); its rewards stayed equal.
    assert_json_close(results["digest"], stored["digest"], 1e-6)
    assert_json_close(results["figure"], stored["figure"], 1e-6)
    assert len([c for c in results["figure"]["corrections"] if c["iteration"] >= 1]) == 2
    pngs = load("plot").plot_results(log)  # a log goes straight to its figures
    assert {p.name for p in pngs} == {"teach_letters_fig7.png", "teach_letters_session.png"}


def test_replaying_the_arm_reference_log_reproduces_it_and_draws_it(tmp_path):
    log, results, stored, departed = replay_reference(tmp_path, "insertion", "--threads", "1")
    if not departed:  # the arithmetic of the machine that wrote it: every digit
        assert results["methods"] == stored["methods"]  # rewards and tip paths
        assert results["digest"] == stored["digest"]
    # The arm is drawn where its tip comes nearest the goal: its commanded pose puts the tip
    # (MuJoCo's kinematics) beside the drawn path's point nearest the goal, up to the
    # controller's tracking and the path's subsampling (the path spans 1.2 m).
    tip, _ = mujoco_tip(arm_mujoco(), results["methods"]["teacher"]["arm_pose"])
    goal = np.asarray(results["scene"]["goal"])
    path = np.asarray(results["methods"]["teacher"]["tip_path"])
    nearest = path[np.linalg.norm(path - goal, axis=-1).argmin()]
    assert np.linalg.norm(tip - nearest) < 5e-3
    if departed:
        # Elsewhere the contacts amplify the last digits (1e-14 at the second iteration,
        # 1e-6 at the third, a few % by the end): the same session, the same outcome.
        ours, theirs = results["methods"]["teacher"], stored["methods"]["teacher"]
        assert_json_close(results["methods"]["prior"], stored["methods"]["prior"], 1e-9)
        assert ours["samples"] == theirs["samples"]
        assert_json_close(ours["rewards"][0][:2], theirs["rewards"][0][:2], 1e-9)
        assert ours["rewards"][0][-1] > -4.0  # within 2 cm of the goal (reward in cm^2) ...
        assert ours["final_distance"][0] < 0.02  # ... as the stored session ends
        assert len(ours["tip_path"]) == len(theirs["tip_path"])
    pngs = load("plot").plot_results(log.with_suffix(".json"))
    assert {p.name for p in pngs} == {"teach_insertion_scene.png",
                                      "teach_insertion_render.png"}


def test_replaying_the_obstacle_reference_log_reproduces_it_and_draws_it(tmp_path):
    log, results, stored, departed = replay_reference(tmp_path, "obstacle")
    for key in ("methods", "digest", "figure"):
        if departed:  # another machine's arithmetic: 1e-12 in the rewards, 3e-11 in a path
            assert_json_close(results[key], stored[key], 1e-8)
        else:
            assert results[key] == stored[key]  # rewards and weights, to the last digit
    (correction,) = results["figure"]["corrections"]
    assert max(correction["after"]["weights"]) > 0.99  # one via-point picked one solution
    pngs = load("plot").plot_results(log.with_suffix(".json"))
    assert [p.name for p in pngs] == ["teach_obstacle_session.png"]


def test_a_ray_address_where_nothing_listens_is_named_at_once(tmp_path):
    """Ray retried a closed HOST:PORT for minutes (over 200 s here) without a word of
    progress; the script now says so within seconds, without a traceback."""
    import socket
    import subprocess

    pytest.importorskip("ray")
    with socket.socket() as s:  # a port that was free a moment ago: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"127.0.0.1:{port}"
    result = subprocess.run([sys.executable, str(TRAIN / "letters.py"), "--quick", "--ray",
                             address, "--out", str(tmp_path / "run.json")],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1
    assert f"--ray {address}: nothing answers there (Connection refused); start one with " \
           "`ray start --head`" in result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "run.json").exists()


def test_a_script_on_ray_writes_the_serial_json(tmp_path, ray_cluster):
    """Two trials of two methods of a short insertion run as Ray tasks, against in-process."""
    import torch

    args = ["--trials", "2", "--iterations", "2", "--samples", "20", "--no-plot", "--threads",
            "1", "--methods", "via_points", "no_via_points"]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # both runs start alike (run_trials leaves one thread behind)
    try:
        serial = load("insertion").main([*args, "--out", str(tmp_path / "serial.json")])
        on_ray = load("insertion").main([*args, "--out", str(tmp_path / "ray.json"), "--ray"])
    finally:
        torch.set_num_threads(threads)
    serial, on_ray = (json.loads(json.dumps(r)) for r in (serial, on_ray))
    for results in (serial, on_ray):
        results.pop("seconds")
    assert on_ray == serial  # rewards, distances and figure data, to the last digit
    stored = json.loads((tmp_path / "ray.json").read_text())
    stored.pop("seconds")
    assert stored == serial


def test_csv_logger_of_a_script(tmp_path):
    out = tmp_path / "letters.json"
    load("letters").main(["--quick", "--trials", "1", "--iterations", "2", "--samples", "30",
                          "--no-plot", "--out", str(out), "--logger", "csv"])
    scalars = tmp_path / "letters_logs" / "letters" / "scalars"
    method = sorted(p.name for p in scalars.iterdir())[0]
    rows = (scalars / method / "trial0" / "reward.csv").read_text().split()
    assert [int(r.split(",")[0]) for r in rows] == [0, 1, 2]  # iteration 0 and each update
    assert float(rows[-1].split(",")[1]) == json.loads(out.read_text())["methods"][method][
        "rewards"][0][-1]


def test_the_torchrl_loop_equals_policy_search_to_the_last_digit(tmp_path):
    """train/torchrl_loop.py (Collector + actor + REPSLoss.fit_ + CSVLogger) and
    PolicySearch with the same seed end at the same policy, bit for bit."""
    import torch

    from vptorch import DMPPolicy, PolicySearch
    from vptorch.envs import LetterTask
    from vptorch.envs.letters import PAPER_GOAL_VARIANCE, PAPER_WEIGHT_VARIANCE

    threads = torch.get_num_threads()
    policy = load("torchrl_loop").main(["--iterations", "3", "--samples", "60", "--seed", "4",
                                        "--log-dir", str(tmp_path)])
    task = LetterTask()
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=PAPER_GOAL_VARIANCE,
                                 weight_variance=PAPER_WEIGHT_VARIANCE, y0=task.y0)
    search = PolicySearch(prior, task, samples=60, epsilon=1.0, via_points=task.via_points(30),
                          fit_options={"min_variance": 1e-6}, seed=4)
    search.run(3, progress=False)
    torch.set_num_threads(threads)
    assert torch.equal(policy.mean_matrix.detach(), search.policy.mean_matrix)
    with torch.no_grad():
        assert torch.equal(policy.scale_tril, search.policy.scale_tril)
    # The logger's rows are the search's own curve: the mean's reward, and the update's
    # η, KL, ESS and policy KL (computed by the loss module, not by the search).
    for key in ("reward", "eta", "kl", "ess", "policy_kl"):
        (logged,) = tmp_path.rglob(f"{key}.csv")
        rows = [line.split(",") for line in logged.read_text().splitlines()]
        assert [int(float(row[0])) for row in rows] == [1, 2, 3]  # one row per iteration
        expected = [entry[key] for entry in search.history[1:]]
        np.testing.assert_allclose([float(row[-1]) for row in rows], expected, rtol=1e-9)


def test_multimodal_script_runs_and_reports_its_goals(tmp_path):
    out = tmp_path / "mm.json"
    results = load("multimodal").main(["--out", str(out), "--trials", "2", "--iterations", "2",
                                       "--samples", "40", "--via-after", "1"])
    check_results(out, "multimodal", ["single", "mixture"], samples=40)
    # After the via-point the weightless components still draw 2 episodes each.
    assert results["methods"]["mixture_via_point"]["samples"] == [0, 40, 86]
    goals = results["goals"]
    assert set(goals) >= {"single_ends_in_the_obstacle", "mixture_keeps_both_solutions",
                          "via_point_upper_weight_0.99_share"} | {
        f"{name}_ends_between_the_modes" for name in ("single", "single_pibb", "single_cmaes",
                                                      "single_demonstrations")}
    for name in ("single", "single_pibb", "single_cmaes", "single_demonstrations"):
        entry = results["methods"][name]
        assert len(entry["final_paths"]) == 2  # one final path per trial
        # The stored collision flag is the final mean's reward below −0.5.
        assert entry["collides"] == [rewards[-1] < -0.5 for rewards in entry["rewards"]]
    assert all((tmp_path / f"mm_{kind}.png").exists() for kind in ("modes", "rewards", "single"))


def test_the_multimodal_goals_count_what_they_say():
    """Each measure on hand-made trials, counted here by their definitions (docs/results.md):
    between the modes |offset| < r/2; in the obstacle, a final mean's reward below −0.5;
    both kept, a component on each side with weight ≥ 0.1 and reward within 0.1 |prior's|
    of the best; the via-point's share of trials with ≥ 0.99 of the weight above."""
    goals = load("multimodal").goals
    single = {"offset_at_obstacle": [0.05, 0.15, -0.09, 0.3],
              "rewards": [[-30.0, -0.4], [-30.0, -0.6], [-30.0, -4.0], [-30.0, -0.1]]}
    mixture = {"sides": [[1, -1], [1, -1], [1, 1], [1, -1]],
               "component_rewards": [[-1.0, -3.0], [-1.0, -5.0], [-1.0, -1.0], [-1.0, -1.0]],
               "weights": [[0.5, 0.5], [0.5, 0.5], [0.5, 0.5], [0.95, 0.05]]}
    taught = {"upper_weight_after_via_point": [0.995, 0.98, 0.999],
              "lower_updated_after_via_point": [False, True, False]}
    out = goals({"methods": {"single": single, "mixture": mixture,
                             "mixture_via_point": taught}}, prior_reward=-30.0, between=0.1)
    assert out["single_ends_between_the_modes"] == 0.5  # 0.05 and −0.09 of 0.1
    assert out["single_ends_in_the_obstacle"] == 0.5  # −0.6 and −4.0
    assert out["mixture_keeps_both_solutions"] == 0.25  # only the first trial (−3 ≥ −1 − 3)
    assert out["via_point_upper_weight_min"] == 0.98
    assert out["via_point_upper_weight_0.99_share"] == 2 / 3
    assert out["lower_components_updated_after_via_point"] == 1 / 3
    # What the script prints of them, each share beside what it counts.
    shown = {**out, "single_ends_in_the_obstacle": 0.75}  # unlike the 0.5 between the modes
    lines = [line.strip() for line in load("multimodal").report(shown, 4).splitlines()]
    assert lines[0] == "over 4 trials:"
    assert lines[2].split() == ["REPS:", "50%", "(75%)"]  # between the modes (in the disc)
    assert lines[3] == "the mixture keeps both solutions: 25%"
    assert lines[-1].split() == ["at", "t", "=", "0.5:", "67%", "(0.980;", "33%)"]


def test_the_multimodal_demonstrations_pass_both_sides_and_their_imitation_averages_them():
    from vptorch import DMPPolicy
    from vptorch.envs import ObstacleTask
    from vptorch.objectives import weighted_fit

    task = ObstacleTask()
    prior = DMPPolicy.from_prior(task.dmp, goal_variance=0.01, weight_variance=400.0,
                                 y0=task.y0, goal_mean=[1.0, 0.0])
    demos = load("multimodal").demonstrations(prior, 0)
    offsets = task.offset(demos)
    assert (offsets[:5] > 0.1).all() and (offsets[5:] < -0.1).all()  # 5 over, 5 under
    paths = task.paths(demos)
    assert (paths[:, -1] - task.goal).norm(dim=-1).max() < 0.01  # each reaches the goal
    mean_matrix, _ = weighted_fit(demos, torch.ones(10), min_variance=1e-6)
    imitation = mean_matrix[:, 0]
    assert abs(task.offset(imitation).item()) < 0.05  # their average: through the disc
    assert task(imitation[None]).item() < task(demos).median().item() - 10.0


def test_late_figures_titles_read_as_sentences(tmp_path, monkeypatch):
    """Each late-via-point figure's titles, for every correction prior of the stored runs: the
    prior joined to the rest with its punctuation (the words figure's title read "(trial
    0)deformed first, the posterior's exploration;")."""
    plot = load("plot")
    titles = {}
    save = plot._save

    def recording(fig, stem, suffix, **kwargs):
        texts = [fig._suptitle.get_text()] if fig._suptitle else []
        titles[stem.name + suffix] = texts + [ax.get_title() for ax in fig.axes]
        return save(fig, stem, suffix, **kwargs)

    monkeypatch.setattr(plot, "_save", recording)
    priors = {}
    for name in ("letters_late_distance", "letters_late_distance_widened",
                 "letters_late_distance_deformed", "letters_late_distance_deformed_posterior"):
        results = json.loads((REFERENCE / f"{name}.json").read_text())
        priors[name] = results["config"].get("late_prior")
        plot.plot_late(results, tmp_path / name)
    assert priors["letters_late_distance_deformed_posterior"] == "deformed-posterior"
    words = {k: v[0] for k, v in titles.items() if k.endswith("_words.png")}
    assert words["letters_late_distance_words.png"] == (
        "The final mean policy of every method (trial 0)")
    assert words["letters_late_distance_deformed_posterior_words.png"] == (
        "The final mean policy of every method (trial 0): deformed first, the posterior's "
        "exploration")
    assert titles["letters_late_distance_widened_fig6.png"][0].endswith(
        "widened first (ρ = 0.5); reward 'distance'")
    assert titles["letters_late_distance_fig6.png"][0].endswith(
        "after k iterations\nreward 'distance'")
    for name, texts in titles.items():
        for text in texts:
            assert not text.rstrip().endswith((";", ",")), (name, text)


def test_the_summary_lines_up_under_long_method_names():
    """Each method's line has its rewards in the same columns, whatever its name's length
    (``mixture_window_via_point_fallback`` pushed its line 17 characters right)."""
    entry = {"rewards": [[-2.0, -1.0], [-3.0, -1.5]]}
    text = load("common").summary({"methods": {"single": entry,
                                               "mixture_window_via_point_fallback": entry}})
    first, second = text.splitlines()
    assert first.index(": initial") == second.index(": initial") == 33
    assert first.split(": ")[1] == second.split(": ")[1]
    # The scripts' other lines about their methods take the same width.
    common = load("common")
    assert common.name_width(["via_points", "via_points_position"]) == 19
    assert common.name_width(["single"]) == 16


def test_multimodal_on_the_gaps_stores_its_task_wall_and_measures(tmp_path):
    """``--task gaps``: the config says so (the disc's stays as its stored runs have it, with
    no task), the figure holds the wall and its gaps, and "between the modes" is |y| < a / 2
    at the wall, recounted from the stored offsets."""
    out = tmp_path / "gaps.json"
    results = load("multimodal").main(["--out", str(out), "--trials", "2", "--iterations", "2",
                                       "--samples", "30", "--via-after", "1", "--task", "gaps",
                                       "--no-plot"])
    assert results["config"]["task"] == "gaps"
    assert results["figure"]["wall"] == 0.5
    assert np.allclose(results["figure"]["gaps"], [[0.08, 0.12], [-0.12, -0.08]])
    assert results["figure"]["via_point"] == [0.5, 0.1]
    for name in ("single", "single_pibb_held"):
        offsets = np.abs(results["methods"][name]["offset_at_obstacle"])
        assert results["goals"][f"{name}_ends_between_the_modes"] == np.mean(offsets < 0.05)
    disc = load("multimodal").main(["--out", str(tmp_path / "disc.json"), "--trials", "1",
                                    "--iterations", "1", "--samples", "20", "--via-after", "1",
                                    "--no-plot"])
    assert "task" not in disc["config"] and disc["figure"]["radius"] == 0.2


def test_the_gaps_write_their_own_file_by_default(tmp_path, monkeypatch):
    """``--task gaps`` without ``--out`` writes results/multimodal_gaps.json: in the disc's
    default file it would make the next run of the disc a refused "other run"."""
    monkeypatch.chdir(tmp_path)
    load("multimodal").main(["--trials", "1", "--iterations", "1", "--samples", "20",
                             "--via-after", "1", "--task", "gaps", "--no-plot"])
    assert (tmp_path / "results" / "multimodal_gaps.json").exists()
    assert not (tmp_path / "results" / "multimodal.json").exists()


def test_an_explicit_out_is_honoured_whatever_the_task(tmp_path, monkeypatch):
    """``--out results/multimodal.json --task gaps`` wrote results/multimodal_gaps.json: the
    disc's default path given by hand was taken for no ``--out`` at all."""
    monkeypatch.chdir(tmp_path)
    run = ["--trials", "1", "--iterations", "1", "--samples", "20", "--via-after", "1",
           "--no-plot"]
    load("multimodal").main(["--out", "results/multimodal.json", "--task", "gaps", *run])
    assert json.loads((tmp_path / "results" / "multimodal.json").read_text())["config"][
        "task"] == "gaps"
    assert not (tmp_path / "results" / "multimodal_gaps.json").exists()
    with pytest.raises(SystemExit, match="holds another run"):  # the disc's run is refused
        load("multimodal").main(["--out", "results/multimodal.json", *run])


def test_the_stored_multimodal_goals_are_the_scripts_measures_of_their_trials():
    """Each reference run's goals, recounted by ``goals`` with its task's setting (between the
    modes: half the disc's radius, half the gaps' offset) from the trials it stores."""
    module = load("multimodal")
    from vptorch import DMPPolicy

    for name, task in (("multimodal", "obstacle"), ("multimodal_seeds300", "obstacle"),
                       ("multimodal_gaps", "gaps"), ("multimodal_gaps_seeds500", "gaps")):
        results = json.loads((REFERENCE / f"{name}.json").read_text())
        setting = module.task_setting(task)
        prior = DMPPolicy.from_prior(setting["task"].dmp, goal_variance=0.01,
                                     weight_variance=setting["weight_variance"],
                                     y0=setting["task"].y0, goal_mean=[1.0, 0.0])
        prior_reward = float(setting["task"](prior.mean[None])[0])
        assert module.goals(results, prior_reward, setting["between"]) == results["goals"], name
