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
