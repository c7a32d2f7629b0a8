"""The arm's 3-D studio in headless Chromium (Debian's package, Playwright, WebGL through
SwiftShader): the viser scene loads, a mouse drag of the gizmo reaches the server as a new
target, the button gives that via-point to the session. No mock: a real viser server, a
real browser, the real session. As viser's own end-to-end tests (tests/e2e/ in its
repository), it waits for "Connecting..." to go and reads window.__viserMutable."""

import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import free_port

playwright = pytest.importorskip("playwright.sync_api")
viser = pytest.importorskip("viser")
pytest.importorskip("yourdfpy")
CHROMIUM = shutil.which("chromium")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                "(apt-get install -y chromium; .ci/run does)")
RESULTS = Path(__file__).resolve().parents[1] / "results"

# Screen position of points given in a scene node's local frame (viser rotates its root).
PROJECT = """([name, points]) => {
  const m = window.__viserMutable, node = m.nodeRefFromName[name], camera = m.camera;
  node.updateWorldMatrix(true, true);
  camera.updateMatrixWorld();
  const box = document.querySelector('canvas').getBoundingClientRect();
  return points.map(([x, y, z]) => {
    const v = new node.position.constructor(x, y, z);
    node.localToWorld(v);
    v.project(camera);
    return [box.left + (v.x + 1) / 2 * box.width, box.top + (1 - v.y) / 2 * box.height];
  });
}"""
HAS_NODE = """(name) => { const m = window.__viserMutable;
  return !!(m && m.nodeRefFromName && m.nodeRefFromName[name] != null && m.camera); }"""


@pytest.fixture(scope="module")
def studio():
    from vptorch.teach import InsertionTeaching, TeachingSession
    from vptorch.teach.scene import InsertionScene

    session = TeachingSession(InsertionTeaching(threads=1), seed=0, samples=20, epsilon=0.5)
    scene = InsertionScene(session, port=free_port())
    yield session, scene
    scene.stop()
    session.close()


def test_drag_the_gizmo_and_give_the_via_point(studio):
    session, scene = studio
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=[
            "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        page = browser.new_page(viewport={"width": 1280, "height": 960})  # the panel whole
        page.goto(scene.url)
        page.wait_for_function("() => !document.body.innerText.includes('Connecting...')",
                               timeout=60_000)
        page.wait_for_function(HAS_NODE, arg="/policy/tube", timeout=60_000)
        page.wait_for_function(HAS_NODE, arg="/gizmo", timeout=60_000)
        page.wait_for_timeout(1500)
        start = np.asarray(scene.gizmo.position, dtype=float)
        # The prior's tip at t = 0.5 is near the top of the arm's reach, the peg up: pull the
        # gizmo's z arrow (the peg's axis) down, to where the arm can reach.
        axis = viser.transforms.SO3(np.asarray(scene.gizmo.wxyz)).as_matrix()[:, 2]
        (x, y), = page.evaluate(PROJECT, ["/gizmo", [[0.0, 0.0, 0.1]]])
        page.mouse.move(x, y)
        page.mouse.down()
        for k in range(1, 11):
            page.mouse.move(x, y + 8 * k)
        page.mouse.up()
        page.wait_for_timeout(500)
        assert scene.target_position is not None, "the drag did not reach the server"
        moved = scene.target_position - start
        along = float(moved @ axis)
        assert along < -0.05 and np.linalg.norm(moved - along * axis) < 1e-5  # down the arrow
        target = scene.target_position.copy()
        page.get_by_text("Add via-point (position)").click()
        for _ in range(100):  # conditioning runs in viser's callback thread
            if session.via_points:
                break
            page.wait_for_timeout(100)
        assert session.state()["error"] is None  # reachable: no warning
        assert [v["position"] for v in session.via_points] == [
            [round(float(c), 6) for c in target]]
        assert session.via_points[0]["time"] == 0.5
        # The correction-prior menu: a choice reaches the session, undo comes back to it.
        from vptorch.teach.scene import PRIOR_LABELS

        page.locator("input[role=combobox]").and_(
            page.get_by_role("combobox", name="corrections of a learnt policy")).click()
        page.get_by_role("option", name=PRIOR_LABELS["deformed-posterior"]).click()
        for _ in range(100):
            if session.correction_prior == "deformed-posterior":
                break
            page.wait_for_timeout(100)
        assert session.correction_prior == "deformed-posterior"
        # Nothing learnt yet: every prior is the paper's conditioning, the policy stays.
        page.get_by_text("Undo").click()
        for _ in range(100):
            if session.correction_prior == "policy" and \
                    scene.prior_menu.value == PRIOR_LABELS["policy"]:
                break
            page.wait_for_timeout(100)
        assert scene.prior_menu.value == PRIOR_LABELS["policy"]
        assert len(session.via_points) == 1  # the undo took back the switch only
        # Play: the arm moves along MuJoCo's roll-out of the mean, then back to the slider.
        scene.play()
        rollout = scene.teaching.mean_rollout(session.policy).numpy()
        assert np.isfinite(rollout).all() and rollout.shape == (500, 7)
        close = page.locator(".mantine-Notification-closeButton")  # software-WebGL notice
        if close.count():
            close.first.click()
        page.wait_for_timeout(1500)
        RESULTS.mkdir(exist_ok=True)
        page.screenshot(path=str(RESULTS / "teach_insertion.png"))
        browser.close()
    assert (RESULTS / "teach_insertion.png").stat().st_size > 20_000  # not a blank page
