"""The package as a user installs it: a wheel built from this tree, in a fresh venv, outside
the checkout. Why: an editable install hides what the wheel forgets (package data, extras).

Building the wheel and installing its dependencies from the package index (pip's cache makes
it quick after the first time) takes about a minute; one module-scoped venv serves every test,
so the module's tests run on one pytest-xdist worker. The wheel is built from a copy of the
tree: setuptools writes build/ into the tree it builds, and two builds of one tree at once
collide there ("File exists: build/bdist...").
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
#: The module's venv is built in the first test's set-up, which the suite's 120 s covers too:
#: 120 s ran out at load 17, and without pip's cache (make test-fresh) it downloads everything.
pytestmark = [pytest.mark.timeout(600), pytest.mark.xdist_group("wheel")]

#: What the wheel is built from; the rest (the venv, git, outputs, earlier builds) stays behind.
_SOURCES = ("pyproject.toml", "README.md", "LICENSE", "companion", "sim", "config")
_LEFT_BEHIND = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")


def _run(argv: list[str | Path], cwd: Path, timeout_s: float = 600) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    done = subprocess.run([str(a) for a in argv], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout_s, env=env)
    assert done.returncode == 0, f"{argv} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with only the wheel (and its required dependencies); returns its bin/."""
    work = tmp_path_factory.mktemp("wheel")
    tree = work / "tree"
    tree.mkdir()
    for name in _SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, tree / name, symlinks=True, ignore=_LEFT_BEHIND)
        elif (ROOT / name).exists():
            shutil.copy2(ROOT / name, tree / name)
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", work / "dist", tree],
         cwd=work)
    wheels = list((work / "dist").glob("formation_companion-*.whl"))
    assert len(wheels) == 1, wheels
    _run([sys.executable, "-m", "venv", work / "venv"], cwd=work)
    _run([work / "venv/bin/python", "-m", "pip", "install", "--quiet", wheels[0]], cwd=work)
    return work / "venv/bin"


@pytest.fixture
def elsewhere(tmp_path: Path) -> Path:
    """A working directory outside the checkout holding a decoy ``sim`` package, as a user's
    own project might: the installed commands must not pick it up (a console script puts its
    own bin/ first on sys.path, not the working directory; PYTHONPATH would still win)."""
    (tmp_path / "sim").mkdir()
    (tmp_path / "sim/__init__.py").write_text("raise ImportError('the decoy sim was imported')\n")
    return tmp_path


def test_the_wheel_flies_a_bundled_scenario_offline_without_plotting(installed: Path,
                                                                      elsewhere: Path):
    listing = _run([installed / "fleet-sim", "scenarios"], cwd=elsewhere).stdout
    for name in ("paper_keeping", "paper_splitting", "short_keeping", "crossing",
                 "airspace/north", "airspace/south", "airspace/two_formations"):
        assert name in listing
    done = _run([installed / "fleet-sim", "offline", "short_keeping", "--out", "out"], cwd=elsewhere)
    assert "figures need matplotlib" in done.stdout + done.stderr  # the daemon's install has none
    summary = json.loads((elsewhere / "out/summary.json").read_text())
    assert summary["scenario"] == "short_keeping"
    assert summary["collisions"] == 0 and summary["all_arrived"]
    assert (elsewhere / "out/trajectory.csv").stat().st_size > 1000


def test_the_wheel_ships_the_fleet_examples_and_reports_its_version(installed: Path,
                                                                   elsewhere: Path):
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    for command in ("fleet-sim", "companion"):
        out = _run([installed / command, "--version"], cwd=elsewhere).stdout
        assert out.split() == [command, version]
    # A bundled fleet file by name, fully checked for one vehicle.
    _run([installed / "python", "-c",
          "from companion.config import load_config; c = load_config('example', 0); "
          "assert c.vehicle_id == 0, c"], cwd=elsewhere)
    where = _run([installed / "python", "-I", "-c", "import companion, sim; "
                  "print(companion.__file__); print(sim.__file__)"], cwd=elsewhere).stdout
    assert all("site-packages" in line for line in where.split()), where
