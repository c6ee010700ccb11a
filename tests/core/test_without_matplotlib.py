"""matplotlib is the optional ``plot`` extra: the flight side never needs it, and the simulators
without it still write summary.json and trajectory.csv and say how to get the figures.

Each check runs in a fresh interpreter with ``sys.modules['matplotlib'] = None``, which makes
every import of matplotlib fail as if it were not installed (~5 s in all).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NO_MATPLOTLIB = "import sys; sys.modules['matplotlib'] = None; "


def _python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", NO_MATPLOTLIB + code], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)


def test_no_companion_module_imports_sim_or_matplotlib() -> None:
    done = _python("import importlib, pkgutil, companion; "
                   "[importlib.import_module(m.name) "
                   " for m in pkgutil.walk_packages(companion.__path__, 'companion.')]; "
                   "print(sorted({m.split('.')[0] for m, mod in sys.modules.items() if mod}"
                   " & {'sim', 'matplotlib'}))")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_offline_without_matplotlib_writes_summary_and_trajectory(tmp_path: Path) -> None:
    done = _python("from sim.cli import main; "
                   f"sys.exit(main(['offline', 'config/scenarios/short_keeping.toml', '--out', {str(tmp_path)!r}]))")
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["collisions"] == 0
    assert len((tmp_path / "trajectory.csv").read_text().splitlines()) > 100
    assert not list(tmp_path.glob("*.png"))
    assert "pip install 'formation-companion[plot]'" in done.stderr
    assert f"wrote {tmp_path}/summary.json and trajectory.csv" in done.stdout
