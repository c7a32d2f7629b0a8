"""What every experiment script shares: options, trials with progress and resume, results JSON.

Results (``--out``, see DESIGN.md)::

    {"experiment": str, "config": {...},
     "methods": {name: {"samples": [...], "rewards": [[...] per trial], ...}}}

The file is rewritten after every trial; rerunning the same command skips the trials already
in it (``--fresh`` starts over), so an interrupted experiment resumes where it stopped.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import socket
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

# MuJoCo picks its OpenGL platform when it is imported: offscreen (EGL) unless told otherwise,
# so the figures can use MuJoCo's renderer on a headless machine.
os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from tqdm.auto import tqdm  # noqa: E402


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keeps the docstring's usage lines as written and shows every option's default."""


def at_least(minimum: int):
    """An argparse type: an integer >= ``minimum``, else a usage error naming the bound."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = f"integer >= {minimum}"
    return parse


def seed(text: str) -> int:
    """An argparse type: a seed, an integer in [0, 2**63) (scripts add offsets to it, and
    torch's generators take 64 bits)."""
    value = at_least(0)(text)
    if value >= 2**63:
        raise argparse.ArgumentTypeError(f"must be < 2**63, got {value}")
    return value


def check_within_iterations(p: argparse.ArgumentParser, args: argparse.Namespace,
                            name: str, *, moved: bool) -> list[int]:
    """The iteration counts of option ``name`` (one or several) beyond ``--iterations``.

    Given on the command line, such a count is a usage error (its correction would never
    arrive); left at its default (e.g. under ``--quick``'s fewer iterations) the script
    leaves it out, or ``moved`` it to the last iteration, and that is said on stdout.
    """
    value = getattr(args, name)
    counts = value if isinstance(value, list) else [value]
    beyond = [k for k in counts if k > args.iterations]
    if not beyond:
        return []
    option = "--" + name.replace("_", "-")
    if value != p.get_default(name):
        p.error(f"argument {option}: {' '.join(map(str, beyond))} is beyond --iterations "
                f"{args.iterations}: nothing would arrive")
    done = f"moved to {args.iterations}" if moved else "left out"
    print(f"{option} {' '.join(map(str, beyond))} (default) is beyond --iterations "
          f"{args.iterations}: {done}")
    return beyond


def check_out(p: argparse.ArgumentParser, path, option: str = "--out",
              example: str = "results.json") -> None:
    """A usage error, before anything runs, unless ``path`` can be written as a file."""
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        p.error(f"argument {option}: {path} is a directory; give a file's path, e.g. "
                f"{path / example}")
    try:  # a uniquely named probe beside it: never one a running writer (or worker) uses
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.probe-"):
            pass
    except OSError as err:
        p.error(f"argument {option}: cannot write {path} ({err.strerror or err})")


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def positive_float(text: str) -> float:
    """An argparse type: a finite float > 0."""
    value = _number(text)
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
    return value


def movement_time(duration: float):
    """An argparse type: a via-point's time in (0, ``duration``] s (at t = 0 every θ starts
    at the start state, so a via-point there cannot move the policy)."""

    def parse(text: str) -> float:
        value = _number(text)
        if not 0 < value <= duration:
            raise argparse.ArgumentTypeError(f"must be in (0, {duration}] s, the movement "
                                             f"after its start, got {text}")
        return value

    parse.__name__ = f"time in (0, {duration}]"
    return parse


def fraction(text: str) -> float:
    """An argparse type: a float in (0, 1)."""
    value = _number(text)
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return value


def non_negative_float(text: str) -> float:
    """An argparse type: a finite float >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def finite_float(text: str) -> float:
    """An argparse type: a finite float (``nan`` and ``inf`` are refused)."""
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def check_word(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """A usage error unless ``args.word`` can be drawn in ``args.font`` (default cursive)."""
    from vptorch.envs import word_strokes

    try:
        word_strokes(args.word, getattr(args, "font", "cursive"))
    except ValueError as err:
        p.error(str(err))


def parser(description: str, *, out: str | None, trials: int, iterations: int, samples: int,
           quick: dict, out_help: str = "") -> argparse.ArgumentParser:
    """The options of DESIGN.md; ``quick`` holds the ``--quick`` preset's overrides.

    ``out=None`` leaves the default to the script (one that depends on other options), which
    ``out_help`` then names.
    """
    p = argparse.ArgumentParser(description=description, formatter_class=HelpFormatter)
    p.add_argument("--out", default=out, help="results JSON (figures are written beside it)"
                   + (f"; {out_help}" if out_help else ""))
    p.add_argument("--seed", type=seed, default=0, help="seed of the first trial")
    p.add_argument("--trials", type=at_least(1), default=trials,
                   help="trials per method (rerun with more to extend a finished run)")
    p.add_argument("--iterations", type=at_least(1), default=iterations,
                   help="policy-search iterations per trial")
    p.add_argument("--samples", type=at_least(2), default=samples, help="episodes per iteration")
    p.add_argument("--quick", action="store_true",
                   help="a reduced, real run: " + ", ".join(f"{k}={v}" for k, v in quick.items()))
    p.add_argument("--fresh", action="store_true", help="ignore trials already in --out")
    p.add_argument("--no-plot", action="store_true", help="skip the figures")
    add_logger(p)
    add_ray(p)
    p.set_defaults(_quick=quick)
    return p


def add_ray(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks, on a local cluster or at ADDRESS ('auto' "
                        "after `ray start --head`); each seeds itself: the same JSON as a "
                        "serial run")


# How a run is spread (not what is run): set by parse(). In a Ray worker, ``_only`` names
# the one (method, trial) it runs and collects what the driver needs back.
_ray: dict = {"address": None, "script": None, "argv": None}
_only: dict = {}


LOGGERS = ("none", "csv", "tensorboard", "wandb", "mlflow")
_logging = {"kind": "none"}  # set by parse(): where run_trials logs (not part of a config)


def add_logger(p: argparse.ArgumentParser) -> None:
    p.add_argument("--logger", choices=LOGGERS, default="none",
                   help="also log every iteration's entry through torchrl's loggers "
                        "(torchrl.record.loggers), to PATH_logs/ beside --out; the JSON stays "
                        "the source of truth")


def make_logger(kind: str, out: Path, experiment: str):
    """A torchrl logger writing beside ``out`` (None for ``"none"``)."""
    if kind == "none":
        return None
    from torchrl.record.loggers import get_logger

    log_dir = out.with_name(out.stem + "_logs")
    try:
        return get_logger(kind, logger_name=str(log_dir), experiment_name=experiment)
    except ImportError as err:
        sys.exit(f"--logger {kind} needs its package ({err}); pip install it, or use csv")


def log_history(logger, prefix: str, history: list[dict]) -> None:
    """Every numeric field of every iteration's entry, as ``prefix/field`` at its iteration."""
    for entry in history:
        for key, value in entry.items():
            if key != "iteration" and isinstance(value, int | float) and \
                    not isinstance(value, bool):
                logger.log_scalar(f"{prefix}/{key}", float(value), step=int(entry["iteration"]))


def add_kl_bounds(p: argparse.ArgumentParser) -> None:
    """``--kl-bound`` and ``--covariance-kl-bound``: the M-step's optional trust regions."""
    p.add_argument("--kl-bound", type=positive_float, default=None,
                   help="bound KL(π_new ‖ π_old) of the M-step (off: the paper's REPS); with "
                        "--covariance-kl-bound, only the mean's part of it")
    p.add_argument("--covariance-kl-bound", type=positive_float, default=None,
                   help="a separate bound on the covariance's part of the KL (decoupled)")


def add_letter_options(p: argparse.ArgumentParser) -> None:
    """What the letter-writing scripts share: word, reward, via-points, ε, KL bounds, Σ floor."""
    p.add_argument("--word", default="robot", help="the word to write (printable ASCII)")
    p.add_argument("--reward", choices=["distance", "paper", "ink"], default="distance",
                   help="distance: minus the two-sided distance of pen and word (px); paper: "
                        "-1e4 / (overlap + 1), as the paper; ink: ink off the word costs too")
    p.add_argument("--via-points", type=at_least(1), default=30, help="number of via-points")
    p.add_argument("--via-variance", type=positive_float, default=1.0, help="σ_y in pixels²")
    p.add_argument("--epsilon", type=positive_float, default=1.0,
                   help="REPS's KL bound on the weights")
    add_kl_bounds(p)
    p.add_argument("--min-variance", type=non_negative_float, default=1e-6,
                   help="floor on the fitted covariance's diagonal (keeps it positive definite)")


def kl_bounds(args: argparse.Namespace) -> dict:
    """The :class:`vptorch.PolicySearch` keywords of :func:`add_kl_bounds`'s options."""
    return {"kl_bound": args.kl_bound, "covariance_kl_bound": args.covariance_kl_bound}


def parse(p: argparse.ArgumentParser, argv=None, *,
          within_iterations: dict[str, bool] | None = None) -> argparse.Namespace:
    """Parse, check what can be checked before anything runs, apply ``--quick``.

    ``within_iterations`` maps options that name iterations (``late``) to whether a default
    beyond ``--iterations`` is moved to the last one (else left out): see
    :func:`check_within_iterations`.
    """
    args = p.parse_args(argv)
    check_out(p, args.out)
    if hasattr(args, "word"):
        check_word(p, args)
    if args.quick:
        for key, value in args._quick.items():
            if getattr(args, key) == p.get_default(key):
                setattr(args, key, value)
    del args._quick
    for name, moved in (within_iterations or {}).items():
        check_within_iterations(p, args, name, moved=moved)
    _logging["kind"] = args.__dict__.pop("logger", "none")  # how to log is not what is run
    _ray["address"] = args.__dict__.pop("ray", None)
    _ray["script"] = sys._getframe(1).f_globals.get("__file__")  # the script calling parse
    _ray["argv"] = list(sys.argv[1:] if argv is None else argv)
    # A worker builds the starting policies with the driver's thread count: BLAS rounds by it.
    _ray["threads"] = torch.get_num_threads()
    return args


# Options that say how many trials to run, not what a trial is: a rerun with more extends.
EXTENDABLE = ("trials", "quick")


def checkpoint_paths(path: Path) -> list[Path]:
    """The per-trial checkpoints that :func:`run_trials` keeps beside ``path``."""
    return sorted(path.parent.glob(f"{path.stem}.*.ckpt.pt"))


def load_or_start(path: Path, experiment: str, config: dict, fresh: bool) -> dict:
    """The results so far if ``path`` holds this experiment with this config, else empty.

    Only the trial count may differ (a rerun with more trials extends the file). A file of
    another experiment or config is refused, naming what differs: it was replaced, so a
    rerun with one option changed (or ``--quick`` after a full run) lost the results.
    ``fresh`` starts over, and also removes the trials' checkpoints, so nothing of the old
    run is picked up.
    """
    if fresh:
        for checkpoint in checkpoint_paths(path):
            checkpoint.unlink()
    if path.exists() and not fresh:
        with open(path) as f:
            old = json.load(f)
        stored = {k: v for k, v in old.get("config", {}).items() if k not in EXTENDABLE}
        same = {k: v for k, v in config.items() if k not in EXTENDABLE}
        if old.get("experiment") == experiment and stored == same:
            old["config"] = config
            return old
        if old.get("experiment") != experiment:
            differing = f"experiment {old.get('experiment')!r}, not {experiment!r}"
        else:
            differing = ", ".join(f"{k}: {stored.get(k)!r} there, {same.get(k)!r} here"
                                  for k in sorted(set(stored) | set(same))
                                  if stored.get(k) != same.get(k))
        sys.exit(f"{path} holds another run ({differing}): pass --out for a new file, or "
                 "--fresh to replace it")
    return {"experiment": experiment, "config": config, "methods": {}}


def run_main(main: Callable) -> None:
    """Run a script's ``main``; Ctrl-C ends with a hint instead of a traceback."""
    try:
        main()
    except KeyboardInterrupt:
        print("\ninterrupted; rerun the same command to resume", file=sys.stderr)
        sys.exit(130)


def save(path: Path, results: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(results, f)
    os.replace(tmp, path)


def run_trials(results: dict, path: Path, methods: dict[str, Callable], *, trials: int,
               iterations: int, seed: int, on_trial: Callable | None = None,
               checkpoints: bool = False) -> dict:
    """Run ``trials`` trials of every method, saving after each; skip trials already done.

    ``methods[name](trial_seed)`` returns a :class:`vptorch.PolicySearch`; ``on_trial(name,
    trial, search, entry)`` may add fields to the method's entry (e.g. figure data). With
    ``checkpoints``, each trial also checkpoints after every iteration (beside ``path``), so
    even a trial interrupted half-way resumes where it stopped.
    """
    torch.set_num_threads(1)  # tiny problems: one thread is faster and steadier
    todo = [(name, t) for t in range(trials) for name in methods
            if t >= len(results["methods"].get(name, {}).get("rewards", []))]
    if _only:  # a Ray worker: this one trial
        todo = [(_only["name"], _only["trial"])]
    elif _ray["address"] is not None and todo:
        return _run_on_ray(results, path, todo)
    if not todo:
        print(f"{path}: all {trials} trials of {', '.join(methods)} already done "
              "(--trials N extends the run, --fresh starts over)")
    bar = tqdm(total=len(todo), desc=results["experiment"], unit="trial", disable=not todo)
    logger = make_logger(_logging["kind"], path, results["experiment"]) if todo else None
    start = time.perf_counter()
    for name, trial in todo:
        search = methods[name](seed + trial)
        checkpoint = None
        if checkpoints:
            checkpoint = path.with_name(f"{path.stem}.{name}.{trial}.ckpt.pt")
            # The checkpoint refuses to resume under another experiment's settings.
            config = {k: v for k, v in results["config"].items() if k not in EXTENDABLE}
            search.fingerprint["run_config"] = {"experiment": results["experiment"],
                                                "method": name, "config": config}
        search.run(iterations, progress=False, checkpoint=checkpoint)
        if _only:
            _only["history"] = search.history
        if logger is not None:
            log_history(logger, f"{name}/trial{trial}", search.history)
        entry = results["methods"].setdefault(name, {"samples": search.cumulative_samples,
                                                     "rewards": []})
        entry["rewards"].append(search.rewards)
        if on_trial is not None:
            on_trial(name, trial, search, entry)
        save(path, results)
        if checkpoint is not None:
            checkpoint.unlink(missing_ok=True)
        bar.update(1)
        bar.set_postfix(method=name, final=f"{search.rewards[-1]:.4g}")
    bar.close()
    results.setdefault("seconds", 0.0)
    results["seconds"] += time.perf_counter() - start
    save(path, results)
    if _only:  # a Ray worker stops here: the script's summary needs every trial
        raise _TrialDone
    return results


class _TrialDone(Exception):
    """A Ray worker's one trial is saved: leave the script's main."""


def _run_on_ray(results: dict, path: Path, todo: list) -> dict:
    """The trials ``todo`` as Ray tasks, merged into ``results`` in the serial order."""
    ray = start_ray(_ray["address"])
    remote = ray.remote(num_cpus=1)(remote_trial)
    argv = _worker_argv(_ray["argv"])
    jobs = [(name, trial, remote.remote(_ray["script"], argv, name, trial, _ray["threads"]))
            for name, trial in todo]
    logger = make_logger(_logging["kind"], path, results["experiment"])
    start = time.perf_counter()
    for name, trial, job in tqdm(jobs, desc=f"{results['experiment']} (Ray)", unit="trial"):
        fields, history = ray.get(job)
        entry = results["methods"].setdefault(name, {"samples": fields["samples"],
                                                     "rewards": []})
        for key, value in fields.items():
            # Per-trial fields hold one value in the worker; others (figure data of trial
            # 0, the samples axis) are taken as they are.
            if isinstance(value, list) and len(value) == 1 and key != "samples":
                entry.setdefault(key, []).append(value[0])
            elif key not in entry:
                entry[key] = value
        if logger is not None:
            log_history(logger, f"{name}/trial{trial}", history)
        save(path, results)
    results.setdefault("seconds", 0.0)
    results["seconds"] += time.perf_counter() - start
    save(path, results)
    return results


def start_ray(address: str, *paths: Path):
    """The ``ray`` module, connected: a local cluster (``"local"``) or the one at ``address``.

    Workers import this module (and ``paths``) from this checkout: on a cluster, the same
    path on every node (e.g. a shared file system). An initialised Ray is used as it is.
    """
    try:
        import ray
    except ImportError:
        sys.exit('--ray needs Ray: pip install -e ".[ray]"')
    if not ray.is_initialized():
        here = Path(__file__).resolve().parent
        python_path = os.pathsep.join([str(p) for p in (here, *paths)]
                                      + [os.environ.get("PYTHONPATH", "")])
        hint = ("start one with `ray start --head` and pass --ray auto, or pass --ray alone "
                "for a local one")
        _check_reachable(address, hint)
        try:
            ray.init(address=None if address == "local" else address, include_dashboard=False,
                     log_to_driver=False, runtime_env={"env_vars": {"PYTHONPATH": python_path}})
        except ConnectionError as err:  # --ray auto without a cluster: Ray's traceback
            sys.exit(f"--ray {address}: {str(err).splitlines()[0]} ({hint})")
    return ray


def _check_reachable(address: str, hint: str) -> None:
    """Exit naming ``address`` if it is HOST:PORT and nothing listens there: Ray itself
    retried for minutes without a word of progress (a closed port: over 200 s)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return  # "local", "auto" or a form Ray resolves itself
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        sys.exit(f"--ray {address}: nothing answers there ({err.strerror or err}); {hint}")


def _worker_argv(argv: list[str]) -> list[str]:
    """The script's options for a worker: without --ray, --logger and --out (set there)."""
    out, skip = [], 0
    for i, token in enumerate(argv):
        if skip:
            skip -= 1
            continue
        name = token.split("=", 1)[0]
        if name in ("--ray", "--logger", "--out", "--fresh"):
            if "=" not in token and name != "--fresh" and i + 1 < len(argv) and \
                    not argv[i + 1].startswith("--"):
                skip = 1
            continue
        out.append(token)
    return out


def remote_trial(script: str, argv: list[str], name: str, trial: int, threads: int = 1):
    """What a Ray worker runs: ``script``'s main for the one trial (name, trial).

    Returns the method's entry for that trial (per-trial lists of one value) and the
    search's history (for the driver's logger).
    """
    import importlib.util
    import tempfile

    torch.set_num_threads(threads)  # Ray sets 1; the driver's count reproduces its numbers
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "trial.json"
        spec = importlib.util.spec_from_file_location(f"_trial_{Path(script).stem}", script)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        _only.clear()
        _only.update(name=name, trial=trial)
        try:
            with contextlib.suppress(_TrialDone):  # raised once its one trial is saved
                module.main([*argv, "--out", str(out), "--no-plot"])
            fields = json.loads(out.read_text())["methods"][name]
            return fields, _only.get("history", [])
        finally:
            _only.clear()


def write_figures(out: Path, args) -> None:
    """Draw the results file's figures beside it (unless ``--no-plot``) and name them."""
    if args.no_plot:
        return
    from plot import plot_results

    for path in plot_results(out):
        print(f"figure: {path}")


def name_width(names) -> int:
    """The width that right-aligns every method name, at least 16: the scripts' lines about
    their methods keep their columns under any name (``via_points_position``)."""
    return max([16, *map(len, names)])


def summary(results: dict, *, at_samples: int | None = None) -> str:
    """One line per method: the mean ± std over trials of the final (and a budget's) reward."""
    import numpy as np

    lines = []
    width = name_width(results["methods"])
    for name, entry in results["methods"].items():
        R = np.asarray(entry["rewards"])
        line = (f"{name:>{width}}: initial {R[:, 0].mean():10.4g}   final {R[:, -1].mean():10.4g} "
                f"± {R[:, -1].std():.3g}   ({len(R)} trials)")
        if at_samples is not None:
            samples = np.asarray(entry["samples"])
            i = int(np.searchsorted(samples, at_samples, side="right") - 1)
            line += f"   at {samples[i]} samples {R[:, i].mean():10.4g}"
        lines.append(line)
    return "\n".join(lines)


def image_rows(image: torch.Tensor) -> list[str]:
    """A boolean image as compact JSON: one string of 0/1 per row."""
    return ["".join("1" if v else "0" for v in row) for row in image.tolist()]
