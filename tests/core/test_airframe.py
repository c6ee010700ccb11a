"""The offline simulator's PX4-like airframes (sim/airframe.py) and the selection's tracked
acceleration (``[limits] accel_tracked``)."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from companion.avoidance import Planner
from companion.scenario import Limits, Scenario, ScenarioInfo, VehicleSpec
from sim.airframe import AIRFRAMES, RESPONSE_MODELS, airframe_of, fly_airframe, with_response_model
from sim.emulator.params import SIH_FIT


def _line(duration_s: float = 6.0) -> Scenario:
    """One vehicle, 40 m north at up to 5 m/s, nothing to avoid."""
    return Scenario(ScenarioInfo(name="line", duration_s=duration_s),
                    Limits(v_max=5.0, accel_max=(3.0, 3.0, 3.0), accel_samples_per_axis=5),
                    [VehicleSpec(id=0, start=(0.0, 0.0, -10.0), target=(40.0, 0.0, -10.0))])


def test_the_response_model_narrows_the_box_and_grows_the_radius_and_off_leaves_both() -> None:
    assert Limits().to_params(0.05) == Limits(accel_tracked=None, tracking_margin_m=0.0).to_params(0.05)
    modelled = Limits(accel_max=(3.0, 1.0, 3.0), accel_tracked=(2.0, 2.0, 2.0),
                      radius_margin_m=1.0, tracking_margin_m=0.5).to_params(0.05)
    assert modelled.accel_max_mps2 == (2.0, 1.0, 2.0) and modelled.radius_margin_m == 1.5


def test_the_airframe_an_emulator_flies_is_named_by_its_response_parameters() -> None:
    assert airframe_of(SIH_FIT).name == "sih-fit"
    assert airframe_of({"SIH_KDV": 0.1, "EMU_TILT_TAU": 0.08}).name == "crisp"
    assert airframe_of({**SIH_FIT, "EMU_TILT_TAU": 0.5}) is None
    # a controller parameter is not the airframe's response
    assert airframe_of({**SIH_FIT, "MPC_XY_P": 1.2}).name == "sih-fit"


def test_the_response_model_is_the_airframes_unless_the_scenario_sets_its_own() -> None:
    model = RESPONSE_MODELS["sih-fit"]
    sih = with_response_model(_line(), AIRFRAMES["sih-fit"]).limits
    assert sih.accel_tracked == (model.accel_tracked_mps2,) * 3
    assert sih.tracking_margin_m == model.tracking_margin_m > 0.0
    crisp = with_response_model(_line(), AIRFRAMES["crisp"]).limits
    assert crisp.accel_tracked is None and crisp.tracking_margin_m == 0.0
    own = msgspec.structs.replace(_line(), limits=msgspec.structs.replace(
        _line().limits, accel_tracked=(1.0, 1.0, 1.0)))
    assert with_response_model(own, AIRFRAMES["sih-fit"]).limits == own.limits


def test_the_sih_fit_trails_its_reference_more_than_the_crisp_airframe() -> None:
    """Flying the same line, PX4 SIH's fit (drag 1/s, tilt lag 0.3 s) leads its reference by
    more and covers less ground than the crisp airframe; both hold the altitude."""
    scenario = _line()
    planner = Planner(scenario.params())
    runs = {name: fly_airframe(scenario, planner, AIRFRAMES[name]) for name in ("crisp", "sih-fit")}
    north = {name: float(r.pos[-1, 0, 0]) for name, r in runs.items()}
    assert north["sih-fit"] < north["crisp"] - 1.0, north
    # the reference's lead, as the daemon measures it (0.36-0.4 s on the SIH fit at 5 m/s)
    assert runs["sih-fit"].lag_s[0] > 0.25 > 0.1 > runs["crisp"].lag_s[0], \
        {n: r.lag_s for n, r in runs.items()}
    for r in runs.values():
        assert np.all(np.abs(r.pos[:, 0, 2] + 10.0) < 0.5)


def test_an_offline_airframe_flight_is_deterministic() -> None:
    scenario = _line(2.0)
    planner = Planner(scenario.params())
    a, b = (fly_airframe(scenario, planner, AIRFRAMES["sih-fit"]) for _ in range(2))
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)


@pytest.mark.parametrize("name", ["crisp", "sih-fit"])
def test_the_airframes_params_are_the_emulators(name: str) -> None:
    """Each airframe's parameters are valid emulator parameters (Params refuses others)."""
    from sim.emulator.params import Params

    params = Params(AIRFRAMES[name].params)
    assert params["EMU_TILT_TAU"] in (0.08, 0.3)
