"""The arm's teaching session: Cartesian via-points through the JSON API, bad input refused
with the state unchanged, a log that replays exactly, and the replay script's figures.
No mock: the real session, the real server, MuJoCo's roll-outs."""

import json
import math
import urllib.error
import urllib.request
import warnings

import mujoco
import numpy as np
import pytest
import torch
from conftest import free_port

from vptorch.envs.insertion import build_model
from vptorch.teach import InsertionTeaching, TeachingSession, serve

ABOVE_HOLE = [0.55, 0.0, 0.33]


@pytest.fixture(scope="module")
def task():
    return InsertionTeaching(threads=1)


@pytest.fixture
def studio(task):
    session = TeachingSession(task, seed=0, samples=20, epsilon=0.5,
                              fit_options={"min_variance": 1e-8})
    server = serve(session)
    yield session, server
    server.stop()


def call(server, path, body=None):
    data = None if body is None else (body if isinstance(body, bytes) else
                                      json.dumps(body).encode())
    request = urllib.request.Request(server.url + path, data=data,
                                     method="GET" if data is None else "POST")
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_the_arm_studio_checks_its_display_settings():
    """As the letters' and the obstacle's (tests/test_teach.py): -1 samples went through."""
    with pytest.raises(ValueError, match="display_samples must be an integer >= 0, got -1"):
        InsertionTeaching(threads=1, display_samples=-1)


def test_cartesian_via_point_moves_the_tip_there_as_mujoco_measures(studio):
    session, server = studio
    status, state = call(server, "/api/via-points",
                         {"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-6,
                          "orientation": [0.0, 1.0, 0.0, 0.0]})
    assert status == 200 and state["error"] is None
    assert len(state["tip_mean"]) == len(state["times"]) and len(state["tip_mean"][0]) == 3
    assert len(state["tip_std"][0]) == 3
    model = build_model()
    data = mujoco.MjData(model)
    data.qpos[:] = session.policy.mean_trajectory(torch.tensor([0.5]))[0].numpy()
    mujoco.mj_kinematics(model, data)
    assert np.linalg.norm(data.site("tip").xpos - ABOVE_HOLE) < 5e-3
    # The peg points down there: the tool's z axis is -z.
    assert data.site("tip").xmat.reshape(3, 3)[2, 2] < -0.99
    # The tube narrows at the via-point: the tip's std at t = 0.5 is ~σ = 1 mm.
    i = int(np.argmin(np.abs(np.asarray(state["times"]) - 0.5)))
    assert max(state["tip_std"][i]) < 0.01


@pytest.mark.parametrize("body, field", [
    ({"time": 0.5, "position": [0.5, 0.0], "variance": 1e-4}, "position"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": -1.0}, "variance"),
    ({"time": 1.5, "position": ABOVE_HOLE, "variance": 1e-4}, "time"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "orientation": [1, 1, 0, 0]},
     "orientation"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "orientation": [1, 0, 0]},
     "orientation"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "orientation": "down"},
     "orientation"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "orientation_variance": 1e-2},
     "orientation_variance"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "orientation": [0, 1, 0, 0],
      "orientation_variance": 0}, "orientation_variance"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "dofs": [0, 1, 2]}, "dofs"),
    ({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4, "colour": "red"}, "colour"),
    ({"time": 0.5, "position": [0.5, float("nan"), 0.3], "variance": 1e-4}, "body"),
])
def test_bad_via_points_answer_400_and_keep_the_state(studio, body, field):
    session, server = studio
    call(server, "/api/via-points", {"time": 0.4, "position": ABOVE_HOLE, "variance": 1e-4})
    before = json.dumps(call(server, "/api/state")[1], sort_keys=True)
    raw = json.dumps(body, allow_nan=True).encode()
    status, answer = call(server, "/api/via-points", raw)
    assert status == 400 and answer["field"] == field, answer
    assert json.dumps(call(server, "/api/state")[1], sort_keys=True) == before


def test_unreachable_point_is_said_on_the_page_never_nan(studio):
    session, server = studio
    status, state = call(server, "/api/via-points",
                         {"time": 0.5, "position": [3.0, 0.0, 0.5], "variance": 1e-6})
    assert status == 200
    assert "out of the arm's reach" in state["error"]
    assert np.isfinite(np.asarray(state["tip_mean"])).all()
    assert np.isfinite(np.asarray(state["tip_std"])).all()


def test_session_replays_exactly(task, tmp_path):
    log = tmp_path / "session.jsonl"
    session = TeachingSession(task, seed=3, samples=20, epsilon=0.5, log_path=log,
                              fit_options={"min_variance": 1e-8})
    session.add_via_point({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-3,
                           "orientation": [0.0, 1.0, 0.0, 0.0]})
    session.learn(2)
    session.wait()
    session.add_via_point({"time": 0.8, "position": [0.55, 0.0, 0.27], "variance": 1e-3})
    session.learn(1)
    session.wait()
    session.close()
    replayed = TeachingSession.replay(task, TeachingSession.read_log(log))
    assert replayed.rewards == session.rewards
    torch.testing.assert_close(replayed.policy.mean_matrix, session.policy.mean_matrix,
                               rtol=0, atol=0)


def test_the_pictures_sampled_tip_paths_are_the_policys_samples(task):
    """The grey paths are tips of joint paths drawn from the policy (seeded), through the
    arm's kinematics: for the prior, MuJoCo's tips of the same draws, spread about the mean."""
    from vptorch.teach.insertion import DISPLAY_SEED

    picture = task.picture(task.prior)
    samples = np.asarray(picture["tip_samples"])  # (S, T, 3)
    joints = task.prior.sample_trajectories(task.times, (samples.shape[0],),
                                            generator=torch.Generator().manual_seed(
                                                DISPLAY_SEED))
    model = build_model()
    data = mujoco.MjData(model)
    for s, path in enumerate(joints.numpy()):
        for t in (0, len(path) // 2, len(path) - 1):
            data.qpos[:] = path[t]
            mujoco.mj_kinematics(model, data)
            np.testing.assert_allclose(samples[s, t], data.site("tip").xpos, atol=1e-5)
    spread = np.abs(samples - np.asarray(picture["tip_mean"])).max()
    assert spread > 0.01  # samples, not copies of the mean


def test_an_orientation_is_stored_normalised(task):
    """A quaternion within 1e-3 of unit norm is accepted, and logged divided by its norm."""
    fields = task.check_via_point_fields({"orientation": [1.0005, 0.0, 0.0, 0.0]})
    assert fields["orientation"] == [1.0, 0.0, 0.0, 0.0]
    q = [0.5, 0.5, 0.5, 0.5004]
    norm = float(np.linalg.norm(q))
    assert task.check_via_point_fields({"orientation": q})["orientation"] == [
        x / norm for x in q]


def test_the_tube_is_the_tips_standard_deviation(task):
    """``tip_std`` (linearised) against 20,000 tip paths of a narrow policy sampled by the
    test through MuJoCo's kinematics: the tube's radius within 3 %."""
    narrow = task.prior.with_parameters(task.prior.mean_matrix, task.prior.scale_tril * 0.01)
    picture = task.picture(narrow)
    times = torch.tensor(picture["times"])
    joints = narrow.sample_trajectories(times, (20_000,),
                                        generator=torch.Generator().manual_seed(3))
    model = build_model()
    data = mujoco.MjData(model)
    step = 10  # every tenth drawn time
    tips = np.empty((joints.shape[0], len(range(0, len(times), step)), 3))
    for n, path in enumerate(joints[:, ::step].numpy()):
        for i, q in enumerate(path):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            tips[n, i] = data.site("tip").xpos
    # The tube's radius, √(Σ σ_i²): the axes along which J moves the tip dominate it (along
    # the others the linearisation's std is small, and second-order terms show).
    drawn = np.linalg.norm(np.array(picture["tip_std"])[::step], axis=-1)
    sampled = np.linalg.norm(tips.std(0), axis=-1)
    np.testing.assert_allclose(drawn[1:], sampled[1:], rtol=0.03)


def test_tube_rings_lie_around_the_path_at_the_given_radii():
    pytest.importorskip("viser")
    from vptorch.teach.scene import tube

    t = np.linspace(0, 1, 20)
    centers = np.stack([t, np.sin(3 * t), 0.5 * t**2], -1)
    radii = np.full((20, 3), 0.05)  # isotropic: every ring a circle of radius 0.05
    vertices, faces = tube(centers, radii, sides=12)
    rings = vertices.reshape(20, 12, 3) - centers[:, None]
    # float32 vertices (viser sends them so): ~1e-7 m of rounding
    np.testing.assert_allclose(np.linalg.norm(rings, axis=-1), 0.05, rtol=0, atol=1e-6)
    tangent = np.gradient(centers, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("tsk,tk->ts", rings, tangent), 0, atol=1e-6)
    assert faces.shape == (2 * 19 * 12, 3) and faces.max() == 20 * 12 - 1
    # Anisotropic radii r: along each ring direction u the distance is ‖r ⊙ u‖, the spread
    # of a Gaussian with per-axis std r projected on u (the ellipsoid's support function).
    r = np.array([0.01, 0.02, 0.04])
    vertices, _ = tube(centers, np.tile(r, (20, 1)), sides=12)
    offsets = vertices.reshape(20, 12, 3) - centers[:, None]
    distance = np.linalg.norm(offsets, axis=-1)
    u = offsets / distance[..., None]
    np.testing.assert_allclose(distance, np.linalg.norm(u * r, axis=-1), rtol=0, atol=1e-6)


def test_box_parts_leave_the_hole_open_and_close_the_lid():
    from vptorch.envs.insertion import BoxGeometry

    box = BoxGeometry()

    def inside(point):
        return any(all(abs(p - c) <= h for p, c, h in zip(point, center, half, strict=True))
                   for center, half in box.parts())

    cx, cy = box.center
    lid_z = box.top - box.lid / 2
    assert not inside((cx, cy, lid_z))  # the hole
    assert not inside((cx + 0.9 * box.hole, cy - 0.9 * box.hole, lid_z))
    assert inside((cx + 1.5 * box.hole, cy, lid_z))  # lid beside the hole
    assert inside((cx, cy + box.half_size[1] - 0.01, lid_z))
    assert not inside((cx, cy, box.top - box.lid - 0.01))  # the box's inside is empty
    assert inside((cx + box.half_size[0] - 0.01, cy, 0.1))  # a wall


def test_the_scene_redraws_from_several_threads_at_once():
    """A button's redraw (viser's handler thread) and the poller's may run together; each
    replaces the same named nodes, and viser refuses to touch a node another thread just
    removed: redraws are serialised."""
    pytest.importorskip("viser")
    pytest.importorskip("yourdfpy")
    import threading

    from vptorch.teach.scene import InsertionScene

    session = TeachingSession(InsertionTeaching(threads=1), seed=0, samples=10, epsilon=0.5)
    scene = InsertionScene(session, port=free_port(), poll=0.01)
    errors = []
    state = session.state()

    def redraw_many():
        for _ in range(100):
            try:
                scene._redraw(state)
            except Exception as err:  # noqa: BLE001 - any failure is the finding
                errors.append(err)

    try:
        threads = [threading.Thread(target=redraw_many) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert errors == []
        assert scene._poller.is_alive()
    finally:
        scene.stop()
        session.close()


@pytest.fixture
def scene(task):
    """A real viser scene over a fresh session, polling every 20 ms."""
    pytest.importorskip("viser")
    pytest.importorskip("yourdfpy")
    from vptorch.teach.scene import InsertionScene

    session = TeachingSession(task, seed=0, samples=10, epsilon=0.5)
    scene = InsertionScene(session, port=free_port(), poll=0.02)
    yield scene
    scene.stop()
    session.close()


def wait_for(condition, seconds=5.0):
    import time

    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return condition()


def test_the_scenes_request_is_the_gizmos_target_in_metres_at_the_sliders_time(scene):
    """σ is typed in cm: the request's variance is (σ / 100)² m²; the position is the
    gizmo's target, the orientation its unit quaternion."""
    scene.variance.value = 2.0
    scene.time_slider.value = 0.3
    scene.target_position = np.array([0.5, -0.1, 0.4])
    scene.target_wxyz = np.array([2.0, 0.0, 0.0, 0.0])  # normalised in the request
    request = scene.via_point_request(pose=True)
    assert request["time"] == 0.3 and request["position"] == [0.5, -0.1, 0.4]
    assert request["variance"] == pytest.approx(4e-4, rel=1e-12)
    assert request["orientation"] == [1.0, 0.0, 0.0, 0.0]
    assert "orientation" not in scene.via_point_request(pose=False)


@pytest.mark.parametrize("sigma", [-1.0, 0.0, 1e-300, 1e300, math.inf, math.nan])
def test_a_sigma_outside_the_fields_range_is_said_and_adds_nothing(scene, sigma):
    """viser keeps the σ field's [0.01, 50] cm on the page only, so a hand-made client's
    value reaches the server as it is: σ = −1 squared to a valid variance and was taken,
    1e300 raised OverflowError into viser's thread, 1e-300 was refused as "variance 0.0"."""
    scene.variance.value = sigma
    try:
        scene._act(lambda: scene._add(pose=False))
        assert scene.session.via_points == []
        assert scene.message == f"⚠ σ (cm) must be in [0.01, 50.0], got {sigma}"
        assert scene.message in scene.status.content
    finally:
        scene.variance.value = 1.0


def test_a_zero_orientation_is_said_and_a_nan_time_puts_the_slider_back(scene):
    """A quaternion of norm 0 gave "orientation must be finite, got nan" (a NaN from the
    division); a NaN time from a client made the slider's callback raise inside viser."""
    scene.target_position = np.array([0.5, -0.1, 0.4])
    scene.target_wxyz = np.zeros(4)
    scene._act(lambda: scene._add(pose=True))
    assert scene.session.via_points == []
    assert scene.message.startswith("⚠ the gizmo's orientation (w, x, y, z) must be a "
                                    "nonzero finite quaternion, got [0.0, 0.0, 0.0, 0.0]")
    scene.target_position = scene.target_wxyz = None
    before = scene.arm_configuration.copy()
    scene.time_slider.value = math.nan
    assert scene.time_slider.value == 0.5  # the last time drawn
    assert scene.message == "⚠ time must be a number, got nan"
    assert scene.message in scene.status.content
    np.testing.assert_array_equal(scene.arm_configuration, before)


def test_a_correction_prior_set_through_the_api_reaches_the_menu(scene):
    """Only the prior changes between the two switches (can_undo is already on): the
    poller still redraws, and the menu follows."""
    from vptorch.corrections import PRIOR_LABELS

    session = scene.session
    first, second = [c for c in session.state()["correction_prior"]["choices"]
                     if c != "policy"][:2]
    session.set_correction_prior({"prior": first})
    assert wait_for(lambda: scene.prior_menu.value == PRIOR_LABELS[first])
    session.set_correction_prior({"prior": second})
    assert wait_for(lambda: scene.prior_menu.value == PRIOR_LABELS[second])


def test_play_ends_with_the_arm_back_at_the_sliders_time(scene):
    """After the roll-out's animation the arm shows the mean policy's joints at the
    slider's time again: the policy's own mean trajectory there, to the scene's linear
    interpolation between its 60 display times (~1e-4 rad)."""
    t = float(scene.time_slider.value)  # 0.5, where the scene opens
    expected = scene.session.policy.mean_trajectory(torch.tensor([t]))[0].numpy()
    assert wait_for(lambda: scene.arm_configuration is not None and np.allclose(
        scene.arm_configuration, expected, atol=1e-3))
    scene.play()
    np.testing.assert_allclose(scene.arm_configuration, expected, atol=1e-3)
    final = scene.teaching.mean_rollout(scene.session.policy).numpy()[-1]
    assert np.abs(final - expected).max() > 0.01  # the animation ends elsewhere


def test_a_correction_of_the_learnt_arm_goes_through_each_prior(studio, task):
    """Teach over the hole, learn, correct 5 cm aside (σ = 1 mm): each prior the menu offers
    conditions the correction as the policy's own correction priors do (Cartesian
    via-points enter them linearised at the mean), the deformation's posterior reaches it
    as MuJoCo measures, and undo brings the paper's conditioning back."""
    session, server = studio
    taught = {"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4}
    correction = {"time": 0.7, "position": [0.55, 0.04, 0.30], "variance": 1e-6}
    assert call(server, "/api/via-points", taught)[0] == 200
    session.learn(2)
    session.wait()
    learnt = session.policy
    with warnings.catch_warnings():
        # Every prior's iterated conditioning converges (the narrow learnt Σ holds the
        # paper's, the widened and the kept-Σ ones 3 mm short; the deformation's posterior
        # reaches the point): no warning.
        warnings.simplefilter("error", RuntimeWarning)
        status, state = call(server, "/api/via-points", correction)
        assert status == 200
        assert state["correction_prior"]["choices"] == ["policy", "widened", "deformed",
                                                        "deformed-posterior"]
        paper = session.policy
        models = task.models([correction])
        deform = task.prior.condition(task.models([taught]))
        expected = {"widened": learnt.condition(models, widen=1.0),
                    "deformed": learnt.condition(models, deform=deform),
                    "deformed-posterior": learnt.condition(models, deform=deform,
                                                           deform_exploration="posterior")}
        for name, policy in expected.items():
            status, state = call(server, "/api/correction-prior", {"prior": name})
            assert status == 200 and state["correction_prior"]["prior"] == name, state
            torch.testing.assert_close(session.policy.mean_matrix, policy.mean_matrix,
                                       rtol=0, atol=0)
    model = build_model()
    data = mujoco.MjData(model)
    data.qpos[:] = session.policy.mean_trajectory(torch.tensor([0.7]))[0].numpy()
    mujoco.mj_kinematics(model, data)
    assert np.linalg.norm(data.site("tip").xpos - correction["position"]) < 2e-3
    for _ in expected:
        session.undo()
    assert session.correction_prior == "policy"
    torch.testing.assert_close(session.policy.mean_matrix, paper.mean_matrix, rtol=0, atol=0)


def test_the_paper_conditioning_of_a_learnt_arm_reaches_the_posterior_mode(task):
    """A correction 5 cm aside at σ = 1 mm of a narrow learnt policy: the iterated
    conditioning converges to the mode of the posterior's density f, which an independent
    optimiser (SciPy's L-BFGS on f computed with MuJoCo's kinematics) finds too. Until this
    was fixed, it stopped at f = 137 against the mode's 45, 1.6 cm from the point."""
    from scipy.optimize import minimize

    session = TeachingSession(task, seed=0, samples=20, epsilon=0.5,
                              fit_options={"min_variance": 1e-8})
    session.add_via_point({"time": 0.5, "position": ABOVE_HOLE, "variance": 1e-4})
    session.learn(2)
    session.wait()
    learnt = session.policy
    target, variance, time = np.array([0.55, 0.04, 0.30]), 1e-6, 0.7
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # converged: no warning
        posterior = learnt.condition(task.models([{"time": time, "position": target.tolist(),
                                                   "variance": variance}]))
    model = build_model()
    data = mujoco.MjData(model)
    mean, L = learnt.loc.detach().numpy(), learnt.scale_tril.detach().numpy()
    row = learnt.dmp.linear_map(torch.tensor([time]), learnt.y0)  # q(t) = M θ + c
    M, c = row[0][0].numpy(), row[1][0].numpy()

    def f(u):
        theta = mean + L @ u
        data.qpos[:] = M @ theta + c
        mujoco.mj_kinematics(model, data)
        miss = data.site("tip").xpos - target
        return 0.5 * (u @ u + miss @ miss / variance)

    best = minimize(f, np.zeros_like(mean), method="L-BFGS-B",
                    options={"maxiter": 20_000, "maxfun": 500_000})
    ours = np.linalg.solve(L, posterior.loc.detach().numpy() - mean)
    assert f(ours) == pytest.approx(best.fun, rel=1e-6)
    assert best.fun < 50  # the mode, not the old stall at 137
    data.qpos[:] = M @ posterior.loc.detach().numpy() + c
    mujoco.mj_kinematics(model, data)
    assert np.linalg.norm(data.site("tip").xpos - target) < 5e-3
