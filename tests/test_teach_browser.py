"""The studio's page in headless Chromium (Debian's package, driven by Playwright): a person's
mouse drags the mean path, clicks learn, and the page answers. No mock: a real server, a real
browser, the real session."""

import shutil
from pathlib import Path

import pytest
import torch
from conftest import drag

from vptorch.teach import LetterTeaching, TeachingSession, serve

playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                "(apt-get install -y chromium; .ci/run does)")
RESULTS = Path(__file__).resolve().parents[1] / "results"


@pytest.fixture(scope="module")
def browser():
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                    args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture
def studio():
    task = LetterTeaching()
    session = TeachingSession(task, seed=0, samples=60)
    server = serve(session)
    yield task, server
    server.stop()


def open_page(browser, server):
    page = browser.new_page(viewport={"width": 1360, "height": 720})
    page.goto(server.url)
    page.wait_for_function("window.studio && window.studio.redraws > 0")
    return page


def distinct_point(mean) -> int:
    """A mean point farther than 1 px from every other (the prior's path bunches up as it
    settles at its goal): the one a person can grab unambiguously."""
    points = torch.tensor(mean)
    distance = torch.cdist(points, points) + torch.eye(len(points)) * 1e9
    return int(distance.min(1).values.argmax())


def test_dragging_the_mean_path_gives_a_via_point_the_mean_then_passes(browser, studio):
    task, server = studio
    page = open_page(browser, server)
    page.fill("#variance", "-2")  # σ_y = 0.01 px²: a firm via-point
    page.dispatch_event("#variance", "input")
    state = page.evaluate("window.studio.state()")
    index = distinct_point(state["mean"])
    grabbed = page.evaluate(f"window.studio.pagePoint(window.studio.state().mean[{index}])")
    target_task = [40.0, 18.0]  # where the teacher wants the pen at that moment (pixels)
    target_page = page.evaluate(f"window.studio.pagePoint({target_task})")
    redraws = page.evaluate("window.studio.redraws")
    drag(page, grabbed, target_page)
    page.wait_for_function(f"window.studio.state().via_points.length === 1 && "
                           f"window.studio.redraws > {redraws}")
    after = page.evaluate("window.studio.state()")
    (via,) = after["via_points"]
    assert via["time"] == state["times"][index]  # the grabbed point's time
    # Dropped where the mouse went up (to the page's pixel resolution, ~0.1 task px).
    assert max(abs(a - b) for a, b in zip(via["position"], target_task, strict=True)) < 0.2
    assert via["variance"] == pytest.approx(0.01)
    # The redrawn mean passes through it.
    mean = after["mean"][index]
    assert max(abs(a - b) for a, b in zip(mean, via["position"], strict=True)) < 0.05
    assert server.session.policy.mean_trajectory(torch.tensor([via["time"]]))[0].tolist() == \
        pytest.approx(via["position"], abs=0.05)
    first = page.evaluate("window.studio.lastRoundTripMs")
    # Undo and drag the same point again: the first drag after the page loads also pays
    # one-time costs (measured once at 337 ms in a full CI run, 28-33 ms on its own).
    page.click("#undo")
    page.wait_for_function("window.studio.state().via_points.length === 0")
    redraws = page.evaluate("window.studio.redraws")
    drag(page, grabbed, target_page)
    page.wait_for_function(f"window.studio.state().via_points.length === 1 && "
                           f"window.studio.redraws > {redraws}")
    second = page.evaluate("window.studio.lastRoundTripMs")
    print(f"mouse-up to redrawn page: {first:.1f} ms, then {second:.1f} ms")
    assert min(first, second) < 250  # measured ~20-40 ms here; generous for a loaded machine
    page.close()


def test_learning_from_the_page_grows_the_reward_plot(browser, studio):
    task, server = studio
    for via in task.letters.via_points(30):
        server.session.add_via_point({"time": via.time, "position": via.position.tolist(),
                                      "variance": 1.0})
    page = open_page(browser, server)
    before = page.evaluate("window.studio.state().rewards.length")
    page.fill("#iterations", "3")
    page.click("#learn")
    page.wait_for_function("window.studio.state().iteration === 3 && "
                           "!window.studio.state().running", timeout=60_000)
    state = page.evaluate("window.studio.state()")
    assert len(state["rewards"]) == before + 3
    assert state["samples_used"] == 180
    assert "iteration 3" in page.inner_text("#reward-text")
    # A correction after learning: drag, then the screenshot a person would look at.
    index = distinct_point(page.evaluate("window.studio.state().mean"))
    grabbed = page.evaluate(f"window.studio.pagePoint(window.studio.state().mean[{index}])")
    drag(page, grabbed, (grabbed[0] + 6, grabbed[1] - 6))
    page.wait_for_function("window.studio.state().via_points.length === 1")
    RESULTS.mkdir(exist_ok=True)
    page.screenshot(path=str(RESULTS / "teach_letters.png"), full_page=True)  # the chart too
    assert (RESULTS / "teach_letters.png").stat().st_size > 20_000
    page.close()


def test_a_bad_request_from_the_page_shows_the_error_and_keeps_the_state(browser, studio):
    task, server = studio
    page = open_page(browser, server)
    page.click("#undo", force=True)  # nothing to undo: the button is disabled, force it
    page.evaluate("fetch('/api/undo', {method: 'POST', body: '{}'})")
    answer = page.evaluate("fetch('/api/undo', {method: 'POST', body: '{}'})"
                           ".then(r => r.json())")
    assert answer["error"] == "nothing to undo"
    page.evaluate("document.getElementById('undo').disabled = false")
    page.click("#undo")
    page.wait_for_function("document.getElementById('error').textContent.length > 0")
    assert "nothing to undo" in page.inner_text("#error")
    assert page.evaluate("window.studio.state().iteration") == 0
    page.close()


def test_the_page_switches_the_correction_prior_and_undo_brings_the_old_one_back(
        browser, studio):
    task, server = studio
    taught = [{"time": v.time, "position": v.position.tolist(), "variance": 1.0}
              for v in task.letters.via_points(30)[::3]]
    for record in taught:
        server.session.add_via_point(record)
    server.session.learn(2)
    server.session.wait()
    learnt = server.session.policy
    page = open_page(browser, server)
    assert page.input_value("#prior") == "policy"
    # The menu's words come from the session (vptorch.corrections.PRIOR_LABELS, as the arm's).
    from vptorch.corrections import PRIOR_LABELS

    assert page.eval_on_selector_all("#prior option", "os => os.map(o => o.textContent)") == \
        list(PRIOR_LABELS.values())
    index = distinct_point(page.evaluate("window.studio.state().mean"))
    grabbed = page.evaluate(f"window.studio.pagePoint(window.studio.state().mean[{index}])")
    drag(page, grabbed, (grabbed[0] + 20, grabbed[1] - 20))
    page.wait_for_function("window.studio.state().via_points.length === 1")
    page.select_option("#prior", "deformed-posterior")
    page.wait_for_function(
        "window.studio.state().correction_prior.prior === 'deformed-posterior'")
    session = server.session
    record = session.log[-2]["request"]  # the dragged via-point, then the prior's switch
    assert session.log[-1] == {"action": "correction_prior",
                               "request": {"prior": "deformed-posterior"}}
    expected = learnt.condition(task.models([record]),
                                deform=task.prior.condition(task.models(taught)),
                                deform_exploration="posterior")
    torch.testing.assert_close(session.policy.covariance_matrix, expected.covariance_matrix,
                               rtol=0, atol=0)
    page.click("#undo")
    page.wait_for_function("window.studio.state().correction_prior.prior === 'policy'")
    assert page.input_value("#prior") == "policy"
    torch.testing.assert_close(session.policy.mean_matrix,
                               learnt.condition(task.models([record])).mean_matrix,
                               rtol=0, atol=0)
    page.close()


ORANGE_PIXELS = """() => {
  const c = document.getElementById("canvas");
  const data = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let n = 0;  // the time posterior's dots (#f08c00); the via-point's red has g < 90
  for (let i = 0; i < data.length; i += 4)
    if (data[i] > 200 && data[i + 1] > 90 && data[i + 1] < 190 && data[i + 2] < 90) n++;
  return n;
}"""


def test_a_via_point_at_an_uncertain_time_shows_when_the_pen_passes_it(browser, studio):
    """29 of the paper's 30 via-points taught, the 13th dragged from the page: at an exact
    time, then unsure when (± 0.05 s). Writes results/teach_letters_uncertain_time.png."""
    from vptorch import ViaPoint

    task, server = studio
    taught = task.letters.via_points(30)
    others = taught[:12] + taught[13:]
    for via in others:
        server.session.add_via_point({"time": via.time, "position": via.position.tolist(),
                                      "variance": 1.0})
    page = open_page(browser, server)
    assert "exact" in page.inner_text("#timing-value")
    word = taught[12]
    state = page.evaluate("window.studio.state()")
    index = min(range(len(state["times"])), key=lambda i: abs(state["times"][i] - word.time))
    grabbed = page.evaluate(f"window.studio.pagePoint(window.studio.state().mean[{index}])")
    target = page.evaluate(f"window.studio.pagePoint({word.position.tolist()})")
    drag(page, grabbed, target)
    page.wait_for_function("window.studio.state().via_points.length === 30")
    exact_orange = page.evaluate(ORANGE_PIXELS)
    page.click("#undo")
    page.wait_for_function("window.studio.state().via_points.length === 29")
    page.fill("#timing", "0.05")
    page.dispatch_event("#timing", "input")
    assert "± 0.05 s" in page.inner_text("#timing-value")
    drag(page, grabbed, target)
    page.wait_for_function("window.studio.state().via_points.length === 30")
    via = page.evaluate("window.studio.state().via_points")[-1]
    assert via["time_std"] == pytest.approx(0.05)
    # The posterior over when is the library's: the policy taught the 29 others, this one.
    given = ViaPoint(via["time"], via["position"], via["variance"], time_std=0.05)
    before = task.prior.condition(others)
    direct = before.via_point_time_posterior(given)
    posterior = via["time_posterior"]
    times, density = torch.tensor(posterior["times"]), torch.tensor(posterior["density"])
    torch.testing.assert_close(times, direct.times, rtol=0, atol=1e-6)
    torch.testing.assert_close(density, direct.density, rtol=0, atol=1e-5)
    assert posterior["mean_time"] == pytest.approx(float(direct.weights @ direct.times),
                                                   abs=1e-6)
    # The session conditioned on all 30 as the library does (to rounding: joint vs in turn).
    torch.testing.assert_close(server.session.policy.mean_matrix,
                               task.prior.condition([*others, given]).mean_matrix,
                               rtol=1e-9, atol=1e-9)
    # And the page draws it: orange dots along the mean path, none for the exact time.
    uncertain_orange = page.evaluate(ORANGE_PIXELS)
    print(f"orange pixels: exact {exact_orange}, uncertain {uncertain_orange}")
    assert exact_orange < 5 < 20 < uncertain_orange, (exact_orange, uncertain_orange)
    # Every time label is readable: none covers a dot or another label (the 0.44 ± 0.05
    # label hid the 0.50 beside it, and 0.77 and the 0.97 above it were drawn on each other).
    boxes = page.evaluate("window.studio.labelBoxes")
    assert len(boxes) == 60  # 30 dots, 30 labels

    def overlap(a, b):
        return (max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
                * max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])))

    hidden = [(i, j) for i in range(30, 60) for j in range(i) if overlap(boxes[i], boxes[j])]
    assert not hidden, hidden
    RESULTS.mkdir(exist_ok=True)
    page.screenshot(path=str(RESULTS / "teach_letters_uncertain_time.png"), full_page=True)
    page.close()
