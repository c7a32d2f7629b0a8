"""The wheel ships the arm's URDF: an insertion roll-out runs from a wheel install, away from
the checkout (``models/`` was not in the wheel, and ``ArmKinematics`` looked for ``../models``)."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import sys, torch, vptorch
from vptorch.envs import InsertionTask
assert "{venv}" in vptorch.__file__, vptorch.__file__  # the wheel, not the checkout
rewards = InsertionTask()(torch.zeros(2, 49, dtype=torch.float64))
print(vptorch.__file__, rewards.tolist())
"""


@pytest.mark.slow
def test_a_wheel_install_runs_the_insertion_task_outside_the_checkout(tmp_path):
    # Built from a copy of the sources: setuptools builds in the project's build/, whose
    # files outlive the sources (a module deleted from vptorch/ still went into the wheel),
    # and a test must not write into the checkout.
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, source)
    for name in ("vptorch", "models"):
        shutil.copytree(ROOT / name, source / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
                    "--no-build-isolation", "-w", str(wheels), str(source)], check=True)
    (wheel,) = wheels.glob("vptorch-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    # Every module of the package, and no other: pyproject lists the subpackages by name,
    # so a new one left out of that list would be missing from a wheel install.
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "vptorch").rglob("*.py")}
    modules |= {f"vptorch/models/{p.name}" for p in (ROOT / "models").glob("*.py")}
    assert {n for n in names if n.endswith(".py")} == modules
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE")
               for n in names)  # the MIT text the README names
    assert "vptorch/models/arm7.urdf" in names
    assert "vptorch/py.typed" in names  # PEP 561: type checkers read the hints
    assert any(n.startswith("vptorch/teach/static/") for n in names)
    venv = tmp_path / "venv"
    # The venv sees the installed dependencies (torch, MuJoCo, ...) but its own site
    # comes first, so `import vptorch` finds the wheel, not the editable checkout.
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True)
    python = venv / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps", str(wheel)],
                   check=True)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    out = subprocess.run([str(python), "-c", PROBE.format(venv=venv)], cwd=outside,
                         check=True, capture_output=True, text=True).stdout
    assert str(venv) in out


def test_the_package_type_checks():
    """vptorch ships py.typed, so its hints must hold: mypy on the package (pyproject's
    [tool.mypy]) finds no error."""
    pytest.importorskip("mypy")
    done = subprocess.run([sys.executable, "-m", "mypy", "--no-incremental"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
