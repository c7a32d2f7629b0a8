"""Figures of the paper from results JSON files (PNG, written beside the JSON).

    python train/plot.py results/letters.json [more.json ...]

Dispatches on the file's ``experiment``: ``insertion`` → Fig 2, a 3-D view of the scene and
a MuJoCo rendering of the arm at its closest approach with the final tip paths (skipped with a
message where no OpenGL platform exists); ``letters`` → Figs 3–4, ``letters_late`` → Figs 5–6,
``letters_contextual`` → Fig 8; ``teach_letters`` (or a teaching log, ``.jsonl``) → Fig 7 for
every correction and the session's reward curve; ``teach_obstacle`` → the mixture before and
after each via-point.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen rendering; before mujoco loads

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _target(figure: dict) -> np.ndarray:
    return np.array([[c == "1" for c in row] for row in figure["target"]])


def _show_word(ax, figure, title):
    target = _target(figure)
    ax.imshow(target, cmap="Greys", alpha=0.35, interpolation="nearest")
    # The word's canvas, whatever the paths do: a wide policy's loops leave it.
    ax.set(title=title, xticks=[], yticks=[], xlim=(-0.5, target.shape[1] - 0.5),
           ylim=(target.shape[0] - 0.5, -0.5))


def _band(ax, x, R, color, label: str, *, quartiles: bool = False) -> None:
    """Curves R (trials, points) at x: mean ± std, or median and quartiles (for skewed
    rewards on a log axis, where a ± std band can cross into rewards no run had)."""
    if quartiles:
        low, middle, high = np.percentile(R, [25, 50, 75], axis=0)
    else:
        middle, std = R.mean(0), R.std(0)
        low, high = middle - std, middle + std
    ax.plot(x, middle, color=color, label=f"{label} ({len(R)} trials)")
    ax.fill_between(x, low, high, color=color, alpha=0.2)


def _curves(ax, results, names=None, labels=None, *, quartiles: bool = False, colors=None):
    """Each method's reward curve over trials (see :func:`_band`); ``colors`` maps a method
    to its colour where another figure of the run draws it (default: by position)."""
    for i, name in enumerate(names or results["methods"]):
        entry = results["methods"].get(name)
        if entry is None:  # a run of some methods only (e.g. --methods)
            continue
        label = (labels or {}).get(name, name.replace("_", " "))
        color = (colors or {}).get(name, COLORS[i % len(COLORS)])
        _band(ax, np.asarray(entry["samples"]), np.asarray(entry["rewards"]), color, label,
              quartiles=quartiles)
    ax.set(xlabel="samples", ylabel="reward of the mean policy")
    ax.grid(alpha=0.3)
    ax.legend()


def plot_letters(results: dict, stem: Path) -> list[Path]:
    figure, methods = results["figure"], results["methods"]
    fig, axes = plt.subplots(2, 2, figsize=(12, 5.5), constrained_layout=True)
    via = np.asarray(figure["via_points"])
    demo = np.asarray(figure["demonstration"])
    for row, (name, when) in enumerate((("initial_path", "initial"), ("final_path", "final"))):
        ax = axes[row, 0]
        _show_word(ax, figure, f"via-points: {when} mean trajectory")
        path = np.asarray(methods["via_points"][name])
        ax.plot(path[:, 0], path[:, 1], color=COLORS[0], lw=1.5)
        ax.plot(via[:, 0], via[:, 1], "k*", ms=6)
        ax = axes[row, 1]
        _show_word(ax, figure, f"continuous demonstration: {when} mean trajectory")
        if row == 0:
            ax.plot(demo[:, 0], demo[:, 1], "k--", lw=0.8, label="demonstration")
            ax.legend(loc="lower right", fontsize=8)
        path = np.asarray(methods["demonstration"][name])
        ax.plot(path[:, 0], path[:, 1], color=COLORS[1], lw=1.5)
    fig.suptitle("Fig 3: mean trajectories from via-points and from a continuous demonstration "
                 "(trial 0)")
    fig3 = _save(fig, stem, "_fig3.png")

    fig, ax = plt.subplots(figsize=(7, 5.2), constrained_layout=True)
    uncertain = results["config"].get("via_time_std", 0) > 0
    _curves(ax, results, ["via_points", "via_points_fixed_time", "demonstration"],
            {"via_points": "via-points, times stated as uncertain" if uncertain
             else "via-points", "demonstration": "continuous demonstration",
             "via_points_fixed_time": "via-points, their uncertain times taken as exact"},
            colors={"via_points": COLORS[0], "demonstration": COLORS[1],  # as in Fig 3
                    "via_points_fixed_time": COLORS[2]})
    method = {"pibb": ", PI^BB", "cmaes": ", CMA-ES"}.get(results["config"].get("method"), "")
    ax.set_title(f"Fig 4: letter writing, reward '{results['config'].get('reward', 'paper')}'"
                 f"{method} (mean ± std)")
    # Below the axes: inside, it covers a curve in some runs (the curves cross everywhere).
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.12), fontsize=8, frameon=False)
    fig4 = _save(fig, stem, "_fig4.png")
    return [fig3, fig4]


def plot_late(results: dict, stem: Path) -> list[Path]:
    figure, methods = results["figure"], results["methods"]
    shown = figure.get("shown", next(n for n in methods if n.startswith("late_")))
    entry = methods[shown]
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.2), constrained_layout=True)
    half = np.asarray(figure["via_points_at_start"])
    rest = np.asarray(figure["via_points_late"])
    for ax, key, title in ((axes[0], "initial_path", "initial policy (every second via-point)"),
                           (axes[1], "corrected_path",
                            f"after iteration {entry['added_at_iteration']}: the rest added")):
        _show_word(ax, figure, title)
        path = np.asarray(entry[key])
        ax.plot(path[:, 0], path[:, 1], color=COLORS[0], lw=1.5)
        ax.plot(half[:, 0], half[:, 1], "k*", ms=6)
        if key == "corrected_path":
            ax.plot(rest[:, 0], rest[:, 1], "r*", ms=6)
    fig.suptitle("Fig 5: late via-points (trial 0)")
    fig5 = _save(fig, stem, "_fig5.png")

    fig, ax = plt.subplots(figsize=(7, 5.2), constrained_layout=True)
    names = sorted(methods, key=lambda n: methods[n].get("added_at_iteration", 0))
    labels = {n: f"rest after {k} iteration{'s' if k != 1 else ''}"
              for n in names if n.startswith("late_")
              for k in [methods[n]["added_at_iteration"]]}
    labels |= {"all_at_start": "all at start", "half_only": "half only, never the rest"}
    _curves(ax, results, names, labels)
    config = results.get("config", {})
    prior = {"widened": f"widened first (ρ = {config.get('late_radius')})",
             "deformed": "deformed first",
             "deformed-posterior": "deformed first, the posterior's exploration",
             }.get(config.get("late_prior"), "")
    ax.set_title("Fig 6: the rest of the via-points added after k iterations\n"
                 f"{prior + '; ' if prior else ''}reward '{config.get('reward', 'paper')}'")
    # Below the axes, in two columns: inside, it covers the late curves' jumps.
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.12), fontsize=8, frameon=False,
              ncol=2)
    fig6 = _save(fig, stem, "_fig6.png")
    written = [fig5, fig6]
    finals = [n for n in names if "final_path" in methods[n]]
    if finals:  # the word each method ends with (runs from before it was stored have none)
        columns = 3
        rows = -(-len(finals) // columns)
        fig, axes = plt.subplots(rows, columns, figsize=(12, 2.1 * rows + 0.4),
                                 constrained_layout=True,
                                 squeeze=False)
        for ax, name in zip(axes.flat, finals, strict=False):
            entry = methods[name]
            _show_word(ax, figure, f"{labels.get(name, name)}: IoU {entry['final_iou'][0]:.2f}")
            path = np.asarray(entry["final_path"])
            ax.plot(path[:, 0], path[:, 1], color=COLORS[0], lw=1.2)
        for ax in axes.flat[len(finals):]:
            ax.axis("off")
        title = "The final mean policy of every method (trial 0)"
        fig.suptitle(f"{title}: {prior}" if prior else title)
        written.append(_save(fig, stem, "_words.png"))
    return written


def plot_contextual(results: dict, stem: Path) -> list[Path]:
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    _curves(ax, results, ["contextual_reps", "single_context"],
            {"contextual_reps": "contextual REPS, random rotation and scale",
             "single_context": "REPS, one context"})
    ax.set_title("Fig 8: contextual via-point models (mean over fresh contexts)")
    fig8 = _save(fig, stem, "_fig8.png")
    paths = [fig8]
    figure = results.get("figure")
    if figure and "examples" in figure:
        examples = figure["examples"]
        fig, axes = plt.subplots(1, len(examples), figsize=(3.2 * len(examples), 3.4),
                                 constrained_layout=True)
        for ax, ex in zip(np.atleast_1d(axes), examples, strict=False):
            ax.imshow(_target({"target": ex["target"]}), cmap="Greys", alpha=0.35)
            for key, color in (("initial_path", COLORS[1]), ("final_path", COLORS[0])):
                path = np.asarray(ex[key])
                ax.plot(path[:, 0], path[:, 1], color=color, lw=1.2, label=key.split("_")[0])
            ax.set(xticks=[], yticks=[], title=ex["label"])
        np.atleast_1d(axes)[0].legend(loc="lower left", fontsize=8)
        extra = _save(fig, stem, "_contexts.png")
        paths.append(extra)
    return paths


def _box_edges(ax, box):
    cx, cy = box["center"]
    hx, hy, hz = box["half_size"]
    h, top = box["hole"], 2 * hz
    xs, ys = (cx - hx, cx + hx), (cy - hy, cy + hy)
    for z in (0.0, top):
        ax.plot([xs[0], xs[1], xs[1], xs[0], xs[0]], [ys[0], ys[0], ys[1], ys[1], ys[0]], z,
                color="0.4", lw=0.8)
    for x in xs:
        for y in ys:
            ax.plot([x, x], [y, y], [0, top], color="0.4", lw=0.8)
    ax.plot([cx - h, cx + h, cx + h, cx - h, cx - h], [cy - h, cy - h, cy + h, cy + h, cy - h],
            top, color="k", lw=1.2)


def _label_symlog_axis(ax, min_gap: float = 0.045) -> None:
    """Plain-number ticks at 1-2-5 steps on a negative symlog axis.

    Its own locator labels decades only: a run from −70 to −1 showed one tick (−10¹). Ticks
    closer than ``min_gap`` of the axis height to a kept one are dropped, decades and 0
    kept first (on a wide axis the linear part |y| < 10 is thin, and −1 would sit on 0).
    """
    lo, hi = ax.get_ylim()
    nice = [-m * 10**e for e in range(6, 0, -1) for m in (5, 2, 1)] + [-5, -1, 0]
    candidates = [t for t in nice if lo <= t <= hi]
    to_axes = ax.transScale + ax.transLimits  # data → axes fraction, for y
    height = {t: to_axes.transform((0, t))[1] for t in candidates}

    def priority(t):  # 0 and decades first, then 5s, then 2s and −1
        lead = int(f"{abs(t):.0e}"[0])
        decade = t == 0 or (abs(t) >= 10 and lead == 1)
        return (0 if decade else 1 if lead == 5 else 2, abs(t))

    kept = []
    for t in sorted(candidates, key=priority):
        if all(abs(height[t] - height[k]) >= min_gap for k in kept):
            kept.append(t)
    kept.sort()
    ax.set_yticks(kept, [f"{t:g}".replace("-", "\N{MINUS SIGN}") for t in kept])
    ax.set_ylim(lo, hi)


def plot_insertion(results: dict, stem: Path) -> list[Path]:
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    kind = results["config"].get("via_point", "joint")
    # The order (hence the colours) of the scene and the rendering: without is orange there.
    _curves(ax, results, [n for n in ("via_points", "no_via_points", "via_points_position")
                          if n in results["methods"]],
            {"via_points": "with the via-point (" + ("tip position and peg down"
                                                    if kind == "cartesian" else "joint angles")
                           + ")",
             "via_points_position": "with the via-point (tip position only)",
             "no_via_points": "without"}, quartiles=True)
    ax.set_yscale("symlog", linthresh=10)  # the paper's axis: linear in [-10, 10], log outside
    _label_symlog_axis(ax)
    ax.set(ylabel="reward of the mean policy [−cm²]")
    ax.set_title("Fig 2: peg insertion (median and quartiles over trials)")
    fig2 = _save(fig, stem, "_fig2.png")

    scene = results["scene"]
    fig = plt.figure(figsize=(7, 6), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    _box_edges(ax, scene["box"])
    gx, gy, gz = scene["goal"]
    ax.scatter([gx], [gy], [gz], color="r", s=30, label="goal")
    for i, name in enumerate(("via_points", "no_via_points", "via_points_position")):
        path = np.asarray(results["methods"].get(name, {}).get("tip_path", []))
        if len(path):
            ax.plot(path[:, 0], path[:, 1], path[:, 2], color=COLORS[i], lw=1.5,
                    label=f"{name.replace('_', ' ')}: final tip path (trial 0)")
    ax.scatter([0], [0], [0], color="k", marker="^", s=40, label="arm base")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="arm base, box and tip paths")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_box_aspect((1, 1, 0.8))
    scene_png = _save(fig, stem, "_scene.png")
    written = [fig2, scene_png]
    render_png = _render_insertion(results, stem)
    if render_png is not None:
        written.append(render_png)
    return written


def _box_section(ax, box) -> None:
    """The box cut at y = its centre, seen from the side (x, z): the parts of the simulated
    box (``BoxGeometry.parts``) that the cut meets, the side walls and the holed lid."""
    from vptorch.envs.insertion import BoxGeometry

    geometry = BoxGeometry(**{k: tuple(v) if isinstance(v, list) else v
                              for k, v in box.items()})
    for (x, y, z), (hx, hy, hz) in geometry.parts():
        if abs(y - geometry.center[1]) <= hy:
            ax.add_patch(plt.Rectangle((x - hx, z - hz), 2 * hx, 2 * hz, color="burlywood",
                                       ec="0.4"))


def plot_insertion_late(results: dict, stem: Path) -> list[Path]:
    methods, scene = results["methods"], results["scene"]
    late = [n for n in methods if n.startswith("late_")]
    labels = {"hole_only": "never corrected"} | {
        n: f"corrected: {n.removeprefix('late_')}" for n in late}
    # Priors that changed nothing (widening by λ = 0) draw one curve, named for all of them.
    curves = []
    for name in ["hole_only", *late]:
        twin = next((c for c in curves if methods[c]["rewards"] == methods[name]["rewards"]),
                    None)
        if twin is None:
            curves.append(name)
        else:
            labels[twin] += f" = {name.removeprefix('late_')} (the same runs)"
    fig, ax = plt.subplots(figsize=(7.5, 5.2), constrained_layout=True)
    _curves(ax, results, curves, labels, quartiles=True)
    k = next((methods[n]["added_at_iteration"] for n in late), None)
    if k is not None:
        ax.axvline(k * results["config"]["samples"], color="0.5", ls=":", lw=1)
    ax.set_yscale("symlog", linthresh=10)
    _label_symlog_axis(ax)
    ax.set(ylabel="reward of the mean policy [−cm²]")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.12), fontsize=8, frameon=False)
    ax.set_title("Peg insertion, a correction in the shaft after iteration "
                 f"{k} (median, quartiles)")
    rewards_png = _save(fig, stem, "_rewards.png")

    fig, axes = plt.subplots(1, len(late), figsize=(3.2 * len(late), 4.0),
                             constrained_layout=True, sharey=True, squeeze=False)
    hole, target = np.asarray(scene["hole_via_point"]), np.asarray(scene["correction"])
    before = np.asarray(methods["hole_only"]["tip_path"])
    for ax, name in zip(axes[0], late, strict=True):
        _box_section(ax, scene["box"])
        ax.plot(before[:, 0], before[:, 2], color="0.6", lw=1.2, label="never corrected")
        for key, style, label in (("corrected_tip_path", "--", "right after the correction"),
                                  ("tip_path", "-", "final")):
            path = np.asarray(methods[name][key])
            ax.plot(path[:, 0], path[:, 2], style, color=COLORS[0], lw=1.4, label=label)
        ax.plot(*hole[[0, 2]], "k^", ms=6, label="hole via-point (t = 0.5 s)")
        ax.plot(*target[[0, 2]], "r*", ms=10, label="correction (t = 0.8 s)")
        ax.plot(scene["goal"][0], scene["goal"][2], "go", ms=5, label="goal")
        ax.set(xlim=(0.33, 0.77), ylim=(0.15, 0.5), aspect="equal", xlabel="x [m]",
               title=f"corrected: {name.removeprefix('late_')}")
    axes[0, 0].set_ylabel("z [m]")
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=6,
               fontsize=7, frameon=False)
    fig.suptitle("Trial 0's mean tip path over the box, seen from the side (MuJoCo roll-outs)")
    paths_png = _save(fig, stem, "_paths.png")
    return [rewards_png, paths_png]


def _render_insertion(results: dict, stem: Path, title: str | None = None) -> Path | None:
    """The arm (via-point method, trial 0) at its closest approach, and both final tip paths."""
    pose = results["methods"].get("via_points", {}).get("arm_pose")
    if pose is None:
        return None
    from vptorch.envs import render_insertion

    methods = results["methods"]
    names = [n for n in ("via_points", "no_via_points") if "tip_path" in methods.get(n, {})]
    paths = [methods[n]["tip_path"] for n in names]
    colors = [matplotlib.colors.to_rgba(COLORS[i]) for i in range(len(names))]
    # Two cameras: a path in front of the box seems to cross it from one side alone.
    views = (("from the side", {}),
             ("from above", {"elevation": -85.0, "azimuth": 135.0, "distance": 2.2}))
    try:
        images = [render_insertion(results["scene"]["box"], pose, paths, colors=colors,
                                   width=640, height=480, **camera) for _, camera in views]
    except RuntimeError as err:
        print(f"no MuJoCo rendering: {err}", file=sys.stderr)
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12.8, 5.0), constrained_layout=True)
    for ax, image, (view, _) in zip(axes, images, views, strict=True):
        ax.imshow(image)
        ax.set(xticks=[], yticks=[], xlabel=view)
    if title is None:  # name only the paths drawn (a via-point-only run has no orange one)
        drawn = ", ".join(f"{colour} {label}" for colour, label, name in (
            ("blue", "with the via-point", "via_points"),
            ("orange", "without", "no_via_points")) if name in names)
        title = (f"arm at its closest approach (with the via-point, trial 0)\n"
                 f"final tip paths: {drawn}")
    fig.suptitle(title)
    return _save(fig, stem, "_render.png", dpi=100)


def plot_teaching(results: dict, stem: Path) -> list[Path]:
    """Fig 7 for every correction of a replayed teaching session, and its reward curve."""
    figure = results["figure"]
    corrections = [c for c in figure["corrections"] if c["iteration"] >= 1]
    written = []
    if corrections:
        cols = min(3, len(corrections))
        rows = math.ceil(len(corrections) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 2.4 * rows + 0.6),
                                 constrained_layout=True, squeeze=False)
        for ax, c in zip(axes.flat, corrections, strict=False):
            _show_word(ax, figure, f"after iteration {c['iteration']}: correction at "
                                   f"t = {c['time']:.2f} s")
            before, after = np.asarray(c["before"]), np.asarray(c["after"])
            ax.plot(before[:, 0], before[:, 1], color="0.35", lw=1.2, ls="--", label="before")
            ax.plot(after[:, 0], after[:, 1], color=COLORS[0], lw=1.5, label="after")
            ax.plot(*c["position"], marker="o", color=COLORS[3], ms=7, label="via-point")
        for ax in list(axes.flat)[len(corrections):]:
            ax.axis("off")
        axes.flat[0].legend(loc="lower right", fontsize=7)
        fig.suptitle("Fig 7: the policy's mean before and after each interactive correction")
        fig7 = _save(fig, stem, "_fig7.png")
        written.append(fig7)
    fig, axes = plt.subplots(1, 2, figsize=(12, 3.4), constrained_layout=True,
                             gridspec_kw={"width_ratios": [1.6, 1]})
    _show_word(axes[0], figure, "final mean trajectory of the session")
    final = np.asarray(figure["final_path"])
    axes[0].plot(final[:, 0], final[:, 1], color=COLORS[0], lw=1.5)
    entry = results["methods"]["teacher"]
    axes[1].plot(entry["samples"], -np.asarray(entry["rewards"][0]), color=COLORS[2],
                 marker=".")
    axes[1].set(xlabel="samples", ylabel="−reward of the mean (log)", yscale="log",
                title=f"reward, final IoU with the word {entry['final_iou'][0]:.2f}")
    axes[1].grid(alpha=0.3)
    session_png = _save(fig, stem, "_session.png")
    return [*written, session_png]


def _obstacle(ax, fig: dict) -> None:
    """The disc, or the wall with its two gaps, of a multimodal run's figure data."""
    if "wall" not in fig:
        ax.add_patch(plt.Circle(fig["center"], fig["radius"], color="0.5", alpha=0.6))
        return
    from vptorch.envs import GapsTask

    for low, high in GapsTask.wall_pieces(fig["gaps"], -0.6, 0.6):
        ax.add_patch(plt.Rectangle((fig["wall"] - 0.012, low), 0.024, high - low,
                                   color="0.35", alpha=0.8))


def plot_multimodal(results: dict, stem: Path) -> list[Path]:
    """Both solutions with ±2σ (mixture, trial 0), the via-point's choice, the curves."""
    fig = results["figure"]
    methods = results["methods"]
    window = "t ∈ [{:g}, {:g}]".format(*fig.get("via_window", (0.2, 0.8)))
    ylim = (-0.4, 0.4) if "wall" in fig else (-0.6, 0.6)  # the gaps are narrow: closer in
    rescue = methods.get("mixture_window_via_point_fallback", {}).get("rescue")
    panels = [("mixture", "mixture: the components after learning"),
              ("mixture_via_point", "the via-point picks the upper one")]
    if rescue is not None:
        panels.append(("rescue", f"none above (trial {rescue['trial']}): the fallback, "
                                 f"via-point at {window}"))
    figure, axes = plt.subplots(1, len(panels) + 1, figsize=(5 * len(panels) + 5, 4),
                                constrained_layout=True)
    for ax, (name, title) in zip(axes, panels, strict=False):
        entry = rescue if name == "rescue" else methods[name]
        weights = entry["weights"] if name == "rescue" else entry["weights"][0]
        for k, (path, std) in enumerate(zip(entry["mean_paths"], entry["std_paths"],
                                            strict=True)):
            path, std = np.asarray(path), np.asarray(std)
            color = COLORS[k % len(COLORS)]
            ax.fill_between(path[:, 0], path[:, 1] - 2 * std[:, 1], path[:, 1] + 2 * std[:, 1],
                            color=color, alpha=0.15)
            ax.plot(path[:, 0], path[:, 1], color=color, lw=1.5 + 2.5 * weights[k],
                    label=f"component {k}, weight {weights[k]:.2f}")
        _obstacle(ax, fig)
        if name == "mixture_via_point":
            # The via-point is a place at a time: a dot marks where each mean is at that time
            # (a path can pass near the star in space, but at another time).
            via_time = fig.get("via_time", 0.5)  # results written before it was stored
            at = via_time / fig.get("duration", 1.0)
            for k, path in enumerate(entry["mean_paths"]):
                path = np.asarray(path)
                u = np.linspace(0.0, 1.0, len(path))
                ax.plot(np.interp(at, u, path[:, 0]), np.interp(at, u, path[:, 1]), "o",
                        color=COLORS[k % len(COLORS)], mec="k", ms=6,
                        label=f"each mean at t = {via_time:g} s" if k == 0 else None)
        if name != "mixture":
            ax.plot(*fig["via_point"], "k*", ms=12, label="via-point")
        ax.set(title=title, xlabel="x", ylabel="y", aspect="equal", xlim=(-0.1, 1.1),
               ylim=ylim)
        ax.legend(fontsize=7, loc="lower right")
    weights = np.asarray(methods["mixture_via_point"]["weights_over_iterations"])
    for k in range(weights.shape[1]):  # equal weights overlap: wider first, dashed after
        axes[-1].plot(np.arange(1, len(weights) + 1), weights[:, k], color=COLORS[k],
                      lw=1.0 + 2.0 * (weights.shape[1] - 1 - k) / max(weights.shape[1] - 1, 1),
                      ls=("-", "--", "-.", ":")[k % 4], label=f"component {k}")
    axes[-1].axvline(results["config"]["via_after"], color="k", ls="--", lw=0.8)
    axes[-1].set(title="weights, trial 0 (black line: the via-point)",
                 xlabel="iteration", ylabel="weight", ylim=(-0.05, 1.05))
    axes[-1].legend(fontsize=7)
    out = _save(figure, stem, "_modes.png")
    curve, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for i, (name, key, label) in enumerate((
            ("single", "rewards", "one Gaussian (REPS): its mean"),
            ("mixture", "best_component_rewards", "mixture: its best component's mean"),
            ("mixture_via_point", "rewards", "mixture + via-point: its heaviest component"),
            ("mixture_via_point_fallback", "rewards", "the same, the prior as fallback"),
            ("mixture_window_via_point", "rewards", f"via-point at {window}"),
            ("mixture_window_via_point_fallback", "rewards",
             f"via-point at {window}, the prior as fallback"))):
        if name not in methods:  # results written before the fallback existed
            continue
        entry = methods[name]
        # −reward spans decades on a log axis: median and quartiles.
        _band(ax, np.asarray(entry["samples"]), -np.asarray(entry[key]), COLORS[i], label,
              quartiles=True)
    ax.set(yscale="log", xlabel="samples", ylabel="−reward (log; lower is better)",
           title="median and quartiles over trials")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out_curve = _save(curve, stem, "_rewards.png")
    from multimodal import SINGLE  # the script's labels of its single-Gaussian methods

    singles = [(n, label) for n, label in SINGLE.items() if "final_paths" in methods.get(n, {})]
    if not singles:  # results written before the paths were kept
        return [out, out_curve]
    columns = 3 if len(singles) > 4 else len(singles)  # five in a row are too small to read
    rows = -(-len(singles) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.1 * rows + 0.3),
                                constrained_layout=True, squeeze=False)
    for ax in axes.flat[len(singles):]:
        ax.axis("off")
    goals = results.get("goals", {})
    for ax, (name, label) in zip(axes.flat, singles, strict=False):
        for path, side in zip(methods[name]["final_paths"], methods[name]["sides"],
                              strict=True):
            path = np.asarray(path)
            ax.plot(path[:, 0], path[:, 1], color=COLORS[0] if side[0] > 0 else COLORS[1],
                    lw=0.8, alpha=0.7)
        _obstacle(ax, fig)
        if "start_path" in methods[name]:  # imitated from demonstrations of both sides
            for k, demo in enumerate(methods[name]["demonstration_paths"]):
                demo = np.asarray(demo)
                ax.plot(demo[:, 0], demo[:, 1], color="0.3", lw=0.6, ls=":",
                        label="trial 0's demonstrations" if k == 0 else None)
            start = np.asarray(methods[name]["start_path"])
            ax.plot(start[:, 0], start[:, 1], "k--", lw=1.4, label="their imitation (start)")
            ax.legend(fontsize=7, loc="lower right")
        between = goals.get(f"{name}_ends_between_the_modes")
        note = "" if between is None else f": {100 * between:.0f} % end between the modes"
        ax.set(xlabel="x", ylabel="y", aspect="equal", xlim=(-0.1, 1.1), ylim=ylim)
        ax.set_title(f"{label}{note}", fontsize=10)
    figure.suptitle(f"One Gaussian: the final mean path of each of "
                    f"{len(methods['single']['sides'])} trials (blue: above, orange: below)")
    return [out, out_curve, _save(figure, stem, "_single.png")]


def plot_teach_obstacle(results: dict, stem: Path) -> list[Path]:
    """A replayed obstacle session: the mixture's components at the start, before and after
    each via-point, and at the end (line opacity = weight), and the reward."""
    fig_data = results["figure"]
    stages = [("start", fig_data["initial"], None)]
    for c in fig_data["corrections"]:
        stages.append((f"iteration {c['iteration']}: before the via-point", c["before"], None))
        stages.append((f"after it (t = {c['time']:.2f} s)", c["after"], c["position"]))
    stages.append((f"end ({results['digest']['iterations']} iterations)", fig_data["final"],
                   None))
    figure, axes = plt.subplots(1, len(stages) + 1, figsize=(3.3 * (len(stages) + 1), 3.4),
                                constrained_layout=True)
    for ax, (title, parts, via) in zip(axes, stages, strict=False):
        _obstacle(ax, fig_data)
        for k, (path, w) in enumerate(zip(parts["paths"], parts["weights"], strict=True)):
            path = np.asarray(path)
            ax.plot(path[:, 0], path[:, 1], color=COLORS[k % len(COLORS)], lw=2,
                    alpha=max(w, 0.15), label=f"{k}: w = {w:.2f}")
        if via is not None:
            ax.plot(*via, "k*", ms=12)
        ax.set(title=title, xlabel="x", ylabel="y", aspect="equal", xlim=(-0.1, 1.1),
               ylim=(-0.6, 0.6))
        ax.title.set_fontsize(9)
        ax.legend(fontsize=6, loc="lower right")
    teacher = results["methods"]["teacher"]
    ax = axes[-1]
    # −reward spans decades (a collision's −23 to a detour's −0.3): a log axis, lower better.
    ax.plot(teacher["samples"], -np.asarray(teacher["rewards"][0]), "o-", color="#2f9e44", ms=3)
    for c in fig_data["corrections"]:
        ax.axvline(teacher["samples"][c["iteration"]], color="k", ls="--", lw=0.8)
    ax.set(xlabel="samples", ylabel="−reward, heaviest mean (log)",
           yscale="log", title="reward (dashed: the via-point)")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    return [_save(figure, stem, "_session.png")]


def plot_teach_insertion(results: dict, stem: Path) -> list[Path]:
    """A replayed arm session: the tip paths before and after, the via-points, the reward."""
    methods, scene = results["methods"], results["scene"]
    fig = plt.figure(figsize=(12, 4.8), constrained_layout=True)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    _box_edges(ax, scene["box"])
    ax.scatter(*scene["goal"], color="g", s=30, label="goal")
    for name, style, label in (("prior", dict(color="0.5", ls="--"), "the prior's mean"),
                               ("teacher", dict(color=COLORS[0], lw=1.8), "after teaching")):
        path = np.asarray(methods[name]["tip_path"])
        ax.plot(path[:, 0], path[:, 1], path[:, 2], label=f"tip path: {label}", **style)
    for i, via in enumerate(results["via_points"]):
        kind = "pose" if "orientation" in via else "position"
        ax.scatter(*via["position"], color=COLORS[3], s=40,
                   label="via-points" if i == 0 else None)
        ax.text(*via["position"], f" t={via['time']:.2f} ({kind})", fontsize=7)
    ax.scatter([0], [0], [0], color="k", marker="^", s=40, label="arm base")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="simulated tip paths")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_box_aspect((1, 1, 0.8))
    ax = fig.add_subplot(1, 2, 2)
    teacher = methods["teacher"]
    ax.plot(teacher["samples"], -np.asarray(teacher["rewards"][0]), color=COLORS[2], marker=".")
    ax.set(xlabel="roll-outs", ylabel="−reward of the mean [cm², log]", yscale="log",
           title=f"reward; the tip ends {100 * teacher['final_distance'][0]:.2f} cm from the goal")
    ax.grid(alpha=0.3)
    out = _save(fig, stem, "_scene.png")
    written = [out]
    render = _render_insertion({"methods": {"via_points": teacher}, "scene": scene}, stem,
                               "the arm at its closest approach after teaching\n"
                               "(MuJoCo; blue: the simulated tip path)")
    if render is not None:
        written.append(render)
    return written


def _save(fig, stem: Path, suffix: str, dpi: int = 110) -> Path:
    """Write ``fig`` beside the results as STEM + ``suffix`` and close it; the path."""
    out = stem.with_name(stem.name + suffix)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


PLOTS = {"teach_letters": plot_teaching, "teach_insertion": plot_teach_insertion,
         "teach_obstacle": plot_teach_obstacle,
         "multimodal": plot_multimodal, "insertion": plot_insertion,
         "insertion_late": plot_insertion_late, "letters": plot_letters,
         "letters_late": plot_late, "letters_contextual": plot_contextual}


class ResultsError(ValueError):
    """A results file that cannot be drawn: not JSON, of no known experiment, or lacking a
    field its figures need."""


def plot_results(path) -> list[Path]:
    """Write the figures for one results file; returns the PNG paths."""
    path = Path(path)
    if path.suffix == ".jsonl":  # a teaching log: replay it, then draw (as teach.py does)
        import teach

        return [Path(p) for p in teach.plot_log(path)]
    with open(path) as f:
        try:
            results = json.load(f)
        except ValueError as err:
            raise ResultsError(f"{path} is not JSON ({err})") from None
    experiment = results.get("experiment") if isinstance(results, dict) else None
    if experiment not in PLOTS:
        raise ResultsError(f"{path}: no figures for experiment {experiment!r}; "
                         f"known: {sorted(PLOTS)}")
    try:
        return PLOTS[experiment](results, path.with_suffix(""))
    except (KeyError, IndexError) as err:
        raise ResultsError(f"{path} lacks {err}, which the figures of experiment "
                         f"{experiment!r} draw (a file edited, or of another version?)") from err


def main(argv=None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("results", nargs="+", type=Path,
                        help="results JSON files of train/, or teaching logs (.jsonl)")
    args = parser.parse_args(argv)
    for path in args.results:
        if not path.is_file():
            parser.error(f"{path} is not a file")
    from vptorch.teach import TeachingError

    for path in args.results:
        try:
            pngs = plot_results(path)
        except (ResultsError, TeachingError) as err:  # a damaged file: said, no traceback
            sys.exit(f"plot.py: error: {err}")
        for png in pngs:
            print(png)


if __name__ == "__main__":
    main()
