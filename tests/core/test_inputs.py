"""Every number that enters is checked where it enters: scenario keys, fleet-file keys and
CLI flags. NaN, inf, absurd sizes and names that are not Zenoh key chunks all exit 2 with the
key named, before anything flies (the hostile values of issue 9)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from companion import cli as companion_cli
from companion.argtypes import bounded_float
from companion.config import ConfigError, load_config
from companion.scenario import ScenarioError, load_scenario
from sim import cli as sim_cli

ROOT = Path(__file__).resolve().parents[2]
SHORT = (ROOT / "config" / "scenarios" / "short_keeping.toml").read_text()
EXAMPLE = (ROOT / "config" / "fleet" / "example.toml").read_text()


def _exit_code(main, argv: list[str]) -> int:
    """A CLI's exit code in-process (argparse exits with SystemExit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.mark.parametrize("old, new, key", [
    ("detection_range_m = 200.0", "horizon_s = nan", "$.limits.horizon_s"),
    ("comm_delay_s = 0.1", "comm_delay_s = nan", "$.scenario.comm_delay_s"),
    ("comm_delay_s = 0.1", "comm_delay_s = inf", "$.scenario.comm_delay_s"),
    ("duration_s = 25.0", "duration_s = 1e7", "$.scenario.duration_s"),
    ("accel_samples_per_axis = 11", "accel_samples_per_axis = 1000", "$.limits.accel_samples_per_axis"),
    ("d_th_m = 4.0", "d_th_m = 4.0\nshape_gain = nan", "$.limits.shape_gain"),
    ("d_th_m = 4.0", "d_th_m = 4.0\nformation_release_m = nan", "$.limits.formation_release_m"),
    ("arrival_radius_m = 2.0", "arrival_radius_m = nan", "$.scenario.arrival_radius_m"),
    ('name = "short_keeping"', 'name = "bad name/*"', "$.scenario.name"),
    ('name = "short_keeping"', 'name = "a$*b?#"', "$.scenario.name"),
    ('name = "short_keeping"', 'name = "**"', "$.scenario.name"),
    ('id = "crosser"', 'id = "x/y"', "$.obstacles[0].id"),
    ("id = 4", "id = -4", "$.vehicles[4].id"),
    ("start = [45.0, 45.0, -10.0]", "start = [45.0, inf, -10.0]", "$.obstacles[0].start[1]"),
])
def test_bad_scenario_values_exit_2_naming_the_key(tmp_path: Path, capsys, old: str, new: str,
                                                   key: str) -> None:
    path = tmp_path / "s.toml"
    path.write_text(_edit(SHORT, old, new))
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert key in str(err.value) and str(path) in str(err.value)
    capsys.readouterr()
    assert _exit_code(sim_cli.main, ["offline", str(path), "--out", str(tmp_path / "out")]) == 2
    assert key in capsys.readouterr().err


def test_a_candidate_grid_too_big_for_memory_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    text = _edit(SHORT, "accel_samples_per_axis = 11", "accel_samples_per_axis = 41")
    # 41^3 candidates are fine for 6 objects; 500 more obstacles would need ~2 GiB per decision.
    obstacles = "".join(f'\n[[obstacles]]\nid = "o{k}"\nradius_m = 1.0\nstart = [{k}.0, 500.0, 0.0]\n'
                        for k in range(500))
    path.write_text(text)
    assert load_scenario(path).limits.accel_samples_per_axis == 41
    path.write_text(text + obstacles)
    with pytest.raises(ScenarioError, match=r"accel_samples_per_axis.*GiB"):
        load_scenario(path)


@pytest.mark.parametrize("old, new, key", [
    ("rate_hz = 20.0", "rate_hz = 1e9", "$.control.rate_hz"),
    ("rate_hz = 20.0", "rate_hz = nan", "$.control.rate_hz"),
    ("id = 0", "id = -4", "$.vehicles[0].id"),
    ("history_s = 2.0", "history_s = 1e-9", "$.control.history_s"),
    ("staleness_s = 1.5", "staleness_s = 1e9", "$.control.staleness_s"),
    ("staleness_s = 1.5\nhistory_s = 2.0", "staleness_s = 20.0\nhistory_s = 30.0", "$.control.staleness_s"),
    ('name = "example"', 'name = "bad name/*"', "$.fleet.name"),
    ('name = "example"', 'name = "**"', "$.fleet.name"),
    ("v_max = 10.0", "horizon_s = nan", "$.limits.horizon_s"),
    ('connect = ["tls/127.0.0.1:7447"]', 'connect = ["nowhere"]', "$.zenoh.connect[0]"),
    ("origin = [47.397742, 8.545594, 488.0]", "origin = [147.0, 8.5, 488.0]", "$.fleet.origin"),
])
def test_bad_fleet_values_exit_2_naming_the_key(tmp_path: Path, capsys, old: str, new: str,
                                                key: str) -> None:
    path = tmp_path / "fleet.toml"
    path.write_text(_edit(EXAMPLE, old, new))
    with pytest.raises(ConfigError) as err:
        load_config(path, 1)
    assert key in str(err.value)
    capsys.readouterr()
    assert _exit_code(companion_cli.main, ["check", "--config", str(path)]) == 2
    assert key in capsys.readouterr().err


@pytest.mark.parametrize("argv, flag", [
    (["run", "S", "--out", "o", "--obstacle-rate-hz", "nan"], "--obstacle-rate-hz"),
    (["run", "S", "--out", "o", "--obstacle-delay-s", "inf"], "--obstacle-delay-s"),
    (["report", "f.mcap", "--out", "o", "--d-safe-m", "-1"], "--d-safe-m"),
    (["report", "f.mcap", "--out", "o", "--duration-s", "1e7"], "--duration-s"),
    (["mission", "S", "--out", "o", "--connect", "tcp/127.0.0.1:1", "--ready-timeout-s", "nan",
      "--insecure"], "--ready-timeout-s"),
    (["router", "--listen", "not an endpoint", "--insecure"], "--listen"),
])
def test_bad_flags_exit_2_naming_the_flag(capsys, argv: list[str], flag: str) -> None:
    argv = [str(ROOT / "config" / "scenarios" / "short_keeping.toml") if a == "S" else a for a in argv]
    assert _exit_code(sim_cli.main, argv) == 2
    assert flag in capsys.readouterr().err


def test_bounded_float_takes_finite_numbers_in_range_only() -> None:
    parse = bounded_float(0.0, 10.0, above=True)
    assert parse("10") == 10.0 and parse("1e-3") == 1e-3
    for text in ("0", "nan", "inf", "-inf", "10.5", "ten"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)
