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
