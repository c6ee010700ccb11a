"""examples/ is a user's project of its own: copied into a throw-away directory and run there with
pytest in a subprocess, as a user who copied it would (~20 s: the mission with three vehicles,
then GPS loss mid-offboard)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.timeout(150)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_the_examples_pass_where_a_user_copies_them(pytester: pytest.Pytester) -> None:
    for name in ("mission.py", "test_mission.py", "test_gps_loss.py", "pytest.ini"):
        shutil.copy(EXAMPLES / name, pytester.path / name)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-v", timeout=120)
    result.assert_outcomes(passed=2)
    result.stdout.fnmatch_lines(["*test_gps_loss.py::test_gps_loss_mid_offboard PASSED*",
                                 "*test_mission.py::test_three_vehicles_fly_the_mission_and_land PASSED*"])
