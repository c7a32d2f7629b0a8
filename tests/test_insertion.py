"""The insertion task over real MuJoCo roll-outs (no mocks)."""

import numpy as np
import pytest
import torch
from conftest import needs_rendering

from vptorch.envs.insertion import PEG_DOWN, REST, InsertionTask


@pytest.fixture(scope="module")
def task():
    return InsertionTask(duration=0.6)


def holding(task, q):
    """θ whose DMPs go to (and stay at) joint angles q: goals q, no forcing."""
    theta = torch.zeros(1, task.num_params, dtype=torch.float64)
    theta.view(1, 7, -1)[:, :, 0] = torch.as_tensor(q, dtype=torch.float64)
    return theta


def test_reward_of_a_still_arm_is_its_forward_kinematics(task):
    rest = torch.tensor(REST, dtype=torch.float64)
    reward = task(holding(task, rest))
    p, _ = task.kinematics.forward(rest)
    expected = -(100 * (p - task.goal).norm()) ** 2  # cm²
    assert abs(reward.item() - expected.item()) < 1e-3 * abs(expected.item())


def test_rewards_come_in_the_dtype_of_theta(task):
    """float32 θ gave float64 rewards, unlike every other task (and torch's own functions)."""
    theta = holding(task, torch.tensor(REST, dtype=torch.float64))
    exact = task(theta)
    single = task(theta.float())
    assert exact.dtype == torch.float64 and single.dtype == torch.float32
    # The float32 θ is the same number here (integers and REST's short decimals aside, the
    # float32 rounding of the goals moves the still arm's tip by < 1e-6 rad of joint angle).
    torch.testing.assert_close(single, exact.float(), rtol=1e-5, atol=0)


def test_the_lid_stops_a_path_through_it(task):
    # Peg down, 12 cm above the lid beside the hole; aimed 4 cm into the lid.
    down = torch.tensor(PEG_DOWN, dtype=torch.float64)
    target = task.goal + torch.tensor([0.08, 0.0, task.box.lid - 0.04], dtype=torch.float64)
    guess = torch.tensor([0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0], dtype=torch.float64)
    q_above, ok, _ = task.kinematics.inverse(target + torch.tensor([0, 0, 0.16]), down, q0=guess)
    assert ok
    q, ok, _ = task.kinematics.inverse(target, down, q0=q_above)
    assert ok
    pressing = InsertionTask(duration=1.0, start=q_above)
    theta = holding(pressing, q)
    free = pressing.kinematics.forward(pressing.joint_targets(theta)[0])[0]
    assert free[:, 2].min() < pressing.box.top - 0.035  # without the box it would go through
    out = pressing.rollout(theta)
    tip = out.tip
    assert tip[0, :, 2].min() > pressing.box.top - 0.005  # stopped on the lid (≤ 5 mm)
    assert tip[0, -1, 2] < pressing.box.top + 0.005  # and resting on it
    # The contact sensor agrees: no contact while above the lid, contact once resting on it.
    above = tip[0, :, 2] > pressing.box.top + 0.02
    assert not out.contact[0, above].any() and out.contact[0, -50:].all()


def test_rollouts_are_deterministic_and_thread_count_free(task):
    g = torch.Generator().manual_seed(0)
    theta = holding(task, REST).repeat(6, 1) + torch.randn(6, task.num_params, generator=g,
                                                            dtype=torch.float64) * 0.3
    r1 = task(theta)
    r2 = task(theta)
    single = InsertionTask(duration=0.6, threads=1)(theta)
    assert torch.equal(r1, r2) and torch.equal(r1, single)


def test_joint_targets_respect_the_limits(task):
    theta = torch.full((2, task.num_params), 50.0, dtype=torch.float64)
    q = task.joint_targets(theta)
    assert torch.all(q <= task.upper) and torch.all(q >= task.lower)


def test_bad_theta(task):
    with pytest.raises(ValueError, match="theta"):
        task(torch.zeros(3, 10, dtype=torch.float64))
    with pytest.raises(ValueError, match="theta"):
        task(torch.full((1, task.num_params), np.nan))
    with pytest.raises(ValueError, match="theta"):
        task(torch.zeros(task.num_params, dtype=torch.float64))


def test_the_point_above_the_hole_is_over_the_box_centre_at_the_lid_top(task):
    cx, cy = task.box.center
    expected = torch.tensor([cx, cy, task.box.top + 0.03], dtype=torch.float64)
    torch.testing.assert_close(task.above_hole(0.03), expected, rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="height"):
        task.above_hole(-0.5)


def test_via_point_configuration_is_above_the_hole(task):
    q = task.hole_via_point_configuration(0.05)
    p, R = task.kinematics.forward(q)
    torch.testing.assert_close(p[:2], task.goal[:2], atol=1e-5, rtol=0)
    assert abs(p[2].item() - (task.box.top + 0.05)) < 1e-5
    assert R[2, 2].item() < -0.999  # the peg points down


def test_a_diverging_simulation_is_a_penalised_sample_not_a_nan(caplog):
    # A 0.1 s physics step makes the stiff servos unstable: MuJoCo's accelerations blow up.
    unstable = InsertionTask(duration=1.0, timestep=0.1, diverged_reward=-1e5)
    theta = holding(unstable, [2.0, -1.5, 2.0, 1.5, 2.0, -1.5, 2.0]).repeat(2, 1)
    with caplog.at_level("WARNING", logger="vptorch.envs.insertion"):
        rewards = unstable(theta)
    assert torch.isfinite(rewards).all() and torch.all(rewards == -1e5)
    assert "diverged" in caplog.text


def test_seeded_policy_search_on_the_task_reproduces_exactly(task):
    from vptorch import DMPPolicy, PolicySearch, ViaPoint

    prior = DMPPolicy.from_prior(task.dmp, goal_variance=0.5, weight_variance=100.0, y0=task.y0)
    via = [ViaPoint(0.3, task.hole_via_point_configuration(0.05), 1e-3)]

    def run(seed):
        search = PolicySearch(prior, task, samples=60, epsilon=0.5, via_points=via, seed=seed,
                              fit_options={"min_variance": 1e-8})
        search.run(2, progress=False)
        return search.history

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_joint_paths_are_the_simulated_configurations(task):
    rest = torch.tensor(REST, dtype=torch.float64)
    q = task.joint_paths(holding(task, rest))
    assert q.shape == (1, task.num_steps, 7)
    torch.testing.assert_close(q[0, -1], rest, rtol=0, atol=1e-3)  # servos hold the pose
    # The tip sensor agrees with the forward kinematics of the simulated joints.
    tip = task.rollout(holding(task, rest)).tip[0, -1]
    torch.testing.assert_close(task.kinematics.forward(q[0, -1])[0], tip, rtol=0, atol=1e-6)


def test_the_reward_is_the_closest_approach_over_the_whole_episode(task):
    """−(100 min_t ‖tip_t − goal‖)² in cm² over the tip sensor's path: paths that wander
    pass closest mid-episode, not at the end (there the forward kinematics of the
    simulated joints, a step apart from the sensor, puts the closest point too)."""
    rest = torch.tensor(REST, dtype=torch.float64)
    theta = holding(task, rest).repeat(4, 1)
    weights = torch.randn(4, 7, task.dmp.num_basis, dtype=torch.float64,
                          generator=torch.Generator().manual_seed(3))
    theta.view(4, 7, -1)[:, :, 1:] = 300.0 * weights
    distance = (task.rollout(theta).tip - task.goal).norm(dim=-1)  # (4, steps)
    expected = -(100 * distance.min(-1).values) ** 2
    torch.testing.assert_close(task(theta), expected, rtol=1e-12, atol=0)
    fk, _ = task.kinematics.forward(task.joint_paths(theta))
    closest = (fk - task.goal).norm(dim=-1).argmin(-1)
    assert bool((closest < task.num_steps - 10).any())  # somewhere mid-episode
    assert (closest - distance.argmin(-1)).abs().max() <= 2


@needs_rendering
def test_offscreen_rendering_draws_the_scene_and_the_paths(task):
    from vptorch.envs import render_scene

    path = np.stack([np.linspace(0.2, 0.6, 20), np.zeros(20), np.full(20, 0.5)], 1)
    image = render_scene(task.model, REST, [path], colors=[(1, 0, 0, 1)], width=160, height=120,
                         path_width=0.01)
    assert image.shape == (120, 160, 3) and image.dtype == np.uint8
    without = render_scene(task.model, REST, width=160, height=120)
    def red(im):
        return int(((im[..., 0].astype(int) - im[..., 1:].max(-1)) > 100).sum())

    assert red(image) > 20 and red(without) == 0
    with pytest.raises(ValueError, match="qpos"):
        render_scene(task.model, np.zeros(3))


@needs_rendering
def test_rendering_poses_the_arm_and_leaves_the_callers_model_alone():
    """The picture is of the configuration asked for: the arm turned a quarter turn about
    its base joint covers other pixels. The brighter headlight is the picture's own."""
    from vptorch.envs import render_scene
    from vptorch.envs.insertion import build_model

    model = build_model()  # the module's task model may have been rendered before
    ambient = model.vis.headlight.ambient.copy()
    diffuse = model.vis.headlight.diffuse.copy()
    rest = render_scene(model, REST, width=160, height=120)
    turned = np.array(REST)
    turned[0] += np.pi / 2
    other = render_scene(model, turned, width=160, height=120)
    assert np.array_equal(rest, render_scene(model, REST, width=160, height=120))
    moved = np.abs(rest.astype(int) - other.astype(int)).max(-1) > 60
    assert moved.mean() > 0.02  # the arm left some pixels and covered others
    assert np.array_equal(model.vis.headlight.ambient, ambient)
    assert np.array_equal(model.vis.headlight.diffuse, diffuse)


def test_an_empty_batch_gives_empty_rewards_not_a_crash(task):
    """``task(torch.zeros(0, 49))`` killed the interpreter (segmentation fault, rc 139)."""
    rewards = task(torch.zeros(0, task.num_params))
    assert rewards.shape == (0,) and rewards.dtype == torch.get_default_dtype()  # θ's
    assert task.rollout(torch.zeros(0, task.num_params)).tip.shape == (0, task.num_steps, 3)


def test_tasks_without_contexts_refuse_one():
    """A context was ignored without a word (the insertion and obstacle tasks have none)."""
    from vptorch.envs import ObstacleTask

    insertion = InsertionTask(duration=0.2)
    obstacle = ObstacleTask()
    for name, task in (("insertion", insertion), ("obstacle", obstacle)):
        theta = torch.zeros(2, task.dmp.num_params, dtype=torch.float64)
        assert task(theta).shape == (2,)
        with pytest.raises(ValueError, match=f"the {name} task has no contexts"):
            task(theta, torch.ones(2, 2))


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="timestep must be finite and > 0"):
        InsertionTask(timestep=0)
    with pytest.raises(ValueError, match="must not exceed duration"):
        InsertionTask(timestep=2.0)
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        InsertionTask(threads=0)


def test_a_via_point_below_the_lid_is_refused(task):
    """height = -0.5 returned a pose below the floor."""
    with pytest.raises(ValueError, match="height must be finite and >= 0"):
        task.hole_via_point_configuration(-0.5)
