r"""A teaching session: a person directs policy search by via-points (Algorithm 1, lines 8–13).

Task-agnostic. A :class:`TeachingTask` says how the task's prior, rewards, via-points and
pictures look; the session holds the policy, the teacher's via-points, undo and redo, the
learning thread and the log.

State. The policy is always ``base.condition(models(given))``: ``base`` is the policy after
the last learning iteration (or the prior) and ``given`` the via-points the teacher gave since.
Conditioning on them jointly equals conditioning one by one, so this is Algorithm 1 exactly,
and it lets a task turn several via-points into one model (e.g. a contextual via-point shown
in several contexts, fitted by least squares) without double counting.

Log. Every action that changes the state is appended to the log (and to a JSON-lines file):
``via_point``, ``undo``, ``redo``, ``reset``, ``context``, ``correction_prior``, ``learn`` (the
request), one ``iterate`` per policy-search iteration and ``learned`` when a run ends.
Via-points posted while learning runs are applied (and logged) between iterations, never
during one. All learning draws from one generator seeded at the start, so
:meth:`TeachingSession.replay` re-executes the log and ends at the same policy to the last
digit.
"""

from __future__ import annotations

import json
import threading
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from .. import __version__
from .._checks import as_options, check_count, check_positive
from ..corrections import PRIOR_LABELS, check_exploration, prior_options
from ..search import PolicySearch
from .requests import check_int, check_number, has_uncertain_time, rounded
from .task import TeachingError, TeachingTask

__all__ = ["TeachingSession"]

MAX_ITERATIONS_PER_REQUEST = 1000


@dataclass
class _Snapshot:
    base: Any
    policy: Any
    given: tuple
    iteration: int
    rewards: tuple
    reward_samples: tuple
    history: tuple
    generator: torch.Tensor
    evaluation_generator: torch.Tensor
    taught: tuple = ()
    prior: tuple = (None, False, "kept")  # (correction_radius, _deformation, _exploration)


@dataclass
class _Running:
    thread: threading.Thread
    requested: int
    stop: threading.Event = field(default_factory=threading.Event)
    done: int = 0


class TeachingSession:
    """A policy, a teacher's via-points and policy search in the background.

    Parameters
    ----------
    task : TeachingTask
    seed : int
        Seeds the one generator that all learning draws from.
    samples : int
        Episodes per policy-search iteration.
    epsilon : float
        REPS's (or contextual REPS's) KL bound.
    log_path : str or Path, optional
        JSON-lines file the log is appended to as it grows.
    fit_options : dict, optional
        For :class:`~vptorch.PolicySearch`.
    correction_radius : float, optional
        Give via-points through the correction prior of :mod:`vptorch.corrections` (widen
        the policy where they need it until they lie within this many predictive standard
        deviations). On the wide prior it changes nothing; it helps corrections of a policy
        that has narrowed.
    correction_deformation : bool
        Give via-points to a learnt policy through the deformation prior of
        :mod:`vptorch.corrections` instead: its mean first moves by the deformation that the
        prior conditioned on the via-points taught before the last learning makes most
        likely, its covariance is kept, then the paper's conditioning. Single-context tasks;
        not with ``correction_radius``.
    correction_exploration : {"kept", "posterior"}
        With ``correction_deformation``: keep the learnt covariance (``"kept"``), or take
        the deformation model's exact posterior, the same mean with the deformation's
        uncertainty kept as exploration (``"posterior"``; see
        :func:`~vptorch.corrections.deform_for`).
    """

    def __init__(self, task: TeachingTask, *, seed: int = 0, samples: int = 100,
                 epsilon: float = 1.0, log_path=None, fit_options: dict | None = None,
                 evaluation_contexts: int = 16,
                 correction_radius: float | None = None,
                 correction_deformation: bool = False,
                 correction_exploration: str = "kept") -> None:
        if correction_deformation and correction_radius is not None:
            raise ValueError("give one correction prior: correction_radius or "
                             "correction_deformation, not both")
        if correction_deformation and task.contextual:
            raise ValueError("correction_deformation is for single-context tasks")
        check_exploration(correction_exploration, "correction_exploration",
                          requires=None if correction_deformation
                          else "correction_deformation=True")
        self.task = task
        self.correction_deformation = bool(correction_deformation)
        self.correction_exploration = correction_exploration
        # Checked, not converted: int() and float() took 2.7 samples as 2, a seed of 2.5 as
        # 2, ε = True as 1 and a radius of NaN or -1, each failing later or never.
        self.seed = check_count(seed, "seed", minimum=0)
        self.samples = check_count(samples, "samples", minimum=2)
        self.epsilon = check_positive(epsilon, "epsilon")
        self.fit_options = as_options(fit_options, "fit_options") or {"min_variance": 1e-6}
        self.evaluation_contexts = check_count(evaluation_contexts, "evaluation_contexts")
        self.correction_radius = None if correction_radius is None else check_positive(
            correction_radius, "correction_radius")
        choices = self.correction_priors
        if self.correction_prior not in choices:  # e.g. a mixture's: only the paper's
            raise ValueError(f"the {task.name} task's corrections take the correction priors "
                             f"{list(choices)}, not {self.correction_prior!r}")
        self._lock = threading.RLock()
        self._search = PolicySearch(
            task.prior, task.reward, samples=self.samples, epsilon=self.epsilon,
            contexts=task.sample_contexts if task.contextual else None,
            evaluation_contexts=self.evaluation_contexts, fit_options=self.fit_options,
            seed=self.seed, **self._mixture_settings(task))
        self._log_file = None
        self._closed = False  # by close(): no more actions (they would miss the log)
        self.log: list[dict] = []
        self._undo: list[_Snapshot] = []
        self._redo: list[_Snapshot] = []
        self._pending: list[dict] = []
        self._running: _Running | None = None
        self._error: str | None = None
        self.context: dict | None = None
        self._picture: tuple | None = None  # (policy, context, task.picture of them)
        self._base = task.prior
        self._given: list[dict] = []
        self._taught: list[dict] = []  # via-points folded into the base by learning
        self._policy = task.prior
        self._time_posteriors: tuple | None = None  # (base, given, {index: posterior})
        self.rewards: list[float] = [self._search.mean_reward()]
        self.reward_samples: list[int] = [0]
        if log_path is not None:
            try:  # "x": a log is a teacher's work; another session's is never overwritten
                self._log_file = open(Path(log_path), "x")  # noqa: SIM115 (closed below)
            except FileExistsError:
                raise FileExistsError(f"log {log_path} already exists (another session's): "
                                      "give another path, or delete it") from None
        self._record({"action": "start", "vptorch": __version__, "task": task.name,
                      "seed": self.seed,
                      "samples": self.samples, "epsilon": self.epsilon,
                      "fit_options": self.fit_options,
                      "evaluation_contexts": self.evaluation_contexts,
                      "threads": torch.get_num_threads(),
                      "correction_radius": self.correction_radius,
                      "correction_deformation": self.correction_deformation,
                      "correction_exploration": self.correction_exploration,
                      "config": task.config()})

    # ------------------------------------------------------------------ public state
    @property
    def policy(self):
        """The current policy: the base conditioned on the via-points given since."""
        return self._policy

    @property
    def iteration(self) -> int:
        """Iterations of policy search done so far."""
        return self._search.iteration

    @property
    def running(self) -> bool:
        """Whether learning runs in the background now."""
        return self._running is not None

    @property
    def via_points(self) -> list[dict]:
        """The via-points given since the last learning iteration (records, as posted)."""
        return [dict(v) for v in self._given]

    def state(self) -> dict:
        """Everything the page draws, in the task's coordinates (JSON-serialisable)."""
        with self._lock:
            # The page polls four times a second; the picture is a function of the policy
            # (a new object at every change) and the context only: 3.4 ms for the obstacle's
            # mixture, recomputed only when they change.
            cached = self._picture
            if cached is None or cached[0] is not self._policy or cached[1] != self.context:
                cached = self._picture = (self._policy, self.context,
                                          self.task.picture(self._policy, self.context))
            picture = cached[2]
            return {
                "task": self.task.name,
                "contextual": self.task.contextual,
                "duration": self.task.duration,
                **picture,
                "via_points": self._shown_via_points(),
                "pending": len(self._pending),
                "context": self.context,
                "iteration": self.iteration,
                "running": self.running,
                "learning": None if self._running is None else {
                    "done": self._running.done, "requested": self._running.requested},
                "rewards": list(self.rewards),
                "reward_samples": list(self.reward_samples),
                "samples_used": self.iteration * self.samples,
                "can_undo": bool(self._undo) and not self.running,
                "can_redo": bool(self._redo) and not self.running,
                "correction_prior": {
                    "prior": self.correction_prior, "radius": self.correction_radius,
                    "choices": list(self.correction_priors),
                    "labels": dict(PRIOR_LABELS)},  # the menu's words, for every prior
                "error": self._error,
            }

    # ------------------------------------------------------------------ actions
    def add_via_point(self, request: dict) -> dict:
        """Give a via-point ``{"time", "position", "variance"[, "dofs", "context"]}``.

        Applied at once, or between iterations while learning runs. Raises
        :class:`TeachingError` (the state unchanged) for a malformed request.
        """
        self._refuse_when_closed("add_via_point")
        record = self._check_via_point(request)
        with self._lock:
            if self.running:
                self._pending.append(record)
                return {"applied": False, "pending": len(self._pending)}
            self._apply_via_point(record)
        return {"applied": True, "pending": 0}

    def undo(self) -> None:
        """Go back to before the last action (a via-point, a learning run or a reset)."""
        self._travel("undo", self._undo, self._redo)

    def redo(self) -> None:
        """Re-apply the last undone action."""
        self._travel("redo", self._redo, self._undo)

    def _travel(self, what: str, source: list, target: list) -> None:
        """Restore the last snapshot of ``source``, keeping the present one on ``target``."""
        self._refuse_when_closed(what)
        with self._lock:
            self._refuse_while_running(what)
            if not source:
                raise TeachingError(f"nothing to {what}", what)
            target.append(self._snapshot())
            self._restore(source.pop())
            self._record({"action": what})

    def reset(self) -> None:
        """Back to the prior, without via-points (undoable)."""
        self._refuse_when_closed("reset")
        with self._lock:
            self._refuse_while_running("reset")
            self._push_undo()
            self._search.policy = self.task.prior
            self._search.iteration = 0
            self._search.history = []
            self._base, self._given, self._taught = self.task.prior, [], []
            self._policy = self.task.prior
            self.rewards, self.reward_samples = [self._search.mean_reward()], [0]
            self._record({"action": "reset"})

    @property
    def correction_prior(self) -> str:
        """How via-points condition the policy: ``"policy"`` (the paper's), ``"widened"``,
        ``"deformed"`` or ``"deformed-posterior"`` (:mod:`vptorch.corrections`)."""
        if self.correction_radius is not None:
            return "widened"
        if self.correction_deformation:
            return "deformed" if self.correction_exploration == "kept" else "deformed-posterior"
        return "policy"

    @property
    def correction_priors(self) -> tuple[str, ...]:
        """The correction priors the task offers (its ``correction_priors``; the paper's
        conditioning, ``("policy",)``, if it names none)."""
        return tuple(getattr(self.task, "correction_priors", ("policy",)))

    def set_correction_prior(self, request) -> None:
        """Switch the correction prior: ``{"prior": name[, "radius": ρ]}``.

        ``name`` is one of the task's ``correction_priors`` (of
        :data:`vptorch.corrections.PRIORS`);
        ``radius`` (default 1) goes with ``"widened"``. The via-points given since the last
        learning are conditioned again under the new prior at once (undoable, logged); on a
        policy that has not learnt yet every prior is the paper's conditioning.
        """
        self._refuse_when_closed("set_correction_prior")
        record = self._check_correction_prior(request)
        options = prior_options(record["prior"], record.get("radius"))
        settings = (options["correction_radius"], options["correction_deformation"],
                    options["correction_exploration"])
        with self._lock:
            self._refuse_while_running("changing the correction prior")
            if record["prior"] != "policy" and any(map(has_uncertain_time, self._given)):
                raise TeachingError("prior: the correction priors take via-points at fixed "
                                    "times; undo the ones at an uncertain time first", "prior")
            try:  # raises before anything changes
                policy = self._condition(self._given, settings)
            except TeachingError as err:  # the new prior's fault, not a via-point's
                field = "radius" if "radius" in record else "prior"
                raise TeachingError(
                    f"{field}: the via-points given since the last learning cannot be "
                    f"conditioned on under {json.dumps(record)}: {err.__cause__ or err}",
                    field) from err
            self._push_undo()
            self._set_prior_settings(settings)
            if policy is not self._policy:
                self._policy = policy
                self._search.policy = policy
                self._append_reward()
            self._record({"action": "correction_prior", "request": record})

    def _check_correction_prior(self, request) -> dict:
        choices = self.correction_priors
        if not isinstance(request, dict) or "prior" not in request:
            raise TeachingError("the body must be a JSON object {prior[, radius]}", "body")
        extra = sorted(set(request) - {"prior", "radius"})
        if extra:
            raise TeachingError(f"unknown field(s) {extra}; give prior and, for 'widened', "
                                "radius", extra[0])
        name = request["prior"]
        if name not in choices:
            raise TeachingError(f"prior must be one of {list(choices)} for this task, got "
                                f"{json.dumps(name)[:40]}", "prior")
        record = {"prior": name}
        if name == "widened":
            radius = check_number(request.get("radius", 1.0), "radius")
            if not radius > 0:
                raise TeachingError(f"radius must be > 0, got {radius}", "radius")
            record["radius"] = radius
        elif "radius" in request:
            raise TeachingError("radius goes with prior 'widened' only", "radius")
        return record

    def _prior_settings(self) -> tuple:
        return (self.correction_radius, self.correction_deformation,
                self.correction_exploration)

    def _set_prior_settings(self, settings: tuple) -> None:
        (self.correction_radius, self.correction_deformation,
         self.correction_exploration) = settings

    def set_context(self, context: dict | None) -> None:
        """Choose the context the page shows and new via-points are given in."""
        self._refuse_when_closed("set_context")
        if context is not None:
            if not self.task.contextual:
                raise TeachingError("this session is not contextual (start it with "
                                    "--contextual)", "context")
            self.task.context_features(context)  # validates
        with self._lock:
            self.context = None if context is None else dict(context)
            self._record({"action": "context", "context": self.context})

    def learn(self, iterations) -> None:
        """Run ``iterations`` policy-search iterations in a background thread."""
        self._refuse_when_closed("learn")
        n = check_int(iterations, "iterations", 1, MAX_ITERATIONS_PER_REQUEST)
        with self._lock:
            if self.running:
                raise TeachingError("learning is already running; pause it first", "learn")
            self._push_undo()
            self._record({"action": "learn", "iterations": n})
            # The thread's target reads ``running`` when it starts, after the assignment.
            running = _Running(threading.Thread(target=lambda: self._learn_loop(running),
                                                daemon=True), n)
            self._running = running
            self._error = None
        running.thread.start()

    def pause(self, timeout: float = 60.0) -> None:
        """Stop learning after the current iteration (and wait for it to end)."""
        running = self._running
        if running is None:
            raise TeachingError("learning is not running", "pause")
        running.stop.set()
        running.thread.join(timeout)

    def wait(self, timeout: float = 600.0) -> None:
        """Block until the current learning run (if any) ends."""
        running = self._running
        if running is not None:
            running.thread.join(timeout)

    def close(self) -> None:
        """Stop background learning (at the end of its iteration) and close the log.

        The session then refuses every action (a :class:`TeachingError`): its log would
        miss them, and the log is what replays it. Its state stays readable. Closing
        twice is harmless.
        """
        self._closed = True
        if self._running is not None:
            self._running.stop.set()
            self._running.thread.join(60)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None

    # ------------------------------------------------------------------ replay
    @classmethod
    def replay(cls, task: TeachingTask, entries: Iterable[dict], *, log_path=None,
               on_action=None):
        """Re-execute a log (as :attr:`log` or read from its JSON-lines file) headless.

        Learning runs synchronously, iteration by iteration, with the via-points applied
        where they were; the result equals the live session's to the last digit. Where a
        replayed reward differs from the logged one, a ``RuntimeWarning`` says at which
        iteration (a log of another version, or of another CPU's or BLAS's arithmetic).
        ``on_action(session, entry, policy_before)`` is called after each entry (e.g. to
        draw the policy before and after each correction).
        """
        entries = list(entries)
        if not entries or entries[0].get("action") != "start":
            raise TeachingError("a teaching log starts with a 'start' entry", "log")
        start = entries[0]
        if start.get("task") != task.name:
            raise TeachingError(f"the log is of task {start.get('task')!r}, not "
                                f"{task.name!r}", "log")
        if start.get("config") != task.config():
            raise TeachingError(f"the log's task config {start.get('config')} differs from "
                                f"this task's {task.config()}", "log")
        if start.get("threads", torch.get_num_threads()) != torch.get_num_threads():
            warnings.warn(f"the log was written with {start['threads']} torch thread(s), this "
                          f"replay runs {torch.get_num_threads()}: BLAS may round differently, "
                          "so the numbers can differ in the last digits "
                          f"(torch.set_num_threads({start['threads']}) reproduces them)",
                          RuntimeWarning, stacklevel=2)
        missing = [key for key in ("seed", "samples", "epsilon", "fit_options",
                                   "evaluation_contexts") if key not in start]
        if missing:
            raise TeachingError(f"the log's start entry lacks {missing}", "log")
        session = cls(task, seed=start["seed"], samples=start["samples"],
                      epsilon=start["epsilon"], fit_options=start["fit_options"],
                      evaluation_contexts=start["evaluation_contexts"], log_path=log_path,
                      correction_radius=start.get("correction_radius"),
                      correction_deformation=start.get("correction_deformation", False),
                      correction_exploration=start.get("correction_exploration", "kept"))
        departed = None  # the first iteration whose reward differs from the log's
        for i, entry in enumerate(entries[1:], start=1):
            before = session.policy
            try:
                departed = session._replay_entry(entry, start, departed)
            except (TeachingError, KeyError, TypeError) as err:
                detail = f"it lacks {err}" if isinstance(err, KeyError) else str(err)
                raise TeachingError(f"log entry {i} ({entry.get('action')!r}) cannot be "
                                    f"replayed: {detail}", "log") from err
            if on_action is not None:
                on_action(session, entry, before)
        return session

    def _replay_entry(self, entry: dict, start: dict, departed):
        """Re-execute one log entry; returns the first iteration whose reward departed from
        the log's so far (``None`` while none has)."""
        action = entry.get("action")
        if action == "via_point":
            self._apply_via_point(self._check_via_point(entry["request"]),
                                     during_learning=entry.get("during_learning", False))
        elif action == "undo":
            self.undo()
        elif action == "redo":
            self.redo()
        elif action == "reset":
            self.reset()
        elif action == "context":
            self.set_context(entry["context"])
        elif action == "correction_prior":
            self.set_correction_prior(entry["request"])
        elif action == "learn":
            self._push_undo()
            self._record(entry)
        elif action == "iterate":
            self._iterate()
            logged = entry.get("reward")
            if departed is None and logged is not None and self.rewards[-1] != logged:
                departed = entry.get("iteration")
                written = start.get("vptorch", "0.1.0 or earlier")
                why = ("another CPU or BLAS: MKL picks its kernels by CPU; or a changed "
                       "dependency")
                if written != __version__:  # the version may differ in its numbers too
                    why = f"the log was written by vptorch {written}, this is {__version__}; " \
                          f"or {why}"
                warnings.warn(
                    f"the replay departs from the log at iteration {departed}: the log "
                    f"has the mean's reward {logged!r}, the replay {self.rewards[-1]!r} "
                    f"({why}); what follows is this version's", RuntimeWarning,
                    stacklevel=4)  # the caller of replay
        elif action == "learned":
            self._record(entry)
        else:
            raise TeachingError(f"unknown action {action!r}", "log")
        return departed

    @staticmethod
    def read_log(path) -> list[dict]:
        """The entries of a session log (JSON lines), in order.

        A log cut short by a crash ends in a partial line (no newline): it is left out with
        a ``RuntimeWarning``, so the session replays up to its last whole entry. Any other
        line that is not a JSON object raises :class:`TeachingError` naming file and line.
        """
        with open(path) as f:
            lines = [(n, line) for n, line in enumerate(f, start=1) if line.strip()]
        entries: list[dict] = []
        for number, line in lines:
            try:
                entry = json.loads(line)
            except ValueError as err:
                if number == lines[-1][0] and number > 1 and not line.endswith("\n"):
                    warnings.warn(f"log {path} line {number} is cut short (a crash while it "
                                  f"was written?); replaying the {len(entries)} whole entries "
                                  "before it", RuntimeWarning, stacklevel=2)
                    break
                raise TeachingError(f"log {path} line {number} is not JSON ({err})",
                                    "log") from None
            if not isinstance(entry, dict):
                raise TeachingError(f"log {path} line {number} is not a JSON object (an "
                                    f"entry), got {type(entry).__name__}", "log")
            entries.append(entry)
        return entries

    # ------------------------------------------------------------------ internals
    def _shown_via_points(self) -> list[dict]:
        """The given via-points for the page; one at an uncertain time has its
        ``time_posterior`` {times, density, mean_time}: when the policy, conditioned on the other
        via-points, has the pen pass it (what :meth:`DMPPolicy.via_point_time_posterior`
        reports). Recomputed only when the base policy or the via-points change."""
        shown = [{k: v[k] for k in v if k != "dofs"} for v in self._given]
        if not any(map(has_uncertain_time, self._given)):
            return shown
        cached = self._time_posteriors
        if cached is None or cached[0] is not self._base or cached[1] is not self._given:
            models = self.task.models(self._given)
            posteriors = {}
            for i, record in enumerate(self._given):
                if has_uncertain_time(record):
                    others = models[:i] + models[i + 1:]
                    before = self._base.condition(others, **self._mixture_options()) \
                        if others else self._base
                    at = before.via_point_time_posterior(models[i])
                    posteriors[i] = {"times": rounded(at.times, 6),
                                     "density": rounded(at.density, 6),
                                     "mean_time": round(float(at.log_weights.exp() @ at.times), 6)}
            self._time_posteriors = cached = (self._base, self._given, posteriors)
        for i, posterior in cached[2].items():
            shown[i]["time_posterior"] = posterior
        return shown

    def _check_via_point(self, request) -> dict:
        if not isinstance(request, dict):
            raise TeachingError("the body must be a JSON object {time, position, variance}",
                                "body")
        # A task may accept more fields (the arm: an orientation), checked by the task.
        task_fields = tuple(getattr(self.task, "via_point_fields", ()))
        allowed = {"time", "position", "variance", "dofs", "context", *task_fields}
        extra = sorted(set(request) - allowed)
        if extra:
            optional = ", ".join(("dofs", "context", *task_fields))
            raise TeachingError(f"unknown field(s) {extra}; a via-point has time, position, "
                                f"variance and optionally {optional}", extra[0])
        for key in ("time", "position", "variance"):
            if key not in request:
                raise TeachingError(f"missing field {key!r}", key)
        t = check_number(request["time"], "time")
        if not 0.0 <= t <= self.task.duration:
            raise TeachingError(f"time must be within [0, {self.task.duration}] (the "
                                f"movement), got {t}", "time")
        variance = check_number(request["variance"], "variance")
        if variance <= 0:
            raise TeachingError(f"variance must be > 0, got {variance}", "variance")
        position = request["position"]
        dofs = request.get("dofs")
        size = self.task.position_size if dofs is None else None
        if dofs is not None:
            if not isinstance(dofs, list) or not dofs or not all(
                    isinstance(j, int) and not isinstance(j, bool) for j in dofs):
                raise TeachingError("dofs must be a non-empty list of integers", "dofs")
            if len(set(dofs)) != len(dofs) or min(dofs) < 0 or max(dofs) >= \
                    self.task.position_size:
                raise TeachingError(f"dofs must be distinct indices below "
                                    f"{self.task.position_size}, got {dofs}", "dofs")
            size = len(dofs)
        if not isinstance(position, list) or len(position) != size:
            raise TeachingError(f"position must be a list of {size} numbers, got "
                                f"{json.dumps(position)[:60]}", "position")
        position = [check_number(p, "position") for p in position]
        context = request.get("context", self.context)
        if context is not None:
            if not self.task.contextual:
                raise TeachingError("this session is not contextual", "context")
            self.task.context_features(context)
        record = {"time": t, "position": position, "variance": variance}
        if task_fields:
            record.update(self.task.check_via_point_fields(request))
        if has_uncertain_time(record) and (self.correction_radius is not None
                                            or self.correction_deformation):
            name = "time_std" if "time_std" in record else "time_window"
            raise TeachingError(f"{name}: the correction priors take via-points at fixed "
                                "times; choose the paper's conditioning (prior 'policy') "
                                "first", name)
        if dofs is not None:
            record["dofs"] = dofs
        if self.task.contextual:
            record["context"] = context
        return record

    def _apply_via_point(self, record: dict, *, during_learning: bool = False) -> None:
        given = [*self._given, record]
        policy = self._condition(given)  # raises before anything changes
        if not during_learning:  # one given during a run is undone with the run
            self._push_undo()
        self._given, self._policy = given, policy
        self._search.policy = policy
        self._append_reward()
        self._record({"action": "via_point", "request": record, "iteration": self.iteration,
                      "during_learning": during_learning})

    def _condition(self, given: list[dict], settings: tuple | None = None):
        """The base conditioned on ``given`` under the correction prior ``settings``
        ((radius, deformation, exploration); default the session's own)."""
        radius, deformation, exploration = settings or self._prior_settings()
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", RuntimeWarning)
                deform = None
                if deformation and self._base is not self.task.prior:
                    # Σ_δ: the prior as the via-points taught before the last learning left it.
                    taught = self.task.models(self._taught)
                    deform = self.task.prior.condition(taught) if taught else self.task.prior
                # Only the options in use: a mixture (the obstacle) takes none of them.
                options = {} if radius is None else {"widen": radius}
                if deform is not None:
                    options.update(deform=deform, deform_exploration=exploration)
                options.update(self._mixture_options())
                policy = self._base.condition(self.task.models(given), **options)
        except ValueError as err:
            raise TeachingError(f"the via-point cannot be conditioned on: {err}",
                                "position") from err
        # A warning (a point out of the arm's reach, with the residual) goes to the page.
        notes = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
        self._error = "; ".join(notes) if notes else None
        return policy

    @staticmethod
    def _mixture_settings(task: TeachingTask) -> dict:
        """A mixture task's correction settings, as :class:`PolicySearch` takes them."""
        settings: dict = {}
        fallback = getattr(task, "correction_fallback", None)
        if fallback is not None:  # "a solution no component has"
            settings.update(correction_fallback=fallback[0],
                            correction_fallback_weight=fallback[1])
        cap = getattr(task, "max_components", None)
        if cap is not None:
            settings["max_components"] = cap
        return settings

    def _mixture_options(self) -> dict:
        """A mixture task's conditioning options, the search's own (its fallback, its cap)."""
        return self._search.correction_options()

    def _append_reward(self, reward: float | None = None) -> None:
        """The reward curve's next point: ``reward`` (an iteration's own) or the mean policy's
        reward now, at the roll-outs used so far."""
        self.rewards.append(self._search.mean_reward() if reward is None else reward)
        self.reward_samples.append(self.iteration * self.samples)

    def _iterate(self) -> None:
        """One policy-search iteration from the current policy; the base moves with it."""
        self._search.policy = self._policy
        entry = self._search.step()
        self._taught = self._taught + self._given
        self._base, self._given = self._search.policy, []
        self._policy = self._base
        self._append_reward(entry["reward"])
        self._record({"action": "iterate", "iteration": self.iteration,
                      "reward": entry["reward"]})

    def _learn_loop(self, running: _Running) -> None:
        try:
            while running.done < running.requested and not running.stop.is_set():
                with self._lock:
                    self._apply_pending()
                    self._iterate()
                    running.done += 1
                time.sleep(0)  # let request threads take the lock between iterations
        except Exception as err:  # surfaced to the page, never kills the server
            self._error = f"learning stopped: {type(err).__name__}: {err}"
        finally:
            with self._lock:
                self._apply_pending()
                self._record({"action": "learned", "iterations": running.done,
                              "requested": running.requested})
                self._running = None

    def _apply_pending(self) -> None:
        pending, self._pending = self._pending, []
        for record in pending:
            try:
                self._apply_via_point(record, during_learning=True)
            except TeachingError as err:
                self._error = str(err)

    def _refuse_when_closed(self, what: str) -> None:
        if self._closed:
            raise TeachingError(f"the session is closed; {what} needs an open one", what)

    def _refuse_while_running(self, what: str) -> None:
        if self.running:
            raise TeachingError(f"learning is running; pause it before {what}", what)

    def _push_undo(self) -> None:
        self._undo.append(self._snapshot())
        self._redo.clear()

    def _snapshot(self) -> _Snapshot:
        s = self._search
        return _Snapshot(self._base, self._policy, tuple(self._given), s.iteration,
                         tuple(self.rewards), tuple(self.reward_samples), tuple(s.history),
                         s.generator.get_state(), s.evaluation_generator.get_state(),
                         tuple(self._taught), self._prior_settings())

    def _restore(self, snap: _Snapshot) -> None:
        s = self._search
        self._base, self._given, self._taught = snap.base, list(snap.given), list(snap.taught)
        self._policy = snap.policy
        self._set_prior_settings(snap.prior)
        s.policy, s.iteration, s.history = self._policy, snap.iteration, list(snap.history)
        s.generator.set_state(snap.generator)
        s.evaluation_generator.set_state(snap.evaluation_generator)
        self.rewards, self.reward_samples = list(snap.rewards), list(snap.reward_samples)

    def _record(self, entry: dict) -> None:
        self.log.append(entry)
        if self._log_file is not None:
            self._log_file.write(json.dumps(entry) + "\n")
            self._log_file.flush()
