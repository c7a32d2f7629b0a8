"""The teaching studio's session and JSON API, against a real server on a free port."""

import json
import math
import re
import time
import urllib.error
import urllib.request
import warnings

import numpy as np
import pytest
import torch

import vptorch
from vptorch import ViaPoint
from vptorch.corrections import PRIOR_LABELS
from vptorch.teach import LetterTeaching, TeachingError, TeachingSession, serve


@pytest.fixture(scope="module")
def task():
    return LetterTeaching()


@pytest.fixture
def studio(task):
    session = TeachingSession(task, seed=3, samples=40)
    server = serve(session)
    yield server
    server.stop()


def call(server, path, body=None, raw=None):
    """(status, JSON) of GET (no body) or POST (``body`` as JSON, or ``raw`` bytes)."""
    data = raw if raw is not None else (None if body is None else json.dumps(body).encode())
    if data is None and path != "/api/state" and path != "/api/log":
        data = b""
    request = urllib.request.Request(server.url + path, data=data, method="GET" if data is
                                     None else "POST")
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def raw_state(server) -> bytes:
    with urllib.request.urlopen(server.url + "/api/state", timeout=60) as response:
        return response.read()


def word_point(task, count=10, index=3):
    via = task.letters.via_points(count)[index]
    return {"time": via.time, "position": via.position.tolist(), "variance": 1.0}


def test_state_has_the_documented_fields(studio, task):
    status, state = call(studio, "/api/state")
    assert status == 200
    for key in ("task", "duration", "times", "mean", "std", "samples", "via_points",
                "iteration", "running", "rewards", "samples_used", "strokes", "canvas"):
        assert key in state
    assert state["task"] == "letters" and state["duration"] == 1.0
    T = len(state["times"])
    assert np.array(state["mean"]).shape == (T, 2) and np.array(state["std"]).shape == (T, 2)
    assert np.array(state["samples"]).shape[1:] == (T, 2)
    assert state["iteration"] == 0 and state["running"] is False and len(state["rewards"]) == 1


def test_a_via_point_through_the_api_equals_conditioning_directly(studio, task):
    first, second = word_point(task, index=2), word_point(task, index=6)
    for body in (first, second):
        status, state = call(studio, "/api/via-points", body)
        assert status == 200
    direct = task.prior.condition([ViaPoint(b["time"], b["position"], b["variance"])
                                   for b in (first, second)])
    policy = studio.session.policy
    torch.testing.assert_close(policy.mean_matrix, direct.mean_matrix, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(policy.covariance_matrix, direct.covariance_matrix, rtol=1e-12,
                               atol=1e-12)
    # What the page draws is the same policy's mean (rounded to 1e-4 px).
    mean = direct.mean_trajectory(torch.tensor(state["times"], dtype=torch.float64))
    np.testing.assert_allclose(state["mean"], mean.numpy(), atol=6e-5)
    assert [v["time"] for v in state["via_points"]] == [first["time"], second["time"]]


def test_undo_redo_and_reset_restore_policies_exactly(studio, task):
    session = studio.session
    prior = session.policy
    call(studio, "/api/via-points", word_point(task, index=1))
    one = session.policy
    call(studio, "/api/via-points", word_point(task, index=5))
    assert call(studio, "/api/undo", {})[0] == 200
    assert session.policy is one  # the very policy, not a recomputation
    assert call(studio, "/api/undo", {})[0] == 200
    assert session.policy is prior
    status, state = call(studio, "/api/redo", {})
    assert status == 200 and session.policy is one and len(state["via_points"]) == 1
    status, state = call(studio, "/api/reset", {})
    assert status == 200 and state["via_points"] == [] and session.policy is task.prior
    assert call(studio, "/api/undo", {})[0] == 200 and session.policy is one
    # A new action after an undo starts a new branch: the undone one cannot come back.
    call(studio, "/api/undo", {})
    call(studio, "/api/via-points", word_point(task, index=7))
    status, answer = call(studio, "/api/redo", {})
    assert status == 400 and answer["field"] == "redo" and not call(studio, "/api/state")[1][
        "can_redo"]


def via_body(**fields) -> bytes:
    """A valid via-point request's JSON with ``fields`` changed."""
    return json.dumps({"time": 0.5, "position": [1, 2], "variance": 1, **fields}).encode()


BAD_REQUESTS = [
    ("/api/via-points", b"{not json", "body"),
    ("/api/via-points", b"[1, 2]", "body"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2]}', "variance"),
    ("/api/via-points", b'{"position": [1, 2], "variance": 1}', "time"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2], "variance": 1, "colour": 3}',
     "colour"),
    ("/api/via-points", b'{"time": NaN, "position": [1, 2], "variance": 1}', "body"),
    ("/api/via-points", b'{"time": 0.5, "position": [Infinity, 2], "variance": 1}', "body"),
    ("/api/via-points", b'{"time": 1e999, "position": [1, 2], "variance": 1}', "time"),
    ("/api/via-points", b'{"time": 1.5, "position": [1, 2], "variance": 1}', "time"),
    ("/api/via-points", b'{"time": -0.1, "position": [1, 2], "variance": 1}', "time"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2], "variance": 0}', "variance"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2], "variance": -1}', "variance"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2, 3], "variance": 1}', "position"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, "a"], "variance": 1}', "position"),
    ("/api/via-points", b'{"time": "0.5", "position": [1, 2], "variance": 1}', "time"),
    ("/api/via-points", b'{"time": 0.5, "position": [1], "variance": 1, "dofs": [2]}', "dofs"),
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2], "variance": 1, "context": '
                        b'{"rotation": 0, "scale_x": 1, "scale_y": 1}}', "context"),
    *(("/api/via-points", via_body(**extra), field) for extra, field in (
        ({"time_std": 0}, "time_std"), ({"time_std": "a"}, "time_std"),
        ({"time_std": 5}, "time_std"), ({"time_window": [0.6, 0.2]}, "time_window"),
        ({"time_window": 0.2}, "time_window"), ({"time_window": [0.4, 0.4]}, "time_window"),
        ({"time_std": 0.1, "time_window": [0.2, 0.6]}, "time_window"),
        ({"position": [1e300, 2]}, "position"), ({"position": [1, -1e10]}, "position"),
        ({"position": [1e10], "dofs": [1]}, "position"),
        ({"variance": 10**400}, "variance"), ({"time": -(10**400)}, "time"))),
    ("/api/via-points", b"[" * 100_000, "body"),  # nested beyond Python's recursion limit
    ("/api/undo", b"", "undo"),
    ("/api/redo", b"", "redo"),
    ("/api/undo", b'{"x": 1}', "body"),
    # A repeated key is valid JSON that json.loads would settle by its last value.
    ("/api/via-points", b'{"time": 0.5, "position": [1, 2], "variance": 1, "time": 0.3}', "time"),
    ("/api/learn", b'{"iterations": 0}', "iterations"),
    ("/api/learn", b'{"iterations": 2.5}', "iterations"),
    ("/api/learn", b'{"iterations": "3"}', "iterations"),
    ("/api/learn", b"{}", "iterations"),
    ("/api/learn", b'{"iterations": 100000}', "iterations"),
    ("/api/learn", b'{"iterations": 2, "samples": 5}', "iterations"),
    # A valid request padded past the 1 MiB limit: refused, read only to be dropped.
    ("/api/via-points", via_body() + b" " * (1 << 20), "body"),
    ("/api/pause", b"", "pause"),
    ("/api/context", b'{"rotation": 10, "scale_x": 1, "scale_y": 1}', "context"),
    ("/api/correction-prior", b"{}", "body"),
    ("/api/correction-prior", b'{"prior": "wide"}', "prior"),
    ("/api/correction-prior", b'{"prior": 3}', "prior"),
    ("/api/correction-prior", b'{"prior": "widened", "radius": 0}', "radius"),
    ("/api/correction-prior", b'{"prior": "widened", "radius": "1"}', "radius"),
    ("/api/correction-prior", b'{"prior": "deformed", "radius": 1}', "radius"),
    ("/api/correction-prior", b'{"prior": "deformed", "scale": 1}', "scale"),
]


@pytest.mark.parametrize("path, body, field", BAD_REQUESTS)
def test_bad_input_is_a_400_naming_the_field_and_changes_nothing(studio, path, body, field):
    before = raw_state(studio)
    log_length = len(studio.session.log)
    status, answer = call(studio, path, raw=body)
    assert status == 400 and answer["field"] == field and answer["error"]
    assert raw_state(studio) == before  # byte-identical
    assert len(studio.session.log) == log_length
    assert call(studio, "/api/state")[0] == 200  # and the server lives on


def raw_request(server, head: bytes, body: bytes = b"") -> bytes:
    """Send bytes that urllib would not (a negative Content-Length, a body cut short)."""
    import socket

    host, port = server.server_address[:2]
    with socket.create_connection((host, port), timeout=10) as sock:
        sock.sendall(head + body)
        answer = b""
        while chunk := sock.recv(65536):  # the server closes after its answer
            answer += chunk
    return answer


def test_a_negative_or_oversized_content_length_is_a_400_and_the_connection_closes(studio):
    """read(-1) waited for the client to close; an oversized body sent in full met a reset."""
    before = raw_state(studio)
    for length in (-1, -5):  # -1 hung the handler, -5 was a 500
        head = f"POST /api/via-points HTTP/1.1\r\nHost: x\r\nContent-Length: {length}\r\n\r\n"
        answer = raw_request(studio, head.encode())
        assert answer.startswith(b"HTTP/1.1 400") and b"Connection: close" in answer
        assert json.loads(answer.split(b"\r\n\r\n", 1)[1])["error"] == \
            f"Content-Length must be >= 0, got {length}"
    size = (1 << 20) + 10
    head = f"POST /api/via-points HTTP/1.1\r\nHost: x\r\nContent-Length: {size}\r\n\r\n"
    for _ in range(5):  # the reset was a race: lost in 2 of 3 runs before
        answer = raw_request(studio, head.encode(), b" " * size)
        assert answer.startswith(b"HTTP/1.1 400") and b"larger than" in answer
        assert answer.count(b"HTTP/1.1 ") == 1  # the body dropped, not read as requests
    assert raw_state(studio) == before


def test_a_body_that_stalls_is_a_400_after_the_timeout_and_the_thread_is_freed(task):
    """A client that sends 3 of 10 announced bytes and waits held a handler thread (and
    its socket) for ever; now it gets a 400 when the server's timeout runs out."""
    server = serve(TeachingSession(task, seed=3, samples=40), timeout=0.5)
    try:
        before = raw_state(server)
        head = b"POST /api/via-points HTTP/1.1\r\nHost: x\r\nContent-Length: 10\r\n\r\n"
        start = time.monotonic()
        answer = raw_request(server, head, b'{"a')
        assert 0.4 < time.monotonic() - start < 5
        assert answer.startswith(b"HTTP/1.1 400") and b"did not arrive within 0.5 s" in answer
        assert raw_state(server) == before
    finally:
        server.stop()
    with pytest.raises(ValueError, match="timeout must be finite and > 0"):
        serve(TeachingSession(task, seed=3, samples=40), timeout=0)


def test_unknown_pages_and_methods(studio):
    assert call(studio, "/api/nothing", {})[0] == 404
    request = urllib.request.Request(studio.url + "/api/state", method="DELETE")
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(request, timeout=10)
    assert err.value.code == 405
    with urllib.request.urlopen(studio.url + "/", timeout=10) as page:
        assert b"vptorch studio" in page.read()


def wait_until_idle(server, timeout=120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        state = call(server, "/api/state")[1]
        if not state["running"]:
            return state
        time.sleep(0.05)
    raise AssertionError("learning did not finish")


def test_learning_advances_and_a_via_point_posted_meanwhile_lands_between_iterations(studio,
                                                                                    task):
    call(studio, "/api/via-points", word_point(task, index=4))
    status, state = call(studio, "/api/learn", {"iterations": 6})
    assert status == 200 and state["running"]
    assert not state["can_undo"] and not state["can_redo"]  # the page greys both out
    assert call(studio, "/api/learn", {"iterations": 1})[0] == 400  # already running
    assert call(studio, "/api/undo", {})[0] == 400  # not while learning
    status, answer = call(studio, "/api/via-points", word_point(task, index=8))
    assert status == 200
    state = wait_until_idle(studio)
    assert state["iteration"] == 6 and len(state["rewards"]) == 1 + 1 + 6 + 1
    assert state["samples_used"] == 6 * 40
    actions = [e["action"] for e in studio.session.log]
    # The late via-point sits between two iterations (or after the last), never inside one.
    late = [e for e in studio.session.log if e["action"] == "via_point" and e["during_learning"]]
    assert len(late) == 1
    iterations_before = actions[: actions.index("via_point", actions.index("learn"))].count(
        "iterate")
    assert late[0]["iteration"] == iterations_before
    # Undo takes back the whole run, the late via-point with it.
    assert call(studio, "/api/undo", {})[1]["iteration"] == 0


def test_pause_stops_after_the_current_iteration_and_learning_resumes(studio, task):
    call(studio, "/api/via-points", word_point(task, index=4))
    call(studio, "/api/learn", {"iterations": 1000})
    time.sleep(0.3)
    status, state = call(studio, "/api/pause", {})
    assert status == 200 and not state["running"]
    done = state["iteration"]
    assert 1 <= done < 1000
    time.sleep(0.2)
    assert call(studio, "/api/state")[1]["iteration"] == done  # really stopped
    call(studio, "/api/via-points", word_point(task, index=7))  # the teacher corrects
    call(studio, "/api/learn", {"iterations": 2})
    assert wait_until_idle(studio)["iteration"] == done + 2


def test_replay_ends_at_the_live_session_to_the_last_digit(studio, task, tmp_path):
    call(studio, "/api/via-points", word_point(task, index=2))
    call(studio, "/api/learn", {"iterations": 3})
    call(studio, "/api/via-points", word_point(task, index=9))  # during learning
    wait_until_idle(studio)
    call(studio, "/api/via-points", word_point(task, index=5))  # a correction
    call(studio, "/api/undo", {})
    call(studio, "/api/redo", {})
    call(studio, "/api/learn", {"iterations": 2})
    wait_until_idle(studio)
    log = call(studio, "/api/log")[1]
    path = tmp_path / "log.jsonl"
    path.write_text("".join(json.dumps(e) + "\n" for e in log))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # it says nothing when it reproduces
        replayed = TeachingSession.replay(LetterTeaching(), TeachingSession.read_log(path))
    live = studio.session.policy
    assert torch.equal(replayed.policy.mean_matrix, live.mean_matrix)
    assert torch.equal(replayed.policy.scale_tril, live.scale_tril)
    assert replayed.rewards == studio.session.rewards
    assert replayed.iteration == studio.session.iteration == 5
    # A log another version wrote (here: iteration 4's reward off in the last digits) is
    # said to depart, at the first iteration that does, and replays as this version does.
    other = [dict(e) for e in log]
    fourth = next(e for e in other if e["action"] == "iterate" and e["iteration"] == 4)
    fourth["reward"] = fourth["reward"] * (1 + 1e-12)
    with pytest.warns(RuntimeWarning, match="departs from the log at iteration 4: .*another "
                                            "CPU or BLAS"):
        again = TeachingSession.replay(LetterTeaching(), other)
    assert again.rewards == studio.session.rewards
    # The log names the version that wrote it, and the warning compares it with this one.
    assert log[0]["vptorch"] == vptorch.__version__
    other[0]["vptorch"] = "0.1.0"
    # Another version is one possible cause: the CPU (the arm's reference log) is another.
    with pytest.warns(RuntimeWarning, match=r"written by vptorch 0\.1\.0, this is "
                                            + re.escape(vptorch.__version__)
                                            + "; or another CPU or BLAS"):
        TeachingSession.replay(LetterTeaching(), other)


def test_a_via_point_at_an_uncertain_time_replays_and_reports_when(task):
    session = TeachingSession(task, seed=4, samples=40)
    taught = task.letters.via_points(30)
    for via in taught[:12] + taught[13:]:
        session.add_via_point({"time": via.time, "position": via.position.tolist(),
                               "variance": 1.0})
    # The 13th point of the word, its time given 0.03 s late and ± 0.05 s unsure.
    truth = taught[12]
    session.add_via_point({"time": truth.time + 0.03, "position": truth.position.tolist(),
                           "variance": 1.0, "time_std": 0.05})
    session.add_via_point({"time": 0.0, "position": taught[0].position.tolist(),
                           "variance": 1.0, "time_window": [0.0, 0.1]})
    (shown, window) = [v for v in session.state()["via_points"] if "time_posterior" in v]
    # The posterior's mean time falls back towards the word's own time of that point.
    assert abs(shown["time_posterior"]["mean_time"] - truth.time) < 0.015
    assert window["time_posterior"]["times"][0] >= 0.0
    assert window["time_posterior"]["times"][-1] <= 0.1
    session.learn(2)
    session.wait()
    replayed = TeachingSession.replay(LetterTeaching(), session.log)
    assert torch.equal(replayed.policy.mean_matrix, session.policy.mean_matrix)
    assert replayed.rewards == session.rewards
    # Not with a correction prior (those take fixed times), nor in a contextual session.
    for other, field in ((TeachingSession(task, correction_radius=1.0), "time_std"),
                         (TeachingSession(LetterTeaching(contextual=True)), "time_std")):
        with pytest.raises(TeachingError, match="time_std") as err:
            other.add_via_point({"time": 0.5, "position": [40.0, 10.0], "variance": 1.0,
                                 "time_std": 0.05})
        assert err.value.field == field and other.via_points == []


def test_when_a_via_point_is_passed_is_asked_of_the_policy_given_the_others(task):
    """The time posterior shown for an uncertain via-point is the policy conditioned on the
    other via-points (not on itself), as DMPPolicy.via_point_time_posterior reports it."""
    session = TeachingSession(task, seed=4, samples=40)
    taught = task.letters.via_points(30)
    others = [{"time": v.time, "position": v.position.tolist(), "variance": 1.0}
              for v in taught[:12] + taught[13:]]
    unsure = {"time": taught[12].time + 0.03, "position": taught[12].position.tolist(),
              "variance": 1.0, "time_std": 0.05}
    for record in [*others[:5], unsure, *others[5:]]:
        session.add_via_point(record)
    (shown,) = [v for v in session.state()["via_points"] if "time_posterior" in v]
    given = task.prior.condition([ViaPoint(r["time"], r["position"], r["variance"])
                                  for r in others])
    at = given.via_point_time_posterior(ViaPoint(unsure["time"], unsure["position"], 1.0,
                                                 time_std=0.05))
    np.testing.assert_allclose(shown["time_posterior"]["density"], at.density.numpy(),
                               rtol=0, atol=2e-6)  # the page's 6 decimals


def test_a_via_point_posted_during_the_last_iteration_is_applied_when_learning_ends():
    """A teacher posts a via-point while the only iteration runs (from inside it, so the
    timing is certain): it waits, and is applied when the run ends, not left pending until
    the next one."""

    class Posting(LetterTeaching):
        session, answer = None, None

        def reward(self, theta, context=None):
            if self.session is not None and self.session.running and self.answer is None:
                self.answer = self.session.add_via_point(word_point(self))
            return super().reward(theta, context)

    task = Posting()
    session = task.session = TeachingSession(task, seed=2, samples=40)
    session.learn(1)
    session.wait()
    assert task.answer == {"applied": False, "pending": 1}
    state = session.state()
    assert state["pending"] == 0 and len(state["via_points"]) == 1 and not state["running"]
    late = [e for e in session.log if e["action"] == "via_point"]
    assert len(late) == 1 and late[0]["during_learning"] and late[0]["iteration"] == 1


def test_the_log_file_is_written_as_it_grows(task, tmp_path):
    path = tmp_path / "session.jsonl"
    session = TeachingSession(task, seed=1, samples=20, log_path=path)
    session.add_via_point(word_point(task))
    lines = path.read_text().splitlines()
    assert [json.loads(line)["action"] for line in lines] == ["start", "via_point"]
    session.close()
    with pytest.raises(TeachingError, match="task config"):
        TeachingSession.replay(LetterTeaching("ab"), TeachingSession.read_log(path))
    # A second session on the same path wrote "w": the first session's log was lost.
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match=rf"log {re.escape(str(path))} already exists "
                                              r"\(another session's\): give another path"):
        TeachingSession(task, seed=2, samples=20, log_path=path)
    assert path.read_bytes() == before


@pytest.mark.parametrize("options, error, match", [
    (dict(samples=2.7), ValueError, "samples must be an integer >= 2, got 2.7"),
    (dict(samples="30"), ValueError, "samples must be an integer >= 2, got '30'"),
    (dict(seed=2.5), ValueError, "seed must be an integer >= 0, got 2.5"),
    (dict(epsilon=True), TypeError, "epsilon must be a real number, got bool"),
    (dict(epsilon="1"), TypeError, "epsilon must be a real number, got str"),
    (dict(evaluation_contexts=2.5), ValueError, "evaluation_contexts must be an integer >= 1"),
    (dict(correction_radius=float("nan")), ValueError, "correction_radius must be finite"),
    (dict(correction_radius=-1.0), ValueError, "correction_radius must be finite and > 0"),
    (dict(fit_options=[1]), TypeError, "fit_options must be a dict of keyword options"),
])
def test_a_sessions_settings_are_checked_not_converted(task, options, error, match):
    """int() and float() took 2.7 samples as 2, a seed of 2.5 as 2, ε = True as 1, and a
    radius of NaN or −1, which failed only at the first via-point, or never."""
    with pytest.raises(error, match=match):
        TeachingSession(task, **options)


def test_the_teaching_tasks_check_their_display_settings_and_seed():
    """int() took 2.5 display steps as 2, and -1 display samples and a seed of -1 or 2.5
    went through (the page then drew nothing, or the state raised)."""
    from vptorch.teach import ObstacleTeaching

    for make in (LetterTeaching, ObstacleTeaching):
        for options, match in ((dict(display_steps=2.5), "display_steps must be an integer >= 2"),
                               (dict(display_steps=1), "display_steps must be an integer >= 2"),
                               (dict(display_samples=-1), "display_samples must be an integer "
                                                          ">= 0")):
            with pytest.raises(ValueError, match=match):
                make(**options)
    for seed in (-1, 2.5):
        with pytest.raises(ValueError, match="seed must be an integer >= 0"):
            ObstacleTeaching(seed=seed)
    state = TeachingSession(LetterTeaching(display_samples=0, display_steps=2),
                            samples=20).state()  # the least the page can draw
    assert state["samples"] == [] and len(state["times"]) == len(state["mean"]) == 2


def test_a_closed_session_refuses_actions_its_log_would_miss(task, tmp_path):
    """After close() the log file is shut: actions went on (a via-point changed the
    policy, learning ran) and the file that replays the session never saw them."""
    path = tmp_path / "session.jsonl"
    session = TeachingSession(task, seed=1, samples=20, log_path=path)
    session.add_via_point(word_point(task))
    session.close()
    policy, lines = session.policy, path.read_text()
    for action, call in [
            ("add_via_point", lambda: session.add_via_point(word_point(task))),
            ("learn", lambda: session.learn(1)), ("undo", session.undo),
            ("redo", session.redo), ("reset", session.reset),
            ("set_context", lambda: session.set_context(None)),
            ("set_correction_prior", lambda: session.set_correction_prior(
                {"prior": "widened"}))]:
        with pytest.raises(TeachingError, match=f"the session is closed; {action} needs an "
                                                "open one") as caught:
            call()
        assert caught.value.field == action
    assert session.policy is policy and not session.running
    assert path.read_text() == lines and session.state()["iteration"] == 0
    session.close()  # twice: harmless


def test_a_server_stopped_without_closing_leaves_the_session_to_teach_on(task):
    session = TeachingSession(task, seed=1, samples=20)
    server = serve(session)
    server.stop(close_session=False)
    session.add_via_point(word_point(task))  # open: taught from Python
    server = serve(session)
    assert call(server, "/api/state")[1]["via_points"] == session.state()["via_points"]
    server.stop()  # closes it, as the command line's Ctrl-C does
    with pytest.raises(TeachingError, match="the session is closed"):
        session.undo()


def test_a_damaged_log_is_named_and_one_cut_short_replays_up_to_its_last_whole_entry(
        task, tmp_path):
    path = tmp_path / "session.jsonl"
    session = TeachingSession(task, seed=1, samples=20, log_path=path)
    for index in (2, 5, 8):
        session.add_via_point(word_point(task, index=index))
    session.close()
    whole = path.read_text()
    # A crash while the last entry was written: its line ends without a newline.
    cut = tmp_path / "cut.jsonl"
    cut.write_text(whole[: whole.rstrip("\n").rindex("\n") + 20])
    with pytest.warns(RuntimeWarning, match=r"line 4 is cut short .* the 3 whole entries"):
        entries = TeachingSession.read_log(cut)
    assert entries == TeachingSession.read_log(path)[:3]
    prefix = TeachingSession.replay(task, entries)
    two = TeachingSession(task, seed=1, samples=20)  # the session had it stopped there
    for index in (2, 5):
        two.add_via_point(word_point(task, index=index))
    assert torch.equal(prefix.policy.mean_matrix, two.policy.mean_matrix)
    # A damaged line within the log, or an entry that lacks a field: named, no traceback.
    lines = whole.splitlines(keepends=True)
    bad = tmp_path / "bad.jsonl"
    bad.write_text(lines[0] + "{not json\n" + "".join(lines[2:]))
    with pytest.raises(TeachingError, match=rf"log {bad} line 2 is not JSON"):
        TeachingSession.read_log(bad)
    entries = TeachingSession.read_log(path)
    del entries[1]["request"]["position"]
    with pytest.raises(TeachingError, match=r"log entry 1 \('via_point'\) cannot be replayed: "
                                            r"missing field 'position'"):
        TeachingSession.replay(task, entries)
    entries = TeachingSession.read_log(path)
    del entries[2]["request"]
    with pytest.raises(TeachingError, match=r"log entry 2 \('via_point'\) cannot be "
                                            r"replayed: it lacks 'request'"):
        TeachingSession.replay(task, entries)
    start = dict(entries[0])
    del start["seed"]
    with pytest.raises(TeachingError, match=r"the log's start entry lacks \['seed'\]"):
        TeachingSession.replay(task, [start])


def test_polling_the_state_draws_the_picture_once_per_policy_and_context():
    class Counting(LetterTeaching):
        drawn = 0

        def picture(self, policy, context=None):
            Counting.drawn += 1
            return super().picture(policy, context)

    task = Counting(contextual=True)
    session = TeachingSession(task, seed=0, samples=20)
    first = session.state()
    assert session.state() == first and Counting.drawn == 1  # a poll: the same picture
    session.add_via_point(word_point(task))
    moved = session.state()
    assert Counting.drawn == 2 and moved["mean"] != first["mean"]
    session.set_context({"rotation": 10.0, "scale_x": 1.0, "scale_y": 1.0})
    session.state()
    assert Counting.drawn == 3
    fresh = TeachingSession(LetterTeaching(contextual=True), seed=0, samples=20)
    fresh.add_via_point(word_point(task))
    assert fresh.state()["mean"] == moved["mean"]  # what a recomputation draws


def test_contextual_via_points_become_models(tmp_path):
    task = LetterTeaching(contextual=True)
    session = TeachingSession(task, seed=0, samples=40)
    point = task.letters.via_points(10)[3]
    context = {"rotation": 30.0, "scale_x": 1.2, "scale_y": 0.8}
    phi = task.context_features(context)
    shown = task.letters.transform(point.position[None], phi[None])[0, 0]
    session.set_context(context)
    session.add_via_point({"time": point.time, "position": shown.tolist(), "variance": 0.01})
    # One context: the point moves with the word, so at another context the mean passes
    # where the word's point went there.
    other = task.context_features({"rotation": -20.0, "scale_x": 0.7, "scale_y": 1.3})
    moved = task.letters.transform(point.position[None], other[None])[0, 0]
    mean = session.policy.with_context(other).mean_trajectory(torch.tensor([point.time]))[0]
    assert float((mean - moved).norm()) < 0.5
    # Five contexts at one time: one least-squares model, recovering the exact one.
    session.reset()
    rng = np.random.default_rng(0)
    for variance in (0.04, 0.01, 0.09, 0.04, 0.04):
        c = {"rotation": float(rng.uniform(-45, 45)), "scale_x": float(rng.uniform(0.6, 1.4)),
             "scale_y": float(rng.uniform(0.6, 1.4))}
        y = task.letters.transform(point.position[None], task.context_features(c)[None])[0, 0]
        session.add_via_point({"time": point.time, "position": y.tolist(),
                               "variance": variance, "context": c})
    (model,) = task.models(session.via_points)
    exact = task.letters.via_point_models(10)[3].position
    torch.testing.assert_close(model.position, exact, rtol=1e-9, atol=1e-9)
    # The model is as sure as the surest of the points it fits (all agree with it here).
    np.testing.assert_allclose(model.variance.numpy(), 0.01)
    for bad in (math.nan, 10**400, True, "30"):
        with pytest.raises(TeachingError, match="context.rotation"):
            session.set_context({"rotation": bad, "scale_x": 1, "scale_y": 1})


def test_the_picture_draws_the_standard_deviation_of_the_sampled_paths(task):
    """``std`` (px) against 20,000 paths sampled by the test: within 3 % (the sampling error
    of a standard deviation is 0.5 % here), at every drawn time but the start."""
    policy = task.prior.condition(task.letters.via_points(10)[:3])
    picture = task.picture(policy, None)
    times = torch.tensor(picture["times"])
    paths = policy.dmp.positions(policy.sample((20_000,), generator=torch.Generator()
                                               .manual_seed(1)), times, policy.y0)
    drawn, sampled = np.array(picture["std"])[1:], paths.std(0).numpy()[1:]
    np.testing.assert_allclose(drawn, sampled, rtol=0.03, atol=1e-3)


def test_a_correction_prior_session_replays_and_widens_only_a_narrow_policy(task):
    session = TeachingSession(task, seed=2, samples=40, correction_radius=1.0)
    plain = TeachingSession(task, seed=2, samples=40)
    for s in (session, plain):
        for via in task.letters.via_points(30):
            s.add_via_point({"time": via.time, "position": via.position.tolist(),
                             "variance": 1.0})
    # On the wide prior the via-points are within the radius: nothing is widened.
    assert torch.equal(session.policy.mean_matrix, plain.policy.mean_matrix)
    for s in (session, plain):
        s.learn(3)
        s.wait()
        s.add_via_point({"time": 0.5, "position": [40.0, 10.0], "variance": 0.01})
    assert not torch.equal(session.policy.covariance_matrix, plain.policy.covariance_matrix)
    replayed = TeachingSession.replay(LetterTeaching(), session.log)
    assert torch.equal(replayed.policy.mean_matrix, session.policy.mean_matrix)


def test_a_deformation_prior_session_deforms_a_learnt_policy_and_replays(task):
    session = TeachingSession(task, seed=2, samples=40, correction_deformation=True)
    plain = TeachingSession(task, seed=2, samples=40)
    taught = [{"time": v.time, "position": v.position.tolist(), "variance": 1.0}
              for v in task.letters.via_points(30)]
    for s in (session, plain):
        for record in taught:
            s.add_via_point(record)
    # On the prior nothing is deformed: the paper's conditioning.
    assert torch.equal(session.policy.mean_matrix, plain.policy.mean_matrix)
    for s in (session, plain):
        s.learn(3)
        s.wait()
    learnt = session.policy
    correction = {"time": 0.5, "position": [40.0, 10.0], "variance": 0.01}
    session.add_via_point(correction)
    models = task.models([correction])
    expected = learnt.condition(models, deform=task.prior.condition(task.models(taught)))
    torch.testing.assert_close(session.policy.mean_matrix, expected.mean_matrix, rtol=0, atol=0)
    assert not torch.equal(session.policy.mean_matrix,
                           learnt.condition(models).mean_matrix)
    session.undo()
    assert torch.equal(session.policy.mean_matrix, learnt.mean_matrix)
    session.redo()
    replayed = TeachingSession.replay(LetterTeaching(), session.log)
    assert torch.equal(replayed.policy.mean_matrix, session.policy.mean_matrix)
    with pytest.raises(ValueError, match="not both"):
        TeachingSession(task, correction_radius=1.0, correction_deformation=True)


def test_undoing_learning_restores_both_random_streams():
    """Learn 2, learn 2 more, undo, learn 2 again: the very numbers of the first time, on a
    contextual task (whose mean reward draws evaluation contexts from their own stream)."""
    task = LetterTeaching(contextual=True)
    session = TeachingSession(task, seed=4, samples=20, evaluation_contexts=3)
    session.learn(2)
    session.wait()
    session.learn(2)
    session.wait()
    first = (session.policy.mean_matrix, list(session.rewards))
    session.undo()
    assert session.iteration == 2 and len(session.rewards) == 3
    session.learn(2)
    session.wait()
    assert torch.equal(session.policy.mean_matrix, first[0])
    assert session.rewards == first[1]


CORRECTION = {"time": 0.5, "position": [40.0, 10.0], "variance": 0.01}


def word_records(task, count=30, pick=slice(None, None, 3)):
    """The word's via-points as the page posts them (every third of 30 by default)."""
    return [{"time": v.time, "position": v.position.tolist(), "variance": 1.0}
            for v in task.letters.via_points(count)[pick]]


def corrected_after_learning(task, session, taught=None, iterations=2):
    """Teach ``taught`` (default :func:`word_records`), learn, give CORRECTION: (the taught
    records, the learnt policy before the correction)."""
    taught = word_records(task) if taught is None else taught
    for record in taught:
        session.add_via_point(record)
    session.learn(iterations)
    session.wait()
    learnt = session.policy
    session.add_via_point(CORRECTION)
    return taught, learnt


def test_a_reset_forgets_the_learning_and_what_it_was_taught(task):
    """After a reset the iteration count starts again, and the deformation prior of a later
    correction knows only the via-points taught since (not those folded in before)."""
    session = TeachingSession(task, seed=5, samples=20, correction_deformation=True)
    for record in word_records(task, 10, slice(0, 5)):
        session.add_via_point(record)
    session.learn(1)
    session.wait()
    session.reset()
    state = session.state()
    assert session.iteration == 0 and state["samples_used"] == 0 and state["iteration"] == 0
    since, learnt = corrected_after_learning(task, session, word_records(task, 10, slice(5, 10)),
                                             iterations=1)
    expected = learnt.condition(task.models([CORRECTION]),
                                deform=task.prior.condition(task.models(since)))
    torch.testing.assert_close(session.policy.mean_matrix, expected.mean_matrix, rtol=0, atol=0)


def test_a_deformation_posterior_session_keeps_exploration_and_replays(task):
    session = TeachingSession(task, seed=2, samples=40, correction_deformation=True,
                              correction_exploration="posterior")
    taught, learnt = corrected_after_learning(task, session)
    correction = CORRECTION
    deform = task.prior.condition(task.models(taught))
    models = task.models([correction])
    expected = learnt.condition(models, deform=deform, deform_exploration="posterior")
    torch.testing.assert_close(session.policy.covariance_matrix, expected.covariance_matrix,
                               rtol=0, atol=0)
    kept = learnt.condition(models, deform=deform)
    torch.testing.assert_close(session.policy.mean_matrix, kept.mean_matrix, rtol=1e-9,
                               atol=1e-9)  # the same mean as keeping Σ ...
    assert float(session.policy.covariance_matrix.trace()) > \
        2 * float(kept.covariance_matrix.trace())  # ... with exploration regained
    replayed = TeachingSession.replay(LetterTeaching(), session.log)
    assert torch.equal(replayed.policy.covariance_matrix, session.policy.covariance_matrix)
    with pytest.raises(ValueError, match="correction_exploration applies with "
                                         "correction_deformation"):
        TeachingSession(task, correction_exploration="posterior")
    with pytest.raises(ValueError, match="correction_exploration must be"):
        TeachingSession(task, correction_deformation=True, correction_exploration="both")


def test_the_correction_prior_switches_mid_session_undoes_and_replays(task):
    """Learn on the paper's conditioning, give a correction, then switch the prior: the
    correction is conditioned again as a session started with that prior would."""
    session = TeachingSession(task, seed=3, samples=40)
    taught, learnt = corrected_after_learning(task, session)
    correction = CORRECTION
    models = task.models([correction])
    deform = task.prior.condition(task.models(taught))
    torch.testing.assert_close(session.policy.mean_matrix, learnt.condition(models).mean_matrix,
                               rtol=0, atol=0)
    session.set_correction_prior({"prior": "deformed-posterior"})
    expected = learnt.condition(models, deform=deform, deform_exploration="posterior")
    torch.testing.assert_close(session.policy.covariance_matrix, expected.covariance_matrix,
                               rtol=0, atol=0)
    assert session.state()["correction_prior"]["prior"] == "deformed-posterior"
    session.set_correction_prior({"prior": "widened", "radius": 0.5})
    torch.testing.assert_close(session.policy.mean_matrix,
                               learnt.condition(models, widen=0.5).mean_matrix, rtol=0, atol=0)
    assert session.state()["correction_prior"] == {
        "prior": "widened", "radius": 0.5, "choices": list(task.correction_priors),
        "labels": PRIOR_LABELS}
    session.undo()
    assert session.correction_prior == "deformed-posterior"
    torch.testing.assert_close(session.policy.covariance_matrix, expected.covariance_matrix,
                               rtol=0, atol=0)
    session.undo()
    assert session.correction_prior == "policy"
    replayed = TeachingSession.replay(LetterTeaching(), session.log)
    assert replayed.correction_prior == "policy"
    assert torch.equal(replayed.policy.mean_matrix, session.policy.mean_matrix)
    assert replayed.rewards == session.rewards
    # An uncertain time and a correction prior do not go together, either way round.
    session.set_correction_prior({"prior": "deformed"})
    with pytest.raises(TeachingError, match="choose the paper's conditioning"):
        session.add_via_point({**correction, "time_std": 0.05})
    session.set_correction_prior({"prior": "policy"})
    session.add_via_point({**correction, "time_std": 0.05})
    with pytest.raises(TeachingError, match="undo the ones at an uncertain time") as err:
        session.set_correction_prior({"prior": "deformed"})
    assert err.value.field == "prior" and session.correction_prior == "policy"


def test_a_radius_that_no_correction_can_meet_is_a_400_naming_the_radius(studio, task):
    """The given via-points are conditioned again under the new prior; when that fails,
    the radius is at fault (it named the via-point's position before)."""
    assert call(studio, "/api/via-points", word_point(task))[0] == 200
    before = raw_state(studio)
    status, answer = call(studio, "/api/correction-prior", {"prior": "widened",
                                                            "radius": 1e-320})
    assert status == 400 and answer["field"] == "radius"
    assert answer["error"].startswith("radius: the via-points given since the last learning")
    assert raw_state(studio) == before
    assert call(studio, "/api/correction-prior", {"prior": "widened", "radius": 0.5})[0] == 200


def test_a_contextual_session_offers_no_deformation():
    session = TeachingSession(LetterTeaching(contextual=True), seed=0, samples=20)
    assert session.state()["correction_prior"]["choices"] == ["policy", "widened"]
    with pytest.raises(TeachingError, match="prior must be one of") as err:
        session.set_correction_prior({"prior": "deformed"})
    assert err.value.field == "prior"
