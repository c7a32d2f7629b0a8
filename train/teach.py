"""The teaching studio: teach the robot by via-points from a web page (Algorithm 1, Fig 7).

    python train/teach.py letters                       # opens the page in a browser
    python train/teach.py letters --contextual --word robot --log results/my_session.jsonl
    python train/teach.py letters --replay results/reference/teach_letters.jsonl --no-browser
    python train/teach.py insertion                     # the arm in 3-D (viser)
    python train/teach.py insertion --replay results/reference/teach_insertion.jsonl --no-browser
    python train/teach.py obstacle                      # two solutions: a mixture to steer

Prints ``serving on http://HOST:PORT``. The page shows the target word, the policy's mean
path with its ±2σ band, sampled paths and the via-points; drag a point of the mean path (or
click) to give a via-point, learn, pause, correct, learn. Every action is logged (``--log``,
JSON lines); ``--replay LOG`` re-executes a log headless, ends at the same policy to the last
digit, and writes a results JSON and the figures (Fig 7 for every correction).

``insertion`` opens a viser scene (``--viser-port``) of the arm, the box and the peg tip's
mean path with its ±2σ tube: slide the time, drag the gizmo to where the tip should pass,
add the via-point (position only, or with the gizmo's orientation), learn, play the mean
roll-out. The JSON API is served beside it (``--port``), with 3-D positions.

``obstacle`` teaches a mixture (``train/multimodal.py``'s task and start): each component's
mean path and band, as opaque as its weight; a via-point dragged from one solution's path
moves the weight to the components that pass there (``--fallback-weight``: or to the prior
conditioned on it, where no component passes near).
"""

from __future__ import annotations

import argparse
import sys
import time
import webbrowser
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402


def build_parser():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=common.HelpFormatter)
    p.add_argument("task", choices=["letters", "insertion", "obstacle"], help="what to teach")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (another than 127.0.0.1 exposes the studio)")
    p.add_argument("--port", type=common.at_least(0), default=8765, help="0 picks a free port")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument("--seed", type=common.seed, default=0, help="seeds all learning")
    p.add_argument("--word", default="robot", help="the word to write")
    p.add_argument("--font", default="cursive", help="a Hershey font of hershey-fonts")
    p.add_argument("--reward", choices=["paper", "ink", "distance"], default="paper",
                   help="the letter task's reward (see vptorch.envs.letters)")
    p.add_argument("--contextual", action="store_true",
                   help="contexts (rotation, scales) and contextual REPS")
    p.add_argument("--samples", type=common.at_least(2), default=None,
                   help="episodes per iteration (default 100 for letters and the obstacle, "
                        "150 for insertion)")
    p.add_argument("--components", type=common.at_least(1), default=4,
                   help="obstacle: the mixture's components")
    p.add_argument("--gaps", action="store_true",
                   help="obstacle: a wall with two gaps (vptorch.envs.GapsTask) instead of the "
                        "disc, with train/multimodal.py --task gaps's wider prior")
    p.add_argument("--fallback-weight", type=common.fraction, default=None,
                   help="obstacle: a via-point may ask for a solution no component has: the "
                        "prior joins as a component of this weight (e.g. 0.01)")
    p.add_argument("--epsilon", type=common.positive_float, default=None,
                   help="REPS's KL bound on the weights (default 1.0 for letters, 0.5 for "
                        "insertion, as train/insertion.py)")
    p.add_argument("--correction-radius", type=common.positive_float, default=None,
                   help="give via-points through the correction prior (vptorch.corrections): "
                        "widen the policy until they lie within this many predictive std")
    p.add_argument("--correction-deformation", action="store_true",
                   help="give via-points to a learnt policy through the deformation prior "
                        "(vptorch.corrections): move its mean as the taught via-points' prior "
                        "deforms, keep its covariance, then condition (one context)")
    p.add_argument("--correction-exploration", choices=["kept", "posterior"], default="kept",
                   help="with --correction-deformation: keep the learnt covariance, or take "
                        "the deformation model's exact posterior (the same mean, exploration "
                        "regained where the teacher's deformation is uncertain)")
    p.add_argument("--log", default=None,
                   help="teaching log to write (JSON lines; default results/teach_TASK_TIME.jsonl)")
    p.add_argument("--replay", default=None, help="replay this log headless instead of serving")
    p.add_argument("--out", default=None,
                   help="with --replay: results JSON (default: beside the log, .json)")
    p.add_argument("--no-plot", action="store_true", help="with --replay: skip the figures")
    p.add_argument("--viser-port", type=common.at_least(1), default=8080,
                   help="insertion: the 3-D scene's port")
    p.add_argument("--threads", type=common.at_least(1), default=2,
                   help="insertion: MuJoCo roll-out threads")
    return p


def make_task(args):
    if args.task == "insertion":
        from vptorch.teach import InsertionTeaching

        return InsertionTeaching(threads=args.threads)
    if args.task == "obstacle":
        from vptorch.teach import ObstacleTeaching

        return ObstacleTeaching(components=args.components, seed=args.seed,
                                fallback_weight=args.fallback_weight, gaps=args.gaps)
    from vptorch.teach import LetterTeaching

    return LetterTeaching(args.word, font=args.font, reward=args.reward,
                          contextual=args.contextual)


def replay(args) -> dict:
    """Replay a log; write the results JSON (DESIGN.md's schema) and the figures."""
    from vptorch.teach import TeachingSession

    log = Path(args.replay)
    entries = TeachingSession.read_log(log)
    start = entries[0] if entries else {}
    if start.get("task") == "insertion":
        args.task = "insertion"
        return replay_insertion(args, log, entries)
    if start.get("task") == "obstacle":
        args.task = "obstacle"
        return replay_obstacle(args, log, entries)
    config = start.get("config", {})
    args.word, args.contextual = config.get("word", args.word), config.get("contextual", False)
    args.font, args.reward = config.get("font", args.font), config.get("reward", args.reward)
    task = make_task(args)
    letters = task.letters
    times = letters.times
    corrections = []

    def on_action(session, entry, before):
        if entry.get("action") == "via_point":
            corrections.append({
                "iteration": entry["iteration"], "time": entry["request"]["time"],
                "position": entry["request"]["position"],
                "before": before.mean_trajectory(times).tolist(),
                "after": session.policy.mean_trajectory(times).tolist()})

    session = TeachingSession.replay(task, entries, on_action=on_action)
    final = session.policy
    iou = float(letters.iou(final.mean))
    results = _replay_results("teach_letters", log, entries, session, final_iou=[iou])
    results["figure"] = {"target": common.image_rows(letters.target),
                         "initial_path": task.prior.mean_trajectory(times).tolist(),
                         "final_path": final.mean_trajectory(times).tolist(),
                         "corrections": corrections}
    return _save(args, log, results, entries, session, len(corrections),
                 f", IoU with the word {iou:.3f}")


def _replay_results(experiment: str, log: Path, entries: list, session, **teacher) -> dict:
    """What every replay's results JSON holds: the log's settings, the teacher's reward
    curve (with ``teacher``'s extra fields) and a digest of the final policy."""
    final = session.policy
    first = final.components[0] if hasattr(final, "components") else final  # a mixture: its first
    return {
        "experiment": experiment,
        "config": {"log": str(log), **{k: v for k, v in entries[0].items() if k != "action"}},
        "methods": {"teacher": {"samples": session.reward_samples,
                                "rewards": [session.rewards], **teacher}},
        "digest": {"mean_matrix": first.mean_matrix.flatten().tolist()[:4],
                   "iterations": session.iteration},
    }


def _save(args, log: Path, results: dict, entries: list, session, via_points: int,
          unit: str) -> dict:
    """Write a replay's results JSON (beside the log unless --out), say so, draw it."""
    out = Path(args.out) if args.out else log.with_suffix(".json")
    common.save(out, results)
    print(f"replayed {len(entries)} actions: {session.iteration} iterations, {via_points} "
          f"via-points; reward of the mean {session.rewards[0]:.4g} -> "
          f"{session.rewards[-1]:.4g}{unit}")
    print(f"results: {out}")
    if not args.no_plot:
        from plot import plot_results

        for png in plot_results(out):
            print(f"figure: {png}")
    return results


def replay_insertion(args, log: Path, entries: list) -> dict:
    """Replay an insertion log: results JSON (tip paths, distances) and the figures."""
    import dataclasses

    from vptorch.teach import TeachingSession

    task = make_task(args)
    insertion = task.task
    session = TeachingSession.replay(task, entries)
    final = session.policy
    rollout = insertion.rollout(final.mean[None])
    initial = insertion.rollout(task.prior.mean[None])
    distance = float(insertion.distance(rollout.tip)[0])
    closest = int((rollout.tip[0] - insertion.goal).norm(dim=-1).argmin())
    results = _replay_results(
        "teach_insertion", log, entries, session, final_distance=[distance],
        tip_path=rollout.tip[0, ::5].tolist(),
        arm_pose=insertion.joint_paths(final.mean[None])[0, closest].tolist())
    results["methods"]["prior"] = {"samples": [0], "rewards": [[session.rewards[0]]],
                                   "tip_path": initial.tip[0, ::5].tolist()}
    results["via_points"] = [e["request"] for e in entries if e.get("action") == "via_point"]
    results["scene"] = {"box": dataclasses.asdict(insertion.box),
                        "goal": insertion.goal.tolist()}
    return _save(args, log, results, entries, session, len(results["via_points"]),
                 f" cm², the tip ends {100 * distance:.2f} cm from the goal")


def replay_obstacle(args, log: Path, entries: list) -> dict:
    """Replay an obstacle log: results JSON (every component's mean path and weight, before
    and after each via-point) and the figure."""
    import torch

    from vptorch.teach import TeachingSession

    config = entries[0].get("config", {}) if entries else {}
    args.components = config.get("components", args.components)
    args.seed = config.get("seed", args.seed)
    args.fallback_weight = config.get("fallback_weight")
    args.gaps = config.get("obstacle") == "gaps"
    task = make_task(args)
    obstacle = task.task
    corrections = []

    def components(policy):
        return {"paths": obstacle.paths(torch.stack([c.mean for c in policy.components]))[
            :, ::2].tolist(), "weights": policy.weights.tolist()}

    def on_action(session, entry, before):
        if entry.get("action") == "via_point":
            corrections.append({"iteration": entry["iteration"],
                                "time": entry["request"]["time"],
                                "position": task.models([entry["request"]])[0]
                                .position.tolist(),
                                "before": components(before),
                                "after": components(session.policy)})

    session = TeachingSession.replay(task, entries, on_action=on_action)
    results = _replay_results("teach_obstacle", log, entries, session,
                              final_weights=[session.policy.weights.tolist()])
    results["figure"] = {"initial": components(task.prior), "final": components(session.policy),
                         "corrections": corrections, **obstacle.geometry()}
    return _save(args, log, results, entries, session, len(corrections),
                 f"; weights {[round(w, 3) for w in session.policy.weights.tolist()]}")


def plot_log(log) -> list:
    """Replay a teaching log and write its results JSON and figures; the figures' paths."""
    args = build_parser().parse_args(["letters", "--replay", str(log), "--no-plot"])
    replay(args)
    from plot import plot_results

    return plot_results(Path(log).with_suffix(".json"))


def serve(args) -> None:
    from vptorch.teach import TeachingSession, serve

    task = make_task(args)
    log = Path(args.log or f"results/teach_{args.task}_{time.strftime('%Y%m%d-%H%M%S')}.jsonl")
    log.parent.mkdir(parents=True, exist_ok=True)
    insertion = args.task == "insertion"
    samples = args.samples or (150 if insertion else 100)
    epsilon = args.epsilon or (0.5 if insertion else 1.0)
    fit_options = {"min_variance": 1e-8} if insertion else None
    try:
        session = TeachingSession(task, seed=args.seed, samples=samples, epsilon=epsilon,
                                  fit_options=fit_options, log_path=log,
                                  correction_radius=args.correction_radius,
                                  correction_deformation=args.correction_deformation,
                                  correction_exploration=args.correction_exploration)
    except (ValueError, FileExistsError) as err:  # the log may appear after the check
        sys.exit(f"error: {err}")
    try:
        server = serve(session, host=args.host, port=args.port)
    except OSError as err:
        session.close()
        log.unlink()  # nothing was taught: no log of a session that never served
        sys.exit(f"cannot serve on {args.host}:{args.port}: {err} (try --port 0)")
    print(f"serving on {server.url}", flush=True)
    url = server.url
    scene = None
    if args.task == "insertion":
        from vptorch.teach.scene import InsertionScene

        try:
            scene = InsertionScene(session, host=args.host, port=args.viser_port)
        except OSError as err:
            server.stop()
            log.unlink()
            sys.exit(f"cannot serve the 3-D scene on {args.host}:{args.viser_port}: {err}")
        url = scene.url
        print(f"3-D studio on {url} (the JSON API stays on {server.url})", flush=True)
    print(f"teaching log: {log} (replay: python train/teach.py {args.task} --replay {log} "
          "--no-browser)", flush=True)
    if not args.no_browser:
        webbrowser.open(url)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        print("\nstopped; the log is complete", file=sys.stderr)
    finally:
        if scene is not None:
            scene.stop()
        server.stop()


#: The session's settings: a replay takes them from its log, so giving one is an error (it
#: was ignored without a word: ``--replay LOG --word hello`` replayed the log's "robot").
FROM_THE_LOG = ("seed", "word", "font", "reward", "contextual", "samples", "components",
                "fallback_weight", "gaps", "epsilon", "correction_radius", "correction_deformation",
                "correction_exploration", "log")


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    if args.replay:
        given = [f"--{k.replace('_', '-')}" for k in FROM_THE_LOG
                 if getattr(args, k) != p.get_default(k)]
        if given:
            p.error(f"{', '.join(given)}: a replay takes the session's settings from its "
                    "log; drop them (or teach a new session with them)")
    common.check_out(p, args.out)
    common.check_out(p, args.log, "--log", "session.jsonl")
    if not args.replay and args.log is not None and Path(args.log).exists():
        p.error(f"--log {args.log} already exists (another session's log is never "
                "overwritten): give another path, or delete it")
    if args.task == "letters":
        common.check_word(p, args)
    import torch

    # One thread: the studio's problems are small (steadier and faster so), and a log
    # replays to the last digit only with the thread count it was written with.
    torch.set_num_threads(1)
    if args.replay:
        from vptorch.teach import TeachingError

        try:
            return replay(args)
        except (TeachingError, OSError) as err:  # a damaged or missing log: no traceback
            sys.exit(f"teach.py: error: --replay {args.replay}: {err}")
    serve(args)
    return None


if __name__ == "__main__":
    main()
