r"""The 3-D studio for the arm: a viser scene over a :class:`~vptorch.teach.TeachingSession`.

What the teacher sees (``python train/teach.py insertion``): the arm (``models/arm7.urdf``
through ``viser.extras.ViserUrdf``), the box with its hole and the goal; the peg tip's mean
path with its ±2σ tube (from :meth:`~vptorch.kinematics.ArmKinematics.tip_moments`) and a
few sampled tip paths; a time slider that moves a marker along the mean path and poses the
arm there; a transform gizmo that the teacher drags to where the tip should pass at that
time; buttons to add that via-point (position only, or with the gizmo's orientation), undo,
redo, learn N iterations (with progress), pause, reset, and play the mean roll-out (the arm
moving as MuJoCo simulates it); the reward curve.

Every action goes through the session (the same log, replay and JSON API as the letters
studio), so nothing here changes the policy by itself. ``viser`` is the ``teach`` extra
(``pip install -e ".[teach]"``).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser
import yourdfpy
from viser.extras import ViserUrdf

from ..corrections import PRIOR_LABELS
from ..kinematics import model_path
from .insertion import InsertionTeaching
from .session import TeachingSession
from .task import TeachingError

__all__ = ["InsertionScene"]

TUBE_SIDES = 12
PLAY_FPS = 50
SIGMA_CM = (0.01, 50.0)  # the σ field's range


#: The reward chart's ticks: the grid's colour of viser's light theme (Mantine's gray[2]).
_GRID = "#e9ecef"


class InsertionScene:
    """A viser server that draws a session of :class:`~vptorch.teach.InsertionTeaching`.

    Parameters
    ----------
    session : TeachingSession
        Of an :class:`~vptorch.teach.InsertionTeaching` task.
    host, port
        Where viser serves (``port=0`` is not supported by viser: pick a free one).
    poll : float
        Seconds between checks of the session for changes (learning in the background).

    Attributes
    ----------
    target_position, target_wxyz : ndarray or None
        Where the teacher dragged the gizmo (m) and its orientation (w, x, y, z); ``None``
        until a drag, and again after a via-point is added.
    arm_configuration : ndarray (7,) or None
        The joint angles the arm shows: the mean at the slider's time, or a frame of
        :meth:`play`.
    """

    def __init__(self, session: TeachingSession, *, host: str = "127.0.0.1", port: int = 8080,
                 poll: float = 0.25) -> None:
        self.session = session
        self.teaching: InsertionTeaching = session.task  # type: ignore[assignment]
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.target_position: np.ndarray | None = None  # where the teacher put the gizmo
        self.target_wxyz: np.ndarray | None = None
        self.arm_configuration: np.ndarray | None = None  # the joint angles the arm shows
        self.message = ""
        self._drawn: tuple | None = None
        self._lock = threading.Lock()
        # viser's handler threads (buttons, the slider) and the poller all draw; each redraw
        # replaces the same named nodes, and a node that another thread has just replaced
        # cannot be touched, so drawing is serialised (re-entrant: a redraw places the marker).
        self._drawing = threading.RLock()
        self._stop = threading.Event()
        self._build_scene()
        self._build_panel()
        self._redraw(self.session.state())
        self._poller = threading.Thread(target=self._poll, args=(poll,), daemon=True)
        self._poller.start()

    @property
    def url(self) -> str:
        """Where viser serves the 3-D scene (``http://host:port``)."""
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def stop(self) -> None:
        """Stop following the session and shut viser's server down."""
        self._stop.set()
        self._poller.join(5)
        self.server.stop()

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        self.server.initial_camera.position = (1.9, -1.55, 1.35)
        self.server.initial_camera.look_at = (0.3, 0.0, 0.6)
        urdf = yourdfpy.URDF.load(str(model_path("arm7.urdf")))
        self.arm = ViserUrdf(self.server, urdf, root_node_name="/arm",
                             mesh_color_override=(0.75, 0.78, 0.85))
        task = self.teaching.task
        for i, (center, half) in enumerate(task.box.parts()):
            scene.add_box(f"/box/part{i}", color=(178, 128, 76),
                          dimensions=tuple(2 * h for h in half), position=center)
        scene.add_icosphere("/goal", radius=0.012, color=(40, 170, 60),
                            position=tuple(task.goal.tolist()))
        scene.add_grid("/floor", width=2.0, height=2.0, cell_size=0.1)
        self.marker = scene.add_icosphere("/marker", radius=0.014, color=(250, 200, 0))
        self.gizmo = scene.add_transform_controls("/gizmo", scale=0.25, line_width=3.0)

        @self.gizmo.on_update
        def _(event) -> None:
            with self._lock:
                self.target_position = np.asarray(event.target.position, dtype=float)
                self.target_wxyz = np.asarray(event.target.wxyz, dtype=float)
            self.target_text.content = self._target_markdown()

    def _build_panel(self) -> None:
        gui = self.server.gui
        gui.add_markdown("**Teach the arm by via-points** — drag the gizmo to where the peg's "
                         "tip should pass at the chosen time, then add it.")
        self.time_slider = gui.add_slider("time (s)", 0.0, self.teaching.duration, 0.01, 0.5)
        self.variance = gui.add_number("σ (cm)", 1.0, min=SIGMA_CM[0], max=SIGMA_CM[1], step=0.1)
        self.target_text = gui.add_markdown(self._target_markdown())
        add_position = gui.add_button("Add via-point (position)")
        add_pose = gui.add_button("Add via-point (pose)")
        undo, redo, reset = gui.add_button("Undo"), gui.add_button("Redo"), gui.add_button("Reset")
        state = self.session.state()["correction_prior"]
        self.prior_menu = gui.add_dropdown(
            "corrections of a learnt policy", [PRIOR_LABELS[c] for c in state["choices"]],
            initial_value=PRIOR_LABELS[state["prior"]],
            hint="how a via-point conditions the policy once it has learnt "
                 "(vptorch.corrections)")
        self.iterations = gui.add_number("iterations", 10, min=1, max=200, step=1)
        learn, pause = gui.add_button("Learn"), gui.add_button("Pause")
        play = gui.add_button("Play mean roll-out")
        self.status = gui.add_markdown("")
        self.rewards = gui.add_uplot(
            data=(np.zeros(1), np.ones(1)),
            series=(viser.uplot.Series(label="roll-outs"),
                    viser.uplot.Series(label="−reward of the mean (cm²)", stroke="blue",
                                       width=2,  # dots too: iteration 0 is a single point
                                       points=viser.uplot.Series_Points(show=True, size=5))),
            scales={"x": viser.uplot.Scale(time=False, auto=True),
                    "y": viser.uplot.Scale(distr=3, auto=True)},  # log: cm² from 1e4 to 1e-2
            # uPlot's default 50 px cut "10,000" to "0,000": room for six digits and a comma.
            # Given axes, viser draws their ticks dark: as light as its default grid here.
            axes=(viser.uplot.Axis(ticks=viser.uplot.Axis_Ticks(stroke=_GRID),
                                   grid=viser.uplot.Axis_Grid(show=True)),
                  viser.uplot.Axis(ticks=viser.uplot.Axis_Ticks(stroke=_GRID),
                                   grid=viser.uplot.Axis_Grid(show=True), size=72)),
            padding=(12, 24, 0, 0),  # the top and last ticks' labels whole, not cut by the edges
            title="−reward of the mean (cm², log)", aspect=1.4)

        self._slider_time = float(self.time_slider.value)  # the last one drawn

        @self.time_slider.on_update
        def _(_event) -> None:
            t = float(self.time_slider.value)
            if not np.isfinite(t):  # only a hand-made client sends one: viser does not check
                self.message = f"⚠ time must be a number, got {t}"
                # Its callback draws the arm there. (viser types value read-only.)
                self.time_slider.value = self._slider_time  # type: ignore[misc]
                self._redraw(self.session.state())
                return
            self._slider_time = t
            self._place_marker(self.session.state(), move_gizmo=True)

        add_position.on_click(lambda _e: self._act(lambda: self._add(pose=False)))
        add_pose.on_click(lambda _e: self._act(lambda: self._add(pose=True)))
        undo.on_click(lambda _e: self._act(self.session.undo))
        redo.on_click(lambda _e: self._act(self.session.redo))
        reset.on_click(lambda _e: self._act(self.session.reset))
        learn.on_click(lambda _e: self._act(
            lambda: self.session.learn(int(self.iterations.value))))
        pause.on_click(lambda _e: self._act(self.session.pause))
        play.on_click(lambda _e: threading.Thread(target=self.play, daemon=True).start())

        @self.prior_menu.on_update
        def _(_event) -> None:
            name = {label: key for key, label in PRIOR_LABELS.items()}[self.prior_menu.value]
            if name != self.session.correction_prior:  # not the redraw's own echo
                self._act(lambda: self.session.set_correction_prior({"prior": name}))

    # ------------------------------------------------------------------ actions
    def _act(self, action) -> None:
        """Run a session action; a refusal is shown, never raised into viser's thread."""
        try:
            action()
            self.message = ""
        except TeachingError as err:
            self.message = f"⚠ {err}"
        self._redraw(self.session.state())

    def via_point_request(self, *, pose: bool) -> dict:
        """The request the buttons post: the gizmo's target at the slider's time."""
        with self._lock:
            position = self.target_position if self.target_position is not None else \
                np.asarray(self.marker.position, dtype=float)
            wxyz = self.target_wxyz if self.target_wxyz is not None else \
                np.asarray(self.gizmo.wxyz, dtype=float)
        # viser keeps a field's min and max on the page only: a value from a hand-made
        # client arrives unchecked, and σ = −1 would square to a valid variance.
        sigma, (low, high) = float(self.variance.value), SIGMA_CM
        if not low <= sigma <= high:  # also NaN
            raise TeachingError(f"σ (cm) must be in [{low}, {high}], got {sigma}", "variance")
        request = {"time": round(float(self.time_slider.value), 4),
                   "position": [round(float(x), 6) for x in position],
                   "variance": float(sigma / 100.0) ** 2}  # the σ just checked
        if pose:
            norm = float(np.linalg.norm(wxyz))
            if not 0 < norm < np.inf:
                raise TeachingError(f"the gizmo's orientation (w, x, y, z) must be a nonzero "
                                    f"finite quaternion, got {[float(x) for x in wxyz]}",
                                    "orientation")
            request["orientation"] = [float(x) for x in wxyz / norm]
        return request

    def _add(self, *, pose: bool) -> None:
        self.session.add_via_point(self.via_point_request(pose=pose))
        with self._lock:
            self.target_position = self.target_wxyz = None
        self.target_text.content = self._target_markdown()

    def play(self) -> None:
        """Animate the arm along the MuJoCo roll-out of the mean policy, then back to the slider."""
        joints = self.teaching.mean_rollout(self.session.policy).numpy()
        step = max(1, int(round(len(joints) / (self.teaching.duration * PLAY_FPS))))
        for q in joints[::step]:
            self._pose_arm(q)
            time.sleep(1.0 / PLAY_FPS)
        self._place_marker(self.session.state(), move_gizmo=False)

    # ------------------------------------------------------------------ drawing
    def _poll(self, interval: float) -> None:
        while not self._stop.wait(interval):
            try:
                state = self.session.state()
                if _drawn_key(state) != self._drawn:
                    self._redraw(state)
            except Exception as err:  # noqa: BLE001 - a failed redraw must not end polling
                self.message = f"⚠ redraw failed: {type(err).__name__}: {err}"

    def _redraw(self, state: dict) -> None:
        with self._drawing:
            self._draw(state)

    def _draw(self, state: dict) -> None:
        scene = self.server.scene
        mean = np.asarray(state["tip_mean"])
        std = np.asarray(state["tip_std"])
        scene.add_spline_catmull_rom("/policy/mean", mean, color=(30, 80, 220),
                                     thickness=0.006)
        vertices, faces = tube(mean, 2 * std)
        scene.add_mesh_simple("/policy/tube", vertices, faces, color=(90, 140, 255),
                              opacity=0.25, side="double", cast_shadow=False)
        segments = np.concatenate([np.stack([s[:-1], s[1:]], 1)
                                   for s in np.asarray(state["tip_samples"])])
        scene.add_line_segments("/policy/samples", segments, colors=(150, 150, 150),
                                thickness=0.002)
        scene.remove_by_name("/via")
        for i, via in enumerate(state["via_points"]):
            scene.add_icosphere(f"/via/{i}", radius=0.015, color=(220, 40, 40),
                                position=tuple(via["position"]))
        self._place_marker(state, move_gizmo=self.target_position is None)
        done = state["learning"]
        lines = [f"iteration **{state['iteration']}**, {state['samples_used']} roll-outs",
                 f"reward of the mean: **{state['rewards'][-1]:.4g}** cm²"]
        if done is not None:
            lines.append(f"learning: {done['done']} / {done['requested']}")
        if state["error"] or self.message:
            lines.append(self.message or f"⚠ {state['error']}")
        self.status.content = "  \n".join(lines)
        prior = PRIOR_LABELS[state["correction_prior"]["prior"]]
        if self.prior_menu.value != prior:  # undo, redo or the API changed it
            self.prior_menu.value = prior  # type: ignore[misc]  # viser types it read-only
        self.rewards.data = (np.asarray(state["reward_samples"], dtype=float),
                             np.maximum(-np.asarray(state["rewards"], dtype=float), 1e-6))
        self._drawn = _drawn_key(state)

    def _place_marker(self, state: dict, *, move_gizmo: bool) -> None:
        """The marker and the arm at the slider's time (linear between display times)."""
        with self._drawing:
            self._place(state, move_gizmo=move_gizmo)

    def _place(self, state: dict, *, move_gizmo: bool) -> None:
        times = np.asarray(state["times"])
        t = float(self.time_slider.value)
        mean = np.asarray(state["tip_mean"])
        joints = np.asarray(state["joints"])
        point = np.array([np.interp(t, times, mean[:, k]) for k in range(3)])
        q = np.array([np.interp(t, times, joints[:, k]) for k in range(joints.shape[1])])
        self.marker.position = tuple(point)
        self._pose_arm(q)
        if move_gizmo:
            _, R = self.teaching.kinematics.forward(q)
            self.gizmo.position = tuple(point)
            self.gizmo.wxyz = tuple(viser.transforms.SO3.from_matrix(R.numpy()).wxyz)

    def _pose_arm(self, q: np.ndarray) -> None:
        self.arm_configuration = np.asarray(q, dtype=float)
        self.arm.update_cfg(self.arm_configuration)

    def _target_markdown(self) -> str:
        if self.target_position is None:
            return "target: the marker (drag the gizmo to move it)"
        x, y, z = self.target_position
        return f"target: ({x:.3f}, {y:.3f}, {z:.3f}) m"


def _drawn_key(state: dict) -> tuple:
    """What changes the picture: redraw when it differs from the last drawn state's."""
    return (state["iteration"], len(state["via_points"]), len(state["rewards"]),
            state["running"], state["can_undo"], state["can_redo"],
            state["correction_prior"]["prior"])


def tube(centers: np.ndarray, radii: np.ndarray, sides: int = TUBE_SIDES):
    """A tube mesh (vertices (T·sides, 3), faces) around a path with per-axis radii (T, 3).

    Each ring lies in the plane normal to the path; its radius along a direction u is
    ‖radii ⊙ u‖: for radii 2σ per axis, twice the std of the tip's projection on u (the
    support function of the ±2σ ellipsoid), so a ±2σ tube of the tip.
    """
    centers = np.asarray(centers, dtype=float)
    tangent = np.gradient(centers, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True).clip(1e-12)
    helper = np.where(np.abs(tangent[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(tangent, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True).clip(1e-12)
    v = np.cross(tangent, u)
    angles = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    directions = (np.cos(angles)[None, :, None] * u[:, None] +
                  np.sin(angles)[None, :, None] * v[:, None])  # (T, sides, 3)
    extent = np.linalg.norm(directions * radii[:, None, :], axis=-1, keepdims=True)
    vertices = centers[:, None] + directions * extent.clip(1e-4)
    T = len(centers)
    i, j = np.meshgrid(np.arange(T - 1), np.arange(sides), indexing="ij")
    a, b = i * sides + j, i * sides + (j + 1) % sides
    c, d = a + sides, b + sides
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([b, d, c], -1)]).reshape(-1, 3)
    return vertices.reshape(-1, 3).astype(np.float32), faces.astype(np.uint32)
