"""The obstacle studio: a teacher steers a mixture (two solutions) by via-points. Its session
and JSON API against a real server, and its page in headless Chromium."""

import json
import shutil
import urllib.error
import urllib.request
from pathlib import Path

import pytest
import torch
from conftest import drag

from vptorch import DMPPolicy, ViaPoint
from vptorch.envs import ObstacleTask
from vptorch.teach import ObstacleTeaching, TeachingError, TeachingSession, serve
from vptorch.teach.obstacle import ORIGIN, PIXELS

RESULTS = Path(__file__).resolve().parents[1] / "results"


@pytest.fixture(scope="module")
def learnt():
    """A session after 10 iterations (the reference log's start): 3 components below the
    disc, 1 above, equal weights."""
    task = ObstacleTeaching()
    session = TeachingSession(task, seed=0, samples=100)
    session.learn(10)
    session.wait()
    return task, session


def upper_point(task, session, lift=20.0):
    """(k, request): a via-point lifting the upper component k's mean where it passes the
    disc, by ``lift`` page pixels."""
    offsets = [float(task.task.offset(c.mean)) for c in session.policy.components]
    k = max(range(len(offsets)), key=offsets.__getitem__)
    state = session.state()
    mean = state["components"][k]["mean"]
    centre_px = (0.5 - ORIGIN[0]) * PIXELS
    i = min(range(len(mean)), key=lambda i: abs(mean[i][0] - centre_px))
    return k, {"time": state["times"][i], "position": [mean[i][0], mean[i][1] - lift],
               "variance": 1.0}


def test_the_page_sees_every_component_and_a_via_point_picks_a_solution_exactly(learnt):
    task, session = learnt
    state = session.state()
    assert [c["weight"] for c in state["components"]] == [0.25] * 4
    sides = [float(task.task.side(c.mean[None])) for c in session.policy.components]
    assert sorted(sides) == [-1.0, -1.0, -1.0, 1.0]
    T = len(state["times"])
    for part in state["components"]:  # page pixels: x right, y down
        assert torch.tensor(part["mean"]).shape == torch.tensor(part["std"]).shape == (T, 2)
    k, request = upper_point(task, session)
    base = session.policy
    session.add_via_point(request)
    try:
        # The exact posterior mixture, in task units: y = 0.6 - py / 400, σ² = 1 px² / 400².
        x = ORIGIN[0] + request["position"][0] / PIXELS
        y = ORIGIN[1] - request["position"][1] / PIXELS
        expected = base.condition([ViaPoint(request["time"], [x, y], 1.0 / PIXELS**2)])
        torch.testing.assert_close(session.policy.logits, expected.logits, rtol=0, atol=0)
        for a, b in zip(session.policy.components, expected.components, strict=True):
            torch.testing.assert_close(a.mean, b.mean, rtol=0, atol=0)
        assert session.policy.weights[k] > 0.99  # the teacher said which one
        assert session.state()["components"][k]["weight"] > 0.99
    finally:
        session.undo()
    assert session.policy is base


def test_the_page_draws_each_components_spread_in_pixels_and_the_heaviest_as_the_mean(
        learnt):
    """Each component's ``std`` against 20,000 of its own paths sampled by the test, in page
    pixels (400 per task unit), within 3 %; ``mean``/``std`` are the heaviest component's."""
    task, session = learnt
    k, request = upper_point(task, session)
    session.add_via_point(request)  # the weight moves to component k (not the first)
    try:
        state = session.state()
        weights = [c["weight"] for c in state["components"]]
        heaviest = max(range(len(weights)), key=weights.__getitem__)
        assert heaviest == k != 0
        assert state["mean"] == state["components"][k]["mean"]
        assert state["std"] == state["components"][k]["std"]
        times = torch.tensor(state["times"])
        generator = torch.Generator().manual_seed(2)
        for part, component in zip(state["components"], session.policy.components,
                                   strict=True):
            paths = task.task.dmp.positions(component.sample((20_000,), generator=generator),
                                            times, task.task.y0)
            sampled = task.to_pixels(paths).std(0)[1:]  # the start is fixed: std 0
            torch.testing.assert_close(torch.tensor(part["std"])[1:], sampled, rtol=0.03,
                                       atol=1e-3)
    finally:
        session.undo()


def test_a_via_point_at_an_uncertain_time_splits_the_mixture_to_its_cap_exactly(learnt):
    task, session = learnt
    k, request = upper_point(task, session, lift=10.0)
    request["time_std"] = 0.05  # "over here, at about this time"
    base = session.policy
    session.add_via_point(request)
    try:
        expected = base.condition(task.models([request]), max_components=8)
        assert session.policy.num_components == 8  # 2 time groups per component
        torch.testing.assert_close(session.policy.logits, expected.logits, rtol=0, atol=0)
        for a, b in zip(session.policy.components, expected.components, strict=True):
            torch.testing.assert_close(a.mean, b.mean, rtol=0, atol=0)
        upper = session.policy.weights[2 * k: 2 * k + 2].sum()
        assert upper > 0.99  # the groups of the component that passes there
        (shown,) = session.state()["via_points"]
        when = base.via_point_time_posterior(task.models([request])[0])
        assert shown["time_posterior"]["mean_time"] == pytest.approx(
            float(when.log_weights.exp() @ when.times), abs=1e-6)
        session.learn(2)
        session.wait()
        assert session.policy.num_components == 8 and session.rewards[-1] > -1.0
    finally:
        session.undo()
        session.undo()
    assert session.policy is base


def test_with_a_fallback_a_point_no_component_explains_asks_for_a_new_solution():
    task = ObstacleTeaching(fallback_weight=0.01)
    assert task.config()["fallback_weight"] == 0.01
    session = TeachingSession(task, seed=0, samples=100)
    session.learn(10)
    session.wait()
    base, times = session.policy, session.state()["times"]
    far = {"time": times[5], "position": [(0.3 - ORIGIN[0]) * PIXELS, (ORIGIN[1] - 0.5) * PIXELS],
           "variance": 1.0}  # high above the disc, early: no component passes near it
    session.add_via_point(far)
    expected = base.condition(task.models([far]), fallback=task.start, fallback_weight=0.01,
                              drop_fallback_below=1e-6)
    assert session.policy.num_components == 5 and session.policy.weights[-1] > 0.99
    torch.testing.assert_close(session.policy.logits, expected.logits, rtol=0, atol=0)
    torch.testing.assert_close(session.policy.components[-1].mean, expected.components[-1].mean,
                               rtol=0, atol=0)
    session.undo()
    k, near = upper_point(task, session, lift=2.0)  # 5 mm: within the component's reach
    session.add_via_point(near)
    assert session.policy.num_components == 4 and session.policy.weights[k] > 0.99


def call(server, path, body):
    request = urllib.request.Request(server.url + path, data=json.dumps(body).encode(),
                                     method="POST")
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


@pytest.mark.parametrize("body, field", [
    ({"time": 0.5, "position": [1e300, 100.0], "variance": 1.0}, "position"),
    ({"time": 0.5, "position": [100.0, 100.0], "variance": 1.0, "time_std": -0.1}, "time_std"),
    ({"time": 0.5, "position": [100.0, 100.0], "variance": 1.0, "time_window": [0.6, 0.2]},
     "time_window"),
    ({"time": 2.0, "position": [100.0, 100.0], "variance": 1.0}, "time"),
    ({"time": 0.5, "position": [100.0], "variance": 1.0}, "position"),
])
def test_a_bad_via_point_is_a_400_naming_it_and_the_mixture_is_kept(body, field):
    session = TeachingSession(ObstacleTeaching(), seed=0, samples=40)
    server = serve(session)
    try:
        before = session.policy
        status, answer = call(server, "/api/via-points", body)
        assert status == 400 and field in answer["error"]
        assert session.policy is before and session.via_points == []
        assert call(server, "/api/via-points", {"time": 0.3, "position": [300.0, 150.0],
                                                "variance": 1.0})[0] == 200
    finally:
        server.stop()


def test_the_obstacle_task_names_bad_settings_and_has_no_contexts():
    with pytest.raises(ValueError, match="components must be an integer >= 1"):
        ObstacleTeaching(components=0)
    with pytest.raises(TypeError, match="gaps must be True or False, got 'yes'"):
        ObstacleTeaching(gaps="yes")
    with pytest.raises(TeachingError, match="no contexts"):
        ObstacleTeaching().sample_contexts(3, torch.Generator())
    with pytest.raises(ValueError, match="num_steps must be an integer >= 2, got 0"):
        ObstacleTask(num_steps=0)
    with pytest.raises(ValueError, match=r"take the correction priors \['policy'\], not "
                                         "'widened'"):
        TeachingSession(ObstacleTeaching(), correction_radius=1.0)


def test_the_gaps_studio_draws_the_wall_and_a_point_in_the_upper_gap_gives_it_the_weight(
        tmp_path):
    """``gaps=True``: the page's first strokes are the wall's three pieces at x = 0.5 (its gaps
    left open), in pixels; a via-point in the upper gap, when the components cross the wall,
    moves the weight to the components above, exactly as the mixture's conditioning; and the
    session's log replays through ``train/teach.py`` to the same weights."""
    import importlib.util
    import sys

    task = ObstacleTeaching(gaps=True)
    assert task.config()["obstacle"] == "gaps" and "radius" not in task.config()
    # Its start is train/multimodal.py --task gaps's prior (the wider exploration).
    spec = importlib.util.spec_from_file_location(
        "multimodal_script", Path(__file__).resolve().parents[1] / "train" / "multimodal.py")
    multimodal = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(multimodal)
    setting = multimodal.task_setting("gaps")
    experiment = DMPPolicy.from_prior(setting["task"].dmp, goal_variance=0.01,
                                      weight_variance=setting["weight_variance"],
                                      y0=setting["task"].y0, goal_mean=[1.0, 0.0])
    torch.testing.assert_close(task.start.scale_tril, experiment.scale_tril, rtol=0, atol=0)
    log = tmp_path / "gaps.jsonl"
    session = TeachingSession(task, seed=0, samples=60, log_path=log)
    state = session.state()
    x = (0.5 - ORIGIN[0]) * PIXELS

    def px(y):
        return (ORIGIN[1] - y) * PIXELS

    pieces = [((x, px(-0.6)), (x, px(-0.12))), ((x, px(-0.08)), (x, px(0.08))),
              ((x, px(0.12)), (x, px(0.6)))]
    for stroke, (start, end) in zip(state["strokes"][:3], pieces, strict=True):
        torch.testing.assert_close(torch.tensor(stroke), torch.tensor([start, end],
                                                                      dtype=torch.float64),
                                   rtol=0, atol=1e-4)
    assert state["target_label"] == "the wall and the goal"
    session.learn(6)
    session.wait()
    sides = [float(task.task.side(c.mean[None])) for c in session.policy.components]
    assert 1.0 in sides and -1.0 in sides  # both solutions before the teacher speaks
    base = session.policy
    request = {"time": 0.13, "position": [x, px(0.1)], "variance": 25.0}
    session.add_via_point(request)
    expected = base.condition(task.models([request]))
    torch.testing.assert_close(session.policy.logits, expected.logits, rtol=0, atol=0)
    upper = sum(w for w, side in zip(session.policy.weights.tolist(), sides, strict=True)
                if side > 0)
    assert upper > 0.99
    session.close()
    spec = importlib.util.spec_from_file_location(
        "teach_script", Path(__file__).resolve().parents[1] / "train" / "teach.py")
    script = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = script
    spec.loader.exec_module(script)
    results = script.main(["obstacle", "--replay", str(log), "--no-plot"])
    # To BLAS's rounding: the log may have been written with another thread count.
    torch.testing.assert_close(torch.tensor(results["methods"]["teacher"]["final_weights"][0]),
                               session.policy.weights, rtol=1e-6, atol=1e-9)
    assert results["figure"]["gaps"] == task.task.gaps and "radius" not in results["figure"]


playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium")


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                    "(apt-get install -y chromium; .ci/run does)")
def test_dragging_one_solution_on_the_page_gives_it_the_weight(learnt):
    task, session = learnt
    server = serve(session)
    try:
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1360, "height": 720})
            page.goto(server.url)
            page.wait_for_function("window.studio && window.studio.redraws > 0")
            assert "Two solutions" in page.inner_text("#hint")
            # The legend says what the colours are (it said "mean path" beside one blue).
            assert page.inner_text("#mean-label") == "component means"
            assert page.inner_text("#target-label") == "the disc and the goal"
            k, request = upper_point(task, session)
            mean = page.evaluate("window.studio.state().components")[k]["mean"]
            index = page.evaluate("window.studio.state().times").index(request["time"])
            start = page.evaluate(f"window.studio.pagePoint({mean[index]})")
            end = page.evaluate(f"window.studio.pagePoint({request['position']})")
            drag(page, start, end)
            page.wait_for_function("window.studio.state().via_points.length === 1")
            weights = [c["weight"] for c in page.evaluate("window.studio.state().components")]
            assert weights[k] > 0.99 and session.policy.weights[k] > 0.99
            (via,) = page.evaluate("window.studio.state().via_points")
            assert via["time"] == request["time"]  # the grabbed component's point's time
            page.screenshot(path=str(RESULTS / "teach_obstacle.png"), full_page=True)  # docs/studio.md
            browser.close()
    finally:
        server.stop(close_session=False)  # the module's session: other tests go on with it
        session.undo()


def test_an_uncertain_time_after_a_near_exact_via_point_is_taken_not_a_400():
    """Each component's merged covariance failed its Cholesky here (the teacher had just
    pinned the same point at 1e-30 px²), and the studio answered 400; now the factor comes
    from the square roots (vptorch.timing), and the point stays pinned in every component."""
    task = ObstacleTeaching()
    session = TeachingSession(task, seed=0, samples=100)
    state = session.state()
    i = len(state["times"]) // 2
    point = {"time": state["times"][i], "position": state["components"][0]["mean"][i]}
    session.add_via_point({**point, "variance": 1e-30})
    session.add_via_point({**point, "variance": 1.0, "time_std": 0.1})
    assert session.policy.num_components == 8  # the studio's cap
    at = torch.tensor([point["time"]], dtype=torch.float64)
    means, covariances = session.policy.component_trajectory_moments(at)
    target = torch.tensor(ORIGIN) + torch.tensor(point["position"]) * torch.tensor(
        [1.0, -1.0]) / PIXELS
    torch.testing.assert_close(means[:, 0], target.expand(8, 2).double(), rtol=0, atol=1e-9)
    assert float(covariances.diagonal(dim1=-2, dim2=-1).max()) < 1e-16
