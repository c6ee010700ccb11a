"""Scenario files: every shipped one loads; bad ones say which file and key to fix."""

from pathlib import Path

import pytest

from companion.scenario import ScenarioError, load_scenario

SCENARIOS = Path(__file__).parents[2] / "config" / "scenarios"
GOOD = """
[scenario]
name = "t"
duration_s = 10.0
[[vehicles]]
id = 0
start = [0.0, 0.0, -10.0]
target = [10.0, 0.0, -10.0]
"""


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_scenarios_load(path: Path) -> None:
    assert load_scenario(path).vehicles


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_minimal_scenario_takes_the_defaults(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, GOOD))
    assert s.scenario.strategy == "keep" and s.limits.v_max == 20.0 and not s.obstacles


@pytest.mark.parametrize("extra, key", [
    ("[limits]\nv_maxx = 3.0", "v_maxx"),
    ("[limits]\nv_max = \"fast\"", "$.limits.v_max"),
    ("[limits]\naccel_max = [1.0, 2.0]", "$.limits.accel_max"),
    ("[limits]\nv_min = 30.0", "v_min"),
    ("[limits]\nd_th_m = 0.5", "d_th"),
    ("[limits]\nv_max = nan", "finite"),
    ("[[obstacles]]\nid = \"o\"\nradius_m = -1.0\nstart = [0.0, 0.0, 0.0]", "radius_m"),
    ("[[vehicles]]\nid = 0\nstart = [0.0, 0.0, 0.0]\ntarget = [1.0, 0.0, 0.0]", "unique"),
])
def test_bad_values_name_the_file_and_the_key(tmp_path: Path, extra: str, key: str) -> None:
    if extra.startswith("[limits]"):
        text = GOOD.replace("[[vehicles]]", extra + "\n[[vehicles]]", 1)
    else:
        text = GOOD + "\n" + extra + "\n"
    with pytest.raises(ScenarioError) as info:
        load_scenario(write(tmp_path, text))
    assert str(tmp_path / "s.toml") in str(info.value) and key in str(info.value)


def test_strategy_must_be_one_of_three(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="strategy"):
        load_scenario(write(tmp_path, GOOD.replace('name = "t"', 'name = "t"\nstrategy = "swarm"')))


def test_missing_file_says_so(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_bundled_files_are_found_by_name_subfolders_included(tmp_path, monkeypatch) -> None:
    """``fleet-sim run airspace/north`` works from any directory; a path that exists wins."""
    from companion.catalog import bundled_names, not_found, resolve
    from companion.scenario import load_scenario
    names = bundled_names("scenarios")
    assert {"paper_keeping", "crossing", "airspace/north", "airspace/two_formations"} <= set(names)
    monkeypatch.chdir(tmp_path)
    assert resolve("airspace/north", "scenarios").is_file()
    assert load_scenario("airspace/two_formations").vehicles
    (tmp_path / "airspace").mkdir()
    (tmp_path / "airspace/north.toml").write_text("# the user's own")
    assert resolve("airspace/north.toml", "scenarios") == Path("airspace/north.toml")
    assert resolve("nowhere/x", "scenarios") == Path("nowhere/x")
    assert "bundled: " in not_found("nowhere/x", "scenarios")
    assert resolve(tmp_path / "missing.toml", "scenarios") == tmp_path / "missing.toml"
