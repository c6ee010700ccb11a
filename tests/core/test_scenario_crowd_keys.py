"""The scenario keys of crowded airspace: formations, the altitude limits, the vehicle horizon."""

from pathlib import Path

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams
from companion.scenario import Limits, ScenarioError, load_scenario
from sim.cli import main

#: (id, start north, start east, goal north, goal east, formation); vehicle 3 has none.
VEHICLES = [(0, 0, 0, 10, 0, "north"), (1, 0, 5, 10, 5, "north"), (2, 20, 0, 20, 10, "east"),
            (3, 30, 0, 40, 0, None)]
TWO_FORMATIONS = '[scenario]\nname = "t"\nduration_s = 10.0\n' + "".join(
    f"[[vehicles]]\nid = {i}\nstart = [{sn:.1f}, {se:.1f}, -10.0]\ntarget = [{gn:.1f}, {ge:.1f}, -10.0]\n"
    + (f'formation = "{f}"\n' if f else "") for i, sn, se, gn, ge, f in VEHICLES)


def write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "s.toml").write_text(text)
    return tmp_path / "s.toml"


def test_formation_names_group_the_vehicles_and_unnamed_ones_fly_together(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, TWO_FORMATIONS))
    labels = s.formation_labels()
    assert labels[0] == labels[1] and len({labels[0], labels[2], labels[3]}) == 3
    independent = load_scenario(write(tmp_path, TWO_FORMATIONS.replace(
        'name = "t"', 'name = "t"\nstrategy = "independent"')))
    assert len(set(independent.formation_labels().tolist())) == 4


def test_limits_defaults_are_the_cores() -> None:
    assert Limits().to_params(AvoidanceParams().decision_dt_s) == AvoidanceParams()
    assert AvoidanceParams().radius_margin_m == 1.0 and AvoidanceParams().min_altitude_m == 2.0


@pytest.mark.parametrize("extra, key", [
    ("min_altitude_m = inf", "min_altitude_m"),
    ("max_altitude_m = nan", "max_altitude_m"),
    ("min_altitude_m = 50.0\nmax_altitude_m = 20.0", "min_altitude_m"),
    ("vehicle_horizon_s = -1.0", "vehicle_horizon_s"),
    ("vehicle_horizon_s = 1e9", "vehicle_horizon_s"),
])
def test_bad_crowd_keys_exit_2_naming_the_key(tmp_path: Path, extra: str, key: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, TWO_FORMATIONS.replace("[[vehicles]]", f"[limits]\n{extra}\n[[vehicles]]", 1))
    with pytest.raises(ScenarioError, match=key):
        load_scenario(path)
    assert main(["offline", str(path), "--out", str(tmp_path / "out"), "--no-figures"]) == 2
    assert key in capsys.readouterr().err


def test_an_empty_formation_name_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="formation"):
        load_scenario(write(tmp_path, TWO_FORMATIONS.replace('formation = "east"', 'formation = " "')))


def test_offline_without_figures_writes_the_summary_with_timing(tmp_path: Path) -> None:
    import json

    out = tmp_path / "out"
    code = main(["offline", str(write(tmp_path, TWO_FORMATIONS)), "--out", str(out), "--no-figures"])
    summary = json.loads((out / "summary.json").read_text())
    assert code in (0, 1) and summary["timing"]["steps"] == 200
    assert 0.0 < summary["timing"]["decide_s"] <= summary["timing"]["wall_s"]
    assert not list(out.glob("*.png")) and (out / "trajectory.csv").exists()
    assert np.isfinite(summary["min_separation_m"])
