"""Algorithm 1: convergence on known problems, teachers, reproducibility, checkpoints."""

import warnings

import numpy as np
import pytest
import torch

from vptorch import (
    CMAES,
    DMP,
    REPS,
    CheckpointError,
    CheckpointMismatchError,
    DMPPolicy,
    MixturePolicy,
    PolicySearch,
    ScheduledTeacher,
    SimulatedTeacher,
    ViaPoint,
)
from vptorch.checkpoint import write_checkpoint
from vptorch.objectives import weighted_fit

DMP7 = DMP(7, 6)  # the insertion task's size: P = 49
TARGET = torch.linspace(-1, 1, DMP7.num_params)


def quadratic(theta):
    return -(theta - TARGET).pow(2).sum(-1)


def prior7(variance=1.0):
    return DMPPolicy.from_prior(DMP7, goal_variance=variance, weight_variance=variance,
                                y0=torch.zeros(7))


def test_reps_on_a_49_dim_quadratic_improves_monotonically_in_expectation():
    curves = []
    for seed in range(4):
        search = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, seed=seed)
        search.run(30, progress=False)
        curves.append(search.rewards)
    mean = np.mean(curves, 0)
    # Each iteration's reweighting favours better samples, so in expectation every block of
    # five iterations improves (plain REPS later stalls: test_kl_bounded_m_step_* shows why).
    checkpoints = mean[::5]
    assert np.all(np.diff(checkpoints) > 0)


def test_kl_bounded_m_step_limits_the_policy_step_and_helps():
    plain = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, seed=0)
    bounded = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, kl_bound=1.0, seed=0)
    plain.run(20, progress=False)
    bounded.run(20, progress=False)
    # With fewer effective samples than parameters the fit moves past any such bound: the
    # bounded run must actually have had something to cut.
    assert max(e["policy_kl"] for e in plain.history[1:]) > 1.0
    assert any(e["alpha"] < 1 for e in bounded.history[1:])
    assert max(e["policy_kl"] for e in bounded.history[1:]) <= 1.0 + 1e-6
    assert bounded.rewards[-1] > plain.rewards[-1]


def test_decoupled_bounds_keep_each_part_and_beat_the_single_bound():
    joint = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, kl_bound=1.0, seed=0)
    decoupled = PolicySearch(prior7(), quadratic, samples=150, epsilon=0.5, kl_bound=1.0,
                             covariance_kl_bound=0.5, seed=0)
    joint.run(20, progress=False)
    decoupled.run(20, progress=False)
    # The total KL is at most the sum of the parts' bounds; the covariance's bound binds.
    assert max(e["policy_kl"] for e in decoupled.history[1:]) <= 1.5 + 1e-6
    assert any(e["alpha_covariance"] < 1 for e in decoupled.history[1:])
    assert all(e["alpha"] == e["alpha_covariance"] for e in joint.history[1:])
    # The single bound is spent on shrinking Σ; apart, the mean travels further.
    assert decoupled.rewards[-1] > joint.rewards[-1]
    with pytest.raises(ValueError, match="covariance_kl_bound"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, covariance_kl_bound=-1.0)


def contextual_sphere():
    """bolero's contextual sphere: the optimum θ*(s) = W (s, 1) is linear in the context."""
    rng = np.random.default_rng(0)
    P, F = 6, 3
    W = torch.tensor(rng.normal(size=(P, F)))

    def task(theta, context):
        return -(theta - context @ W.T).pow(2).sum(-1)

    def contexts(n, generator):
        s = torch.rand(n, F - 1, generator=generator, dtype=torch.float64) * 2 - 1
        return torch.cat([s, torch.ones(n, 1, dtype=torch.float64)], 1)

    return W, task, contexts


def test_contextual_reps_learns_a_linear_policy():
    W, task, contexts = contextual_sphere()
    dmp = DMP(2, 2)  # P = 6
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(2),
                                 num_features=3, context=torch.tensor([0.0, 0.0, 1.0]))
    search = PolicySearch(prior, task, samples=100, epsilon=0.5, contexts=contexts,
                          evaluation_contexts=64, seed=0)
    initial_error = (search.policy.mean_matrix - W).norm()
    search.run(25, progress=False)
    assert search.rewards[-1] > search.rewards[0]
    # The optimum is θ*(s) = W (s, 1): the whole mean matrix, slopes included, moves to it.
    assert (search.policy.mean_matrix - W).norm() < initial_error
    slopes_error = (search.policy.mean_matrix[:, :-1] - W[:, :-1]).norm()
    assert slopes_error < W[:, :-1].norm()  # better than ignoring the context


def test_slope_prior_holds_the_context_columns_at_the_sampling_policy():
    W, task, contexts = contextual_sphere()
    dmp = DMP(2, 2)
    prior = DMPPolicy(dmp, torch.tensor(np.random.default_rng(3).normal(size=(6, 3))),
                      torch.eye(6, dtype=torch.float64), y0=torch.zeros(2),
                      context=torch.tensor([0.0, 0.0, 1.0]))

    def search(episodes):
        s = PolicySearch(prior, task, samples=100, epsilon=0.5, contexts=contexts, seed=0,
                         fit_options={"prior_episodes": episodes})
        s.step()
        return s.policy.mean_matrix

    held, free = search(1e12), search(0.0)
    torch.testing.assert_close(held[:, :-1], prior.mean_matrix[:, :-1], atol=1e-8, rtol=0)
    assert (free[:, :-1] - prior.mean_matrix[:, :-1]).abs().max() > 0.1
    assert (held[:, -1] - prior.mean_matrix[:, -1]).abs().max() > 0.1  # the constant moves


def path_task(dmp, times, reference):
    """Reward: minus the squared distance of the path to a reference, a smooth tracking task."""
    def task(theta):
        y = dmp.positions(theta, times, torch.zeros(dmp.num_dofs))
        return -(y - reference).pow(2).sum((-1, -2))
    return task


def reference_path(times):
    return torch.stack([torch.sin(2 * np.pi * times), 1 - torch.cos(2 * np.pi * times)], -1)


def test_scheduled_teacher_jump_when_via_points_arrive():
    dmp = DMP(2, 15)
    times = dmp.time_grid(60)
    ref = reference_path(times)
    task = path_task(dmp, times, ref)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    index = np.linspace(5, 59, 8).astype(int)
    vias = [ViaPoint(float(times[i]), ref[i], 1e-4) for i in index]
    teacher = ScheduledTeacher({3: vias[1::2]})
    search = PolicySearch(prior, task, samples=60, epsilon=0.5, via_points=vias[0::2],
                          teacher=teacher, seed=0)
    search.run(6, progress=False)
    gains = np.diff(search.rewards)
    assert search.history[3]["corrections"] == 4
    assert gains[2] == gains.max() and gains[2] > 0  # the jump is at iteration 3


def test_simulated_teacher_corrects_the_worst_deviation():
    dmp = DMP(2, 15)
    times = dmp.time_grid(60)
    ref = reference_path(times)
    prior = DMPPolicy.from_prior(dmp, goal_variance=500.0, weight_variance=1e5, y0=torch.zeros(2))
    policy = prior.condition([ViaPoint(0.5, ref[30], 1e-4)])
    teacher = SimulatedTeacher(times, ref, variance=1e-4, threshold=0.05, max_corrections=5)
    before = teacher.deviation(policy)
    corrections = teacher.correct(policy, 1)
    assert 1 <= len(corrections) <= 5
    assert corrections[0].time == pytest.approx(float(times[before.argmax()]))
    after = teacher.deviation(policy.condition(corrections))
    assert after.max() < before.max()
    assert SimulatedTeacher(times, ref, variance=1e-4, threshold=1e9).correct(policy, 1) == []
    # A mean that follows the reference exactly is left alone, even at threshold 0.
    followed = policy.mean_trajectory(times)
    assert SimulatedTeacher(times, followed, variance=1e-4, threshold=0.0).correct(
        policy, 1) == []
    # every = 3: corrections after iterations 3 and 6 only (1-based, as Algorithm 1).
    sparse = SimulatedTeacher(times, ref, variance=1e-4, threshold=0.05, every=3)
    assert [bool(sparse.correct(policy, k)) for k in range(1, 8)] == [
        False, False, True, False, False, True, False]


def test_simulated_teacher_watches_the_first_context_of_a_batch():
    dmp = DMP(1, 4)
    times = dmp.time_grid(20)
    A = torch.randn(dmp.num_params, 2, dtype=torch.float64,
                    generator=torch.Generator().manual_seed(0))
    contexts = torch.tensor([[0.3, 1.0], [-2.0, 1.0], [5.0, 1.0]], dtype=torch.float64)
    policy = DMPPolicy(dmp, A, torch.eye(dmp.num_params, dtype=torch.float64), y0=[0.0],
                       context=contexts)
    teacher = SimulatedTeacher(times, torch.zeros(20, 1), variance=1e-4, threshold=0.0)
    first = policy.with_context(contexts[0])
    torch.testing.assert_close(teacher.deviation(policy), teacher.deviation(first),
                               rtol=1e-14, atol=1e-15)  # a batched GEMM: the last digit
    assert not torch.equal(teacher.deviation(policy),
                           teacher.deviation(policy.with_context(contexts[-1])))


def test_same_seed_same_numbers_and_resume_equals_uninterrupted(tmp_path):
    def make():
        return PolicySearch(prior7(), quadratic, samples=60, epsilon=0.5, seed=7)

    full = make()
    full.run(6, progress=False)
    again = make()
    again.run(6, progress=False)
    assert again.history == full.history

    path = tmp_path / "run.pt"
    first = make()
    first.run(3, checkpoint=path, progress=False)
    state = torch.load(path, weights_only=True)  # tensors and JSON only
    assert state["iteration"] == 3
    resumed = make()  # a fresh process would build the same search, then resume
    resumed.run(6, checkpoint=path, progress=False)
    assert resumed.history == full.history
    torch.testing.assert_close(resumed.policy.mean, full.policy.mean, rtol=0, atol=0)
    other = PolicySearch(prior7(), quadratic, samples=60, epsilon=0.5, seed=8)
    other.run(6, progress=False)
    assert other.history != full.history


def test_bad_tasks_and_options():
    with pytest.raises(ValueError, match="non-finite"):
        PolicySearch(prior7(), lambda th: th[:, 0] * float("nan"), samples=10,
                     epsilon=0.5).run(1, progress=False)
    with pytest.raises(ValueError, match="shape"):
        PolicySearch(prior7(), lambda th: th, samples=10, epsilon=0.5).run(1, progress=False)
    with pytest.raises(ValueError, match="samples"):
        PolicySearch(prior7(), quadratic, samples=1, epsilon=0.5)
    with pytest.raises(ValueError, match="min_variance"):  # 20 samples, 49 parameters
        PolicySearch(prior7(), quadratic, samples=20, epsilon=0.5).run(1, progress=False)
    PolicySearch(prior7(), quadratic, samples=20, epsilon=0.5,
                 fit_options={"min_variance": 1e-6}).run(1, progress=False)
    with pytest.raises(ValueError, match="epsilon"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.0)
    for not_a_number in ("0.5", True):  # float() takes both; a bound must be a number
        with pytest.raises(TypeError, match="epsilon must be a real number"):
            PolicySearch(prior7(), quadratic, samples=10, epsilon=not_a_number)
    with pytest.raises(ValueError, match=r"one policy \(batch shape \(\)\), got batch shape "
                                         r"\(3,\)"):
        PolicySearch(prior7().expand((3,)), quadratic, samples=10, epsilon=0.5)
    search = PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5)
    for count in (-1, 2.5, "3"):
        with pytest.raises(ValueError, match="iterations must be an integer >= 0"):
            search.run(count, progress=False)
    for flag in ("no", 1, None):  # tqdm showed a bar for "no"
        with pytest.raises(TypeError, match=r"progress must be True or False, got"):
            search.run(1, progress=flag)
    with pytest.raises(TypeError, match=r"desc must be a str \(the bar's label\) or None"):
        search.run(1, progress=False, desc=3)
    assert search.iteration == 0 and not search.history  # nothing ran
    with pytest.raises(TypeError, match="teacher"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, teacher=object())
    with pytest.raises(ValueError, match="schedule's iterations .* integer >= 1"):
        ScheduledTeacher({0: []})
    for key in (float("inf"), 1.5, "2"):
        with pytest.raises(ValueError, match="schedule's iterations"):
            ScheduledTeacher({key: []})
    for schedule in (None, [1, 2], 3):
        with pytest.raises(TypeError, match="schedule must be a mapping"):
            ScheduledTeacher(schedule)
    with pytest.raises(TypeError, match=r"schedule\[2\] must be a sequence of ViaPoint"):
        ScheduledTeacher({2: 0.5})
    with pytest.raises(TypeError, match=r"schedule\[2\] must be a sequence of ViaPoint"):
        ScheduledTeacher({2: [(0.5, [1.0])]})
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, seed=float("inf"))
    with pytest.raises(ValueError, match="epsilon must be finite"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=10**400)
    with pytest.raises(ValueError, match="iterations must be at most"):
        search.run(10**400, progress=False)
    for via_points in (0.5, torch.zeros(3)):
        with pytest.raises(TypeError, match="via_points must be (a sequence of )?ViaPoint"):
            PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, via_points=via_points)
    with pytest.raises(TypeError, match="fit_options must be a dict"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, fit_options=1e-6)


def test_bad_fit_options_are_named_before_any_episode_is_run():
    calls = []

    def counted(theta):
        calls.append(len(theta))
        return quadratic(theta)

    bad = [({"ridge": -1.0}, r"fit_options\['ridge'\] must be finite and >= 0"),
           ({"shrinkage": 2.0}, r"fit_options\['shrinkage'\] must be a number in \[0, 1\]"),
           ({"shrinkage": "a"}, r"fit_options\['shrinkage'\] must be a number in \[0, 1\]"),
           ({"min_variance": float("nan")}, r"fit_options\['min_variance'\] must be finite"),
           ({"prior_episodes": -2}, r"fit_options\['prior_episodes'\] must be finite")]
    for options, message in bad:
        with pytest.raises(ValueError, match=message):
            PolicySearch(prior7(), counted, samples=10, epsilon=0.5, fit_options=options)
        with pytest.raises(ValueError, match=message):
            REPS(0.5, fit_options=options)
    assert calls == []  # refused at construction: no episode (nor the mean's reward) ran
    with pytest.raises(ValueError, match=r"^shrinkage must be a number in \[0, 1\]"):
        weighted_fit(torch.randn(5, 3, dtype=torch.float64), torch.ones(5), shrinkage=-0.5)


def test_a_task_that_modifies_the_episodes_in_place_is_refused():
    """Clamping θ in place made the update fit the clamped episodes, not those drawn (its
    mean 4.9 away from a copying task's), without a word."""
    def clamping(theta):
        theta.clamp_(-0.5, 0.5)
        return quadratic(theta)

    search = PolicySearch(prior7(), clamping, samples=60, epsilon=0.5)
    with pytest.raises(ValueError, match=r"task\(theta\) for the mean policy modified its "
                                         r"input in place .* work on a copy"):
        search.run(1, progress=False)
    copying = PolicySearch(prior7(), lambda th: clamping(th.clone()), samples=60, epsilon=0.5)
    copying.run(1, progress=False)  # the same task on a copy runs


def test_a_seed_beyond_64_bits_is_named():
    PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, seed=2**64 - 1)  # the largest
    with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*64\)"):
        PolicySearch(prior7(), quadratic, samples=10, epsilon=0.5, seed=2**64)


def test_the_progress_bar_names_the_method_and_its_measures(capsys):
    PolicySearch(prior7(), quadratic, samples=12, method=CMAES()).run(1)
    shown = capsys.readouterr().err
    assert "CMAES" in shown and "REPS" not in shown and "ess" not in shown  # no weights
    PolicySearch(prior7(), quadratic, samples=60, epsilon=0.5).run(1)
    shown = capsys.readouterr().err
    assert "REPS" in shown and "ess=" in shown and "nan" not in shown


def test_a_checkpoint_path_that_is_a_directory_or_a_failed_write_leaves_no_file(tmp_path):
    search = small_search()
    with pytest.raises(IsADirectoryError, match=rf"checkpoint {tmp_path} is a directory"):
        search.run(1, checkpoint=tmp_path, progress=False)
    assert sorted(p.name for p in tmp_path.parent.iterdir() if p.name.startswith(
        tmp_path.name)) == [tmp_path.name]  # no sibling "<dir>.tmp" written
    path = tmp_path / "run.pt"
    search.save(path)
    before = path.read_bytes()
    with pytest.raises(Exception, match="(?i)pickle|lambda"):  # fails inside torch.save
        write_checkpoint({"unsaveable": lambda: None}, path)
    assert path.read_bytes() == before  # the previous checkpoint is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.pt"]  # and no half file


def test_a_checkpoint_path_that_cannot_be_written_is_named_before_the_first_iteration(tmp_path):
    """The first write came after iteration 1 (a trial of minutes on the arm), and a path in
    an unopenable place gave torch's "[enforce fail at inline_container.cc:747]", no path."""
    calls = []

    def counting(theta):
        calls.append(len(theta) if theta.dim() == 2 else 1)
        return quadratic(theta)

    (tmp_path / "notes").write_text("a file, not a directory")
    (tmp_path / "run.pt.tmp").mkdir()  # torch.save's own open fails on the temporary file
    for path, reason in [(tmp_path / "notes" / "run.pt", "File exists|Not a directory"),
                         (tmp_path / "run.pt", "Is a directory")]:
        search = PolicySearch(prior7(), counting, samples=30, epsilon=0.5)
        calls.clear()
        with pytest.raises(OSError, match=rf"cannot write checkpoint {path} \(.*({reason})"
                           ) as raised:
            search.run(3, checkpoint=path, progress=False)
        assert search.iteration == 0 and calls == [1]  # only the mean policy's reward
        assert "enforce fail" not in str(raised.value)  # torch's wording is replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "run.pt.tmp"]
    # A writable path (its directory made) holds the initial state before the first
    # episodes: an interruption there resumes to the uninterrupted numbers.
    path = tmp_path / "new" / "run.pt"
    small_search().run(0, checkpoint=path, progress=False)
    assert not path.exists()  # nothing to run, nothing written

    interrupt = [True]

    def task(theta):  # one task (a checkpoint names it), interrupted at its first episodes
        if interrupt[0] and theta.dim() == 2 and len(theta) > 1:
            raise KeyboardInterrupt
        return quadratic(theta)

    def search():
        return PolicySearch(prior7(), task, samples=30, epsilon=0.5, seed=0,
                            fit_options={"min_variance": 1e-6})

    with pytest.raises(KeyboardInterrupt):
        search().run(3, checkpoint=path, progress=False)
    interrupt[0] = False
    resumed = search()
    resumed.load(path)
    assert resumed.iteration == 0 and len(resumed.history) == 1
    assert resumed.run(3, checkpoint=path, progress=False) == search().run(3, progress=False)


def small_search(**kwargs):
    options = {"samples": 30, "epsilon": 0.5, "seed": 0, "fit_options": {"min_variance": 1e-6}}
    options |= kwargs
    return PolicySearch(prior7(), quadratic, **options)


def test_the_log_entry_reports_the_new_policy_and_the_reward_before_corrections():
    """``entropy`` is the updated policy's, ½ log det(2πe Σ) in NumPy; with a teacher,
    ``reward_before_corrections`` is the reward of the update alone: a search without the
    teacher (same seed, same episodes) ends the iteration there."""
    via = ViaPoint(0.5, [0.3] * 7, 1e-4)
    taught = small_search(teacher=ScheduledTeacher({1: [via]}))
    alone = small_search()
    entry, plain = taught.step(), alone.step()
    covariance = alone.policy.covariance_matrix.numpy()
    expected = 0.5 * np.linalg.slogdet(2 * np.pi * np.e * covariance)[1]
    assert plain["entropy"] == pytest.approx(expected, rel=1e-9)  # Σ = L Lᵀ rounded
    assert entry["reward_before_corrections"] == plain["reward"] == alone.mean_reward()
    assert entry["reward"] == taught.mean_reward() != plain["reward"]
    assert entry["corrections"] == 1
    # The episodes' statistics: the search draws its episodes from torch.Generator seeded
    # with its seed (what LinearGaussianActor documents), so they are drawn again here.
    episodes = prior7().sample((30,), generator=torch.Generator().manual_seed(0))
    returns = quadratic(episodes)
    assert plain["sample_reward_mean"] == pytest.approx(float(returns.mean()), rel=1e-12)
    assert plain["sample_reward_max"] == float(returns.max())


def test_a_teacher_with_another_schedule_is_another_run(tmp_path):
    """The fingerprint held the teacher's type only: a checkpoint of a run corrected at
    iteration 3 resumed one corrected elsewhere, or with other via-points, without a word."""
    path = tmp_path / "run.pt"
    times = DMP7.time_grid(7)

    def teacher(iteration, height):
        return ScheduledTeacher({iteration: [ViaPoint(float(times[3]), [height] * 7, 1e-3)]})

    small_search(teacher=teacher(3, 0.5)).run(2, checkpoint=path, progress=False)
    for other in (teacher(4, 0.5), teacher(3, 0.6)):
        with pytest.raises(CheckpointMismatchError, match="teacher_options"):
            small_search(teacher=other).run(4, checkpoint=path, progress=False)
    resumed = small_search(teacher=teacher(3, 0.5))
    resumed.run(4, checkpoint=path, progress=False)
    whole = small_search(teacher=teacher(3, 0.5))
    whole.run(4, progress=False)
    assert resumed.rewards == whole.rewards and whole.history[3]["corrections"] == 1


def test_a_checkpoint_of_another_run_is_refused_naming_the_fields(tmp_path):
    """The old check compared a version and A's shape: ε = 2, seed 99 resumed ε = 0.5, seed 0."""
    path = tmp_path / "run.pt"
    small_search().run(2, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match=r"epsilon: checkpoint 0.5, this run 2.0"
                       r".*seed: checkpoint 0, this run 99.*--fresh"):
        small_search(epsilon=2.0, seed=99).run(3, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match="run_config"):
        small_search(run_config={"word": "other"}).run(3, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match="fit_options"):
        small_search(fit_options={"min_variance": 1e-3}).run(3, checkpoint=path,
                                                              progress=False)
    with pytest.raises(CheckpointMismatchError, match="initial_policy"):
        PolicySearch(prior7(2.0), quadratic, samples=30, epsilon=0.5,
                     fit_options={"min_variance": 1e-6}).run(
            3, checkpoint=path, progress=False)
    small_search().run(3, checkpoint=path, progress=False)  # the same run resumes


def test_a_run_from_another_start_state_or_dmp_is_another_run(tmp_path):
    """The fingerprint held the prior's A and L only: a run from another start position, or
    of a DMP with another τ (the same A and L), resumed this run's checkpoint without a word,
    though its θ trace other paths; so did a run of another task (named by its function's
    or its type's name; a task's settings are the caller's ``run_config``)."""
    path = tmp_path / "run.pt"
    small_search().run(2, checkpoint=path, progress=False)
    prior = prior7()

    def search_from(policy):
        return PolicySearch(policy, quadratic, samples=30, epsilon=0.5, seed=0,
                            fit_options={"min_variance": 1e-6})

    moved = DMPPolicy(DMP7, prior.mean_matrix, scale_tril=prior.unbroadcasted_scale_tril,
                      y0=torch.full((7,), 0.1), yd0=prior.yd0)
    at_speed = DMPPolicy(DMP7, prior.mean_matrix, scale_tril=prior.unbroadcasted_scale_tril,
                         y0=prior.y0, yd0=torch.full((7,), 0.1))
    slower = DMP(DMP7.num_dofs, DMP7.num_basis, tau=0.5)
    retimed = DMPPolicy(slower, prior.mean_matrix, scale_tril=prior.unbroadcasted_scale_tril,
                        y0=prior.y0, yd0=prior.yd0)
    for policy, field in [(moved, "start"), (at_speed, "start"), (retimed, "dmp")]:
        with pytest.raises(CheckpointMismatchError, match=rf"another run \({field}: "):
            search_from(policy).run(3, checkpoint=path, progress=False)

    def distance(theta):  # another task, by another name
        return -(theta - TARGET).abs().sum(-1)

    with pytest.raises(CheckpointMismatchError, match=r"another run \(task: checkpoint "
                                                      r"'quadratic', this run 'test_a_run.*"
                                                      r"distance'"):
        PolicySearch(prior, distance, samples=30, epsilon=0.5, seed=0,
                     fit_options={"min_variance": 1e-6}).run(3, checkpoint=path,
                                                              progress=False)
    # The same DMP rebuilt (another object, the same hyper-parameters) is the same run.
    rebuilt = DMPPolicy(DMP.from_state_dict(DMP7.state_dict()), prior.mean_matrix,
                        scale_tril=prior.unbroadcasted_scale_tril, y0=prior.y0, yd0=prior.yd0)
    assert search_from(rebuilt).run(3, checkpoint=path, progress=False) == \
        small_search().run(3, progress=False)


def test_a_prior_one_rounding_step_away_is_another_run(tmp_path):
    """The fingerprint's digest is of every float64 bit: a prior whose mean differs in the
    last bit of one entry (a float32 digest would round it away) is refused."""
    path = tmp_path / "run.pt"
    small_search().run(2, checkpoint=path, progress=False)
    prior = prior7()
    nudged = prior.mean_matrix.clone()
    nudged[3, 0] = torch.nextafter(nudged[3, 0], torch.tensor(1.0, dtype=nudged.dtype))
    assert nudged[3, 0] != prior.mean_matrix[3, 0]
    assert nudged[3, 0].float() == prior.mean_matrix[3, 0].float()  # equal in float32
    other = PolicySearch(DMPPolicy(DMP7, nudged, scale_tril=prior.unbroadcasted_scale_tril,
                                   y0=torch.zeros(7)),
                         quadratic, samples=30, epsilon=0.5, seed=0,
                         fit_options={"min_variance": 1e-6})
    with pytest.raises(CheckpointMismatchError, match="initial_policy"):
        other.run(3, checkpoint=path, progress=False)


@pytest.mark.parametrize("option, value", [
    ("kl_bound", 0.1), ("covariance_kl_bound", 0.05), ("correction_radius", 2.0),
    ("correction_deformation", True)])
def test_each_search_option_is_part_of_the_run(tmp_path, option, value):
    """A checkpoint written without the option is another run's for a search with it."""
    path = tmp_path / "run.pt"
    small_search().run(1, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match=rf"{option}: checkpoint"):
        small_search(**{option: value}).run(2, checkpoint=path, progress=False)


def test_a_mixtures_component_cap_is_part_of_the_run(tmp_path):
    """max_components enters the fingerprint only when set: a checkpoint without it is
    another run's for a search with it, and one with another cap likewise."""
    path = tmp_path / "run.pt"

    def mixture_search(**kwargs):
        mixture = MixturePolicy.around_samples(prior7(), 2,
                                               generator=torch.Generator().manual_seed(0))
        return PolicySearch(mixture, quadratic, samples=30, epsilon=0.5,
                            fit_options={"min_variance": 1e-6}, **kwargs)

    mixture_search().run(1, checkpoint=path, progress=False)
    for cap in (4, 8):
        with pytest.raises(CheckpointMismatchError, match="max_components: checkpoint None"):
            mixture_search(max_components=cap).run(2, checkpoint=path, progress=False)
    path.unlink()
    mixture_search(max_components=4).run(1, checkpoint=path, progress=False)
    with pytest.raises(CheckpointMismatchError, match="max_components: checkpoint 4, this run 8"):
        mixture_search(max_components=8).run(2, checkpoint=path, progress=False)


@pytest.mark.parametrize("change", ["reshaped", "reinterpreted"])
def test_a_tensor_stored_with_another_shape_or_type_is_damage(tmp_path, change):
    """The same bytes as another shape ((49, 1) as (1, 49)) or type (float64 as int64) fail
    the checksum: it covers each tensor's dtype and shape, not only its bytes."""
    path = tmp_path / "run.pt"
    small_search().run(1, checkpoint=path, progress=False)
    state = torch.load(path, weights_only=True)
    A = state["mean_matrix"]
    state["mean_matrix"] = A.reshape(1, -1) if change == "reshaped" else A.view(torch.int64)
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="checksum does not match"):
        small_search().run(2, checkpoint=path, progress=False)


def damaged_copies(data: bytes, generator_state: bytes) -> dict:
    at = data.find(generator_state[100:200])  # inside the generator's stored tensor
    assert at > 0
    flipped = bytearray(data)
    for k in range(64):
        flipped[at + k] ^= 0x55
    return {"truncated": data[: len(data) // 2], "empty": b"", "garbage": bytes(range(256)) * 4,
            "flipped": bytes(flipped)}


def test_a_state_that_is_no_search_state_is_named():
    """None, or a dict without a version (another object's state_dict), was "unsupported
    checkpoint version None"; a version that is not this one's is said as before."""
    search = small_search()
    for state, got in ((None, "got NoneType"), ({"a": 1}, r"got a dict without 'version' "
                                                            r"\(keys \['a'\]\)")):
        with pytest.raises(CheckpointError, match=r"state must be a PolicySearch.state_dict\(\) "
                                                  rf"\(a dict with 'version' 2\), {got}"):
            search.load_state_dict(state)
    state = search.state_dict()
    with pytest.raises(CheckpointError, match=r"unsupported checkpoint version 1 \(this "
                                              r"vptorch writes version 2\)"):
        search.load_state_dict({**state, "version": 1})
    search.load_state_dict(state)  # its own state: resumed


@pytest.mark.parametrize("case", ["truncated", "empty", "garbage", "flipped"])
def test_a_damaged_checkpoint_is_named_as_damaged(tmp_path, case):
    """Truncated: OSError without the path; empty: a bare EOFError; garbage: torch's advice
    to use weights_only=False; 64 flipped bytes: loaded silently. Now one clear error each."""
    path = tmp_path / "run.pt"
    search = small_search()
    search.run(2, checkpoint=path, progress=False)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(damaged_copies(path.read_bytes(),
                                   search.generator.get_state().numpy().tobytes())[case])
    with pytest.raises(CheckpointError, match=rf"checkpoint {bad} is damaged.*delete it, or "
                                              r"pass --fresh to a train/ script") as info:
        small_search().run(3, checkpoint=bad, progress=False)
    assert "weights_only=False" not in str(info.value)
    assert not isinstance(info.value, CheckpointMismatchError)


def test_running_fewer_iterations_than_the_checkpoint_holds_says_so(tmp_path):
    path = tmp_path / "run.pt"
    small_search().run(4, checkpoint=path, progress=False)
    with pytest.warns(UserWarning, match="already holds 4 iterations, more than the 2"):
        history = small_search().run(2, checkpoint=path, progress=False)
    assert len(history) == 5
    with warnings.catch_warnings():  # as many as it holds: nothing to say
        warnings.simplefilter("error")
        assert len(small_search().run(4, checkpoint=path, progress=False)) == 5


def contextual_search(evaluation_contexts, seed=0):
    dmp = DMP(1, 3)
    prior = DMPPolicy.from_prior(dmp, goal_variance=1.0, weight_variance=1.0, y0=torch.zeros(1),
                                 num_features=2, context=torch.tensor([0.5, 1.0]))

    def task(theta, context):
        return -(theta - context[:, :1]).pow(2).sum(-1)

    def contexts(n, generator):
        return torch.cat([torch.rand(n, 1, generator=generator), torch.ones(n, 1)], 1)

    return PolicySearch(prior, task, samples=20, epsilon=0.5, contexts=contexts,
                        evaluation_contexts=evaluation_contexts, seed=seed)


def test_evaluating_the_mean_does_not_change_what_is_learned():
    """--evaluation-contexts used to draw from the training generator and change the run."""
    few, many = contextual_search(2), contextual_search(64)
    few.run(3, progress=False)
    many.run(3, progress=False)
    torch.testing.assert_close(few.policy.mean_matrix, many.policy.mean_matrix, rtol=0, atol=0)
    assert few.rewards != many.rewards  # evaluated on other contexts, learned the same


def test_policy_kl_is_the_gaussian_kl_of_the_fit_to_the_sampler():
    """``policy_kl`` against the KL written out from the two Gaussians' moments (NumPy)."""
    search = small_search(samples=100)
    old = search.policy
    entry = search.step()
    new = search.policy
    m0, S0 = old.mean.numpy(), old.covariance_matrix.numpy()
    m1, S1 = new.mean.numpy(), new.covariance_matrix.numpy()
    P = len(m0)
    solve = np.linalg.solve(S0, S1)
    kl = 0.5 * (np.trace(solve) + (m0 - m1) @ np.linalg.solve(S0, m0 - m1) - P
                - np.linalg.slogdet(S1)[1] + np.linalg.slogdet(S0)[1])
    assert entry["policy_kl"] == pytest.approx(kl, rel=1e-8)


def test_tasks_and_context_samplers_of_the_wrong_form_are_named():
    """(N, 2) rewards were reported as 'shape (1,)' from the mean call; str/None gave raw
    torch errors; a context sampler of the wrong width too."""
    with pytest.raises(ValueError, match=r"task\(theta\) for the mean policy .* shape \(1,\), "
                                         r"got \(1, 2\)"):
        PolicySearch(prior7(), lambda th: th[:, :2], samples=10, epsilon=0.5).run(
            1, progress=False)
    for bad in ("reward", None):
        with pytest.raises(TypeError, match=f"must return rewards .*got {type(bad).__name__}"):
            PolicySearch(prior7(), lambda th, bad=bad: bad, samples=10, epsilon=0.5).run(
                1, progress=False)
    search = contextual_search(4)
    search.contexts = lambda n, generator: torch.ones(n, 3)
    with pytest.raises(ValueError, match=r"contexts\(20, generator\) must return features of "
                                         r"shape \(20, 2\).*got \(20, 3\)"):
        search.step()
    search.contexts = lambda n, generator: torch.rand(n, 2, generator=generator)  # no constant
    with pytest.raises(ValueError, match=r"contexts\(20, generator\) must return features "
                                         r"whose last column is the constant 1"):
        search.step()
    with pytest.raises(ValueError, match="evaluation_contexts must be an integer >= 1"):
        contextual_search(0)
    policy = contextual_search(4).policy
    with pytest.raises(ValueError, match="F = 2 context features: pass contexts="):
        PolicySearch(policy, lambda th: th[:, 0], samples=10, epsilon=0.5)
    with pytest.raises(ValueError, match="max_corrections must be an integer >= 1"):
        SimulatedTeacher(torch.linspace(0, 1, 5), torch.zeros(5, 7), variance=1.0,
                         threshold=0.1, max_corrections=0)


@pytest.mark.parametrize("value", [True, 2.5, float("nan"), float("inf"), "3", 0, None])
def test_counts_must_be_integers_wherever_they_enter(value):
    """One check (vptorch._checks.check_count) behind every count: the same message each."""
    with pytest.raises(ValueError, match="samples must be an integer >= 2"):
        PolicySearch(prior7(), quadratic, samples=value, epsilon=0.5)
    with pytest.raises(ValueError, match="max_corrections must be an integer >= 1"):
        SimulatedTeacher(torch.linspace(0, 1, 5), torch.zeros(5, 7), variance=1e-4,
                         threshold=0.1, max_corrections=value)
    # Integral numbers of any type are counts.
    PolicySearch(prior7(), quadratic, samples=10.0, epsilon=0.5)


def prior_and_counting_task():
    """A 2-DoF prior, a quadratic task, and the list of the batches the task was called on."""
    prior = DMPPolicy.from_prior(DMP(2, 5), goal_variance=1.0, weight_variance=10.0,
                                 y0=torch.zeros(2, dtype=torch.float64))
    calls = []

    def task(theta):
        calls.append(theta.shape)
        return -(theta**2).sum(-1)

    return prior, task, calls


def test_a_simulated_teacher_that_cannot_watch_the_policy_is_refused_at_once():
    """A reference of another DoF count failed in torch's broadcasting ("The size of tensor
    a (2) must match ...") at the first correction, after the first iteration had run; a
    watched time past the movement failed there too, in the correction's conditioning."""
    prior, task, calls = prior_and_counting_task()

    times = torch.linspace(0.1, 1.0, 5, dtype=torch.float64)
    for teacher, match in [
            (SimulatedTeacher(times, torch.ones(5, 3), variance=0.1, threshold=0.1),
             r"reference has 3 DoFs \(shape \(5, 3\)\), but the policy's DMP has D = 2"),
            (SimulatedTeacher(2 * times, torch.ones(5, 2), variance=0.1, threshold=0.1),
             r"times reach 2\.0 s, beyond the movement \[0, 1\.0\]")]:
        for policy in (prior, MixturePolicy(torch.zeros(2), [prior, prior])):
            with pytest.raises(ValueError, match=match):
                PolicySearch(policy, task, samples=10, epsilon=0.5, teacher=teacher)
        with pytest.raises(ValueError, match=match):  # called alone, as a user may
            teacher.correct(prior, 1)
    assert calls == []
    reference = torch.zeros(5, 2, dtype=torch.float64)
    reference[2] = 1.0  # the prior's mean stays at 0: it strays only at times[2]
    teacher = SimulatedTeacher(times, reference, variance=0.1, threshold=0.1)
    assert [v.time for v in teacher.correct(prior, 1)] == [float(times[2])]


def test_a_simulated_teacher_does_not_correct_the_start_which_no_theta_moves():
    """A reference that starts away from y0 strays most at t = 0: the teacher corrected
    there, a no-op (with a warning), max_corrections times, and never where the path could
    be moved."""
    prior, _, _ = prior_and_counting_task()
    times = torch.linspace(0.0, 1.0, 5, dtype=torch.float64)
    reference = torch.zeros(5, 2, dtype=torch.float64)
    reference[0] = 5.0  # the start: the mean is at y0 = 0 there whatever θ
    reference[3] = 1.0
    teacher = SimulatedTeacher(times, reference, variance=1e-4, threshold=0.1,
                               max_corrections=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "cannot move the policy" warning
        corrections = teacher.correct(prior, 1)
    # First where the path strays most but for the start; then where that correction
    # pulled it off the reference (its neighbours), never at t = 0.
    assert corrections[0].time == float(times[3]) and len(corrections) == 3
    assert all(v.time > 0 for v in corrections)
    assert float(teacher.deviation(prior)[0]) == pytest.approx(5 * 2**0.5)  # still watched


def test_a_scheduled_via_point_that_cannot_condition_the_policy_is_refused_at_once():
    """Each failed only when its iteration came (here the 3rd), after the iterations
    before it: minutes into a long run. Nothing may have run when the error comes."""
    from vptorch.kinematics import ArmKinematics, CartesianViaPoint

    prior, task, calls = prior_and_counting_task()

    good = ViaPoint(0.2, [0.0, 0.0], 1.0)
    for bad, match in [
            (ViaPoint(0.5, [1.0], 1e-2), r"schedule\[3\]\[1\] observes 1 DoFs but dofs is not "
                                         r"given and the DMP has D = 2"),
            (ViaPoint(5.0, [1.0, 1.0], 1e-2), r"schedule\[3\]\[1\]\.time = 5\.0 is outside"),
            (ViaPoint(0.5, [1.0], 1e-2, dofs=[3]), r"schedule\[3\]\[1\]\.dofs = \[3\] must be"),
            (ViaPoint(0.5, [1.0, 1.0], 1e-2, time_window=(2.0, 3.0)),
             r"schedule\[3\]\[1\]: time_window \(2\.0, 3\.0\) lies outside the movement"),
            (ViaPoint(0.5, [[1.0, 0.0], [1.0, 0.0]], 1e-2),
             r"schedule\[3\]\[1\]: position \(a via-point model\) has 2 feature columns"),
            (CartesianViaPoint(0.5, [0.5, 0.0, 0.3], 1e-4, ArmKinematics()),
             r"schedule\[3\]\[1\] is a Cartesian via-point of an arm with 7 joints, but the "
             r"DMP has D = 2")]:
        for policy in (prior, MixturePolicy(torch.zeros(2), [prior, prior])):
            with pytest.raises(ValueError, match=match):
                PolicySearch(policy, task, samples=10, epsilon=0.5,
                             teacher=ScheduledTeacher({1: [good], 3: [good, bad]}))
    assert calls == []
    search = PolicySearch(prior, task, samples=40, epsilon=0.5,
                          teacher=ScheduledTeacher({1: [good]}))
    search.run(1, progress=False)  # a good schedule still runs
    assert search.history[-1]["corrections"] == 1


def test_a_teacher_that_returns_no_list_is_named():
    """A teacher of one's own that forgot its ``return`` gave "'NoneType' object is not
    iterable" from inside the search, naming neither the teacher nor what it should give."""
    from vptorch import Teacher

    class Forgetful(Teacher):
        def __init__(self, answer):
            self.answer = answer

        def correct(self, policy, iteration):
            return self.answer

    via = ViaPoint(0.5, [0.3] * 7, 1e-4)
    for answer, got in [(None, "NoneType"), (via, "ViaPoint"), (3, "int")]:
        with pytest.raises(TypeError, match=r"the result of Forgetful\.correct\(policy, 1\) must "
                                            r"be a sequence of ViaPoint \(an empty one for no "
                                            rf"correction\), got {got}"):
            small_search(teacher=Forgetful(answer)).run(1, progress=False)
    # Any sequence is taken: a tuple of one via-point corrects as the list does.
    assert small_search(teacher=Forgetful((via,))).run(1, progress=False)[-1]["corrections"] == 1
    assert small_search(teacher=Forgetful(())).run(1, progress=False)[-1]["corrections"] == 0
