"""Every Python snippet of the README, docs/guide.md and docs/results.md runs on its own, as
written, in a fresh process."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
GUIDE = README.parent / "docs" / "guide.md"
RESULTS = README.parent / "docs" / "results.md"  # its derivations' snippets check by assert
SNIPPETS = [(path.name, snippet) for path in (README, GUIDE, RESULTS)
            for snippet in re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)]


def test_the_readme_is_a_short_guide_with_the_two_commands_first():
    text = README.read_text()
    assert len(text.splitlines()) <= 150
    first = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1)
    commands = [line for line in first.splitlines() if line and not line.startswith("#")]
    assert commands == [
        "pip install torch==2.13.0 && pip install -e . && python train/letters.py --quick",
        'pip install torch==2.13.0 && pip install -e ".[test]" && python -m pytest -q',
    ]


@pytest.mark.parametrize(("source", "snippet"), SNIPPETS,
                         ids=[f"{name}-{i}" for i, (name, _) in enumerate(SNIPPETS)])
def test_snippet_runs_alone(source, snippet, tmp_path):
    """The README's and the docs' snippets (the docs' check their claims by assert)."""
    script = tmp_path / "snippet.py"
    script.write_text(snippet)
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not list(tmp_path.glob("results")), "a snippet must not write into results/"


def _final_cost(entry) -> float:
    """The cost of the mean at the end, averaged over trials (the tables' figure)."""
    return -sum(curve[-1] for curve in entry["rewards"]) / len(entry["rewards"])


def test_the_matched_budget_table_names_the_best_methods_of_the_stored_runs():
    """The README's table of every method at matched budgets, recomputed from
    ``results/reference/policy_search*.json``: its CMA-ES costs, and which method is best
    without and with the teacher's via-points (it named PI^BB best without them on the
    letters, 4.41, where REPS's cost is 2.67)."""
    import json

    reference = README.parent / "results" / "reference"
    tasks = {}
    for name in ("policy_search.json", "policy_search_envs.json"):
        tasks |= json.loads((reference / name).read_text())["tasks"]
    names = {"reps": "REPS", "reps_kl": "REPS-KL", "cmaes": "CMA-ES", "pibb": "PI^BB",
             "creps": "C-REPS", "creps_kl": "C-REPS-KL"}
    table = README.read_text().split("Every method at matched budgets")[1]
    rows = {"dmpbbo via-point": ["viapoint_1d", "viapoint_2d"], "letters": ["letters"],
            "insertion": ["insertion"], "contextual sphere": ["contextual_sphere"]}
    for label, keys in rows.items():
        line = next(row for row in table.splitlines() if row.startswith(f"| {label}"))
        _, cmaes, without, with_ = (cell.strip() for cell in line.strip("|").split("|"))
        numbers = [float(x) for x in re.findall(r"\d+\.\d+", cmaes.split("(")[0])]
        assert numbers == [float(f"{_final_cost(tasks[k]['methods']['cmaes']):.3g}")
                           for k in keys], label
        for cell, teacher in ((without, False), (with_, True)):
            best = {}  # per task of the row: its best method's name and cost
            for k in keys:
                costs = {m: _final_cost(e) for m, e in tasks[k]["methods"].items()
                         if m.endswith("+via_points") == teacher}
                if costs:
                    best[k] = min(costs, key=costs.get), min(costs.values())
            if not best:
                assert cell.startswith("no teacher"), label
                continue
            for k, (method, _) in best.items():
                shown = names[method.removesuffix("+via_points")] + ("+vp" if teacher else "")
                assert cell.split()[0] == shown, (label, k, cell, method)
            values = [float(x) for x in re.findall(r"\d+\.\d+", cell.split("(")[0])]
            if values:  # the best's cost, one per task of the row
                assert values == [float(f"{cost:.3g}") for _, cost in best.values()], label


def _stored(name: str) -> dict:
    import json

    return json.loads((README.parent / "results" / "reference" / f"{name}.json").read_text())


def _num(x: float, digits: int) -> str:
    """As the README writes it: a real minus sign."""
    return f"{x:.{digits}f}".replace("-", "−")


def _mean(values) -> float:
    return sum(values) / len(values)


def test_the_results_table_gives_the_stored_runs_figures():
    """The README's results table, phrase by phrase, rebuilt from the reference JSONs it
    names: a rerun of one of them that moves a figure fails here until the README says so."""
    phrases = []
    for name, prefix, unit in (("letters", "via-points ", ""), ("letters_distance", "", " px")):
        methods = _stored(name)["methods"]
        ours = methods["via_points"]["rewards"]
        theirs = [curve[-1] for curve in methods["demonstration"]["rewards"]]
        wins = _mean([a[-1] > b for a, b in zip(ours, theirs, strict=True)])
        iou = _mean(methods["via_points"]["final_iou"])
        phrases.append(f"{prefix}{_num(_mean([c[0] for c in ours]), 2)} → "
                       f"{_num(_mean([c[-1] for c in ours]), 2)}{unit}, win {100 * wins:.0f} %, "
                       f"IoU {iou:.2f}")
    iou = _mean(_stored("letters_distance_pibb_30it_seeds300")["methods"]["via_points"]
                ["final_iou"])
    phrases.append(f"(PI^BB for 30 iterations: {iou:.3f})")
    for name, label in (("letters_late", "final gain"), ("letters_late_distance", "|")):
        gains = _stored(name)["gains"]
        phrases.append(f"{label} " + ", ".join(
            f"{gains[f'late_{k}']['final_gain']:+.1f}".replace("-", "−") for k in (1, 3, 6, 9)))
    for name, method, label in (("insertion_cartesian_seeds300", "via_points", "peg down)"),
                                ("insertion_cartesian_seeds300", "via_points_position",
                                 "tip position only"),
                                ("insertion_joint_seeds300", "via_points", "joint via-point")):
        distance = sorted(_stored(name)["methods"][method]["final_distance"])
        within = sum(d < 0.02 for d in distance)
        median = 100 * (distance[len(distance) // 2 - 1] + distance[len(distance) // 2]) / 2
        phrases.append(f"{label} {within} / {len(distance)}" + (" within 2 cm, median" if
                                                                "peg" in label else ",")
                       + f" {median:.2f} cm")
    goals = _stored("multimodal")["goals"]
    phrases.append(f"both kept in {100 * goals['mixture_keeps_both_solutions']:.0f} % of 20 "
                   "trials")
    text = README.read_text()
    for phrase in phrases:
        assert phrase in text, phrase


def test_the_late_via_point_table_gives_the_stored_runs_gains():
    """docs/results.md's table of late via-points: each row's final gains at k = 1, 3, 6, 9
    (and with the distance reward the final IoU), from the JSON the row names (it gave
    +2.19 and +1.73 for the exact posterior, whose runs give +2.18 and +1.72)."""
    text = RESULTS.read_text()
    table = text[text.index("| late via-points after k = | 1 | 3 | 6 | 9 |"):]
    rows = [row for row in table.split("\n\n")[0].splitlines()[2:]]
    assert len(rows) == 9
    for row in rows:
        stem = re.search(r"`(?:…_|)(letters_late\w*?|\w+?)\.json`", row).group(1)
        name = stem if stem.startswith("letters_late") else f"letters_late_{stem}"
        results = _stored(name)
        cells = []
        for k in (1, 3, 6, 9):
            cell = f"{results['gains'][f'late_{k}']['final_gain']:+.2f}".replace("-", "−")
            if "distance" in name:
                iou = _mean(results["methods"][f"late_{k}"]["final_iou"])
                cell += f" ({'IoU ' if k == 1 and name.endswith('distance') else ''}{iou:.2f})"
            cells.append(cell)
        shown = [cell.strip().strip("*") for cell in row.strip("|").split("|")[1:]]
        assert shown == cells, (name, shown, cells)


def test_the_timing_table_gives_the_stored_runs_rewards():
    """docs/results.md's table of via-points whose time the teacher does not know: each S's
    rewards and IoUs, and the uncertain variant's wins, from ``letters_distance_timing_*``
    (it gave −3.47 for S = 0.02's start, −3.465 in the run)."""
    text = RESULTS.read_text()
    table = text[text.index("| S | via-points, time stated uncertain |"):].split("\n\n")[0]
    rows = table.splitlines()[2:]
    assert [row.split("|")[1].strip() for row in rows] == ["0", "0.005", "0.01", "0.02", "0.05"]

    def moves(entry):
        curves = entry["rewards"]
        return (f"{_num(_mean([c[0] for c in curves]), 2)} → "
                f"{_num(_mean([c[-1] for c in curves]), 2)}")

    for row in rows:
        s = row.split("|")[1].strip()
        methods = _stored(f"letters_distance_timing_{s.replace('.', '')}")["methods"]
        cells = [cell.strip().replace("*", "") for cell in row.strip("|").split("|")[1:]]
        uncertain = methods["via_points"]
        assert cells[0].startswith(moves(uncertain)), (s, cells[0])
        assert cells[0].endswith(f"{_mean(uncertain['final_iou']):.2f})"), (s, cells[0])
        if "via_points_fixed_time" in methods:
            exact = methods["via_points_fixed_time"]
            assert cells[1] == f"{moves(exact)} ({_mean(exact['final_iou']):.2f})", (s, cells[1])
        demonstration = [c[-1] for c in methods["demonstration"]["rewards"]]
        wins = _mean([a[-1] > b for a, b in zip(uncertain["rewards"], demonstration,
                                                 strict=True)])
        assert cells[3] == f"{100 * wins:.0f} %", (s, cells[3])


def _signed(x: float) -> str:
    return f"{x:+.2f}".replace("-", "−")


def test_the_paper_reward_rows_give_the_stored_runs_figures():
    """docs/results.md's rows for the paper's reward (letters, late via-points), rebuilt from
    the JSONs they name: rewards with their spread, wins, and the late jumps with their
    margins over ``half_only`` (they gave −5.39, +10.44 and +8.80 where the runs give −5.40,
    +10.43 and +8.79)."""
    text = RESULTS.read_text()
    for name in ("letters", "letters_ink", "letters_klbound"):
        methods = _stored(name)["methods"]
        parts = []
        for method, label in (("via_points", "via-points"), ("demonstration", "demonstration")):
            curves = methods[method]["rewards"]
            finals = [c[-1] for c in curves]
            spread = (_mean([(f - _mean(finals)) ** 2 for f in finals])) ** 0.5
            parts.append(f"{label} {_num(_mean([c[0] for c in curves]), 2)} → "
                         f"{_num(_mean(finals), 2)} ± {spread:.2f}")
        row = next(line for line in text.splitlines() if f"(`{name}.json`" in line)
        assert ", ".join(parts) in row, (name, parts)
        demonstration = [c[-1] for c in methods["demonstration"]["rewards"]]
        wins = _mean([a[-1] > b for a, b in zip(methods["via_points"]["rewards"],
                                                 demonstration, strict=True)])
        assert f"via-points win {100 * wins:.0f} %" in row, name
    for name, lead in (("letters_late", "iterations: "), ("letters_late_klbound", "jumps "),
                       ("letters_late_ink_klbound", "jumps ")):
        gains = _stored(name)["gains"]
        row = next(line for line in text.splitlines() if f"(`{name}.json`" in line)
        jumps = ", ".join(_signed(gains[f"late_{k}"]["jump"]) for k in (1, 3, 6, 9))
        assert lead + jumps in row, (name, jumps)
        if "half_only" in row:
            margins = ", ".join(_signed(gains[f"late_{k}"]["over_half_only"])
                                for k in (1, 3, 6, 9))
            assert margins in row, (name, margins)


def test_the_insertion_rows_give_the_stored_runs_distances():
    """docs/results.md's insertion rows: trials within 2 cm, the median and farthest final
    distance and the final reward's mean ± std, from the JSONs they name."""
    text = RESULTS.read_text()
    rows = {"insertion": ["via_points", "no_via_points"], "insertion_seeds200": ["via_points"],
            "insertion_cartesian_seeds300": ["via_points", "via_points_position",
                                             "no_via_points"],
            "insertion_joint_seeds300": ["via_points"]}
    for name, methods in rows.items():
        row = next(line for line in text.splitlines() if f"(`{name}.json`" in line)
        for method in methods:
            entry = _stored(name)["methods"][method]
            cm = sorted(100 * d for d in entry["final_distance"])
            median = (cm[len(cm) // 2 - 1] + cm[len(cm) // 2]) / 2
            finals = [c[-1] for c in entry["rewards"]]
            spread = (_mean([(f - _mean(finals)) ** 2 for f in finals])) ** 0.5
            within = sum(d < 2 for d in cm)
            assert f"{within} / {len(cm)}" in row, (name, method, within)
            assert f"median {median:.2f} cm" in row, (name, method, median)
            assert f"{_num(_mean(finals), 2)} ± {spread:.2f}" in row, (name, method)
            if method == "via_points" and within < len(cm):
                assert f"at {cm[-1]:.2f} cm" in row or f"farthest {cm[-1]:.2f} cm" in row
            elif method != "no_via_points":
                assert f"farthest {cm[-1]:.2f} cm" in row, (name, method, cm[-1])


def test_the_two_solution_tables_give_the_stored_runs_goals():
    """docs/results.md's tables of the disc and the gaps, and the README's row: each single
    Gaussian's share between the modes (and in the obstacle), the mixture's share keeping
    both, and the via-point's shares, from the four multimodal JSONs."""
    text = RESULTS.read_text()
    readme = README.read_text()

    def share(x: float) -> str:
        return f"{100 * x:.0f} %"

    for first, second, heading in (("multimodal", "multimodal_seeds300", "## Two solutions"),
                                   ("multimodal_gaps", "multimodal_gaps_seeds500",
                                    "## Two narrow solutions")):
        section = text[text.index(heading):]
        section = section[:section.index("\n## ", 1)]
        g1, g2 = _stored(first)["goals"], _stored(second)["goals"]
        row = next(line for line in section.splitlines()
                   if line.startswith("| the mixture keeps both solutions"))
        assert f"| {share(g1['mixture_keeps_both_solutions'])} | " \
               f"{share(g2['mixture_keeps_both_solutions'])} |" in row, (first, row)
        held = (f"held {share(g1['single_pibb_held_ends_between_the_modes'])} "
                f"({share(g1['single_pibb_held_ends_in_the_obstacle'])})")
        single = next(line for line in section.splitlines()
                      if line.startswith("| a single Gaussian ends between the modes"))
        assert held in single.replace("exploration held", "held"), (first, held)
        for goals in (g1, g2):
            assert (f"REPS {share(goals['single_ends_between_the_modes'])} "
                    f"({share(goals['single_ends_in_the_obstacle'])})") in single or \
                (f"| {share(goals['single_ends_between_the_modes'])} "
                 f"({share(goals['single_ends_in_the_obstacle'])}), ") in single, first
    gaps = _stored("multimodal_gaps")["goals"]
    assert (f"exploration is held ends between them in "
            f"{share(gaps['single_pibb_held_ends_between_the_modes'])}") in readme
    assert f"the mixture keeps both in {share(gaps['mixture_keeps_both_solutions'])}" in readme
    assert f"the fallback picks one in {share(gaps['via_point_upper_weight_0.99_share_fallback'])}" \
        in readme
