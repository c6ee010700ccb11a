"""The formation neighbours' range grown with their relative speed (``[limits] d_th_lead_s``,
docs/airframe-response.md), and the offline simulator's frozen companion that measures it."""

from __future__ import annotations

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams, Planner, Spheres
from companion.kernels import neighbour_range_m
from companion.scenario import Limits, Scenario, ScenarioInfo, VehicleSpec
from sim.airframe import AIRFRAMES, RESPONSE_MODELS, fly_airframe, with_response_model

PLAIN = Planner(AvoidanceParams(v_max_mps=8.0))
LEAD = Planner(AvoidanceParams(v_max_mps=8.0, d_th_lead_s=2.0))
POS, VEL = np.array([0.0, 0.0, -10.0]), np.array([6.0, 0.0, 0.0])
#: One neighbour 10 m ahead, at rest: 6 m/s relative, so seen within 12 m with a 2 s lead.
AHEAD = Spheres(np.array([[10.0, 0.0, -10.0]]), np.zeros((1, 3)), np.zeros(1))


def test_the_range_is_d_th_or_the_distance_closed_in_the_lead_whichever_is_farther() -> None:
    assert neighbour_range_m(4.0, 0.0, 6.8) == 4.0
    assert neighbour_range_m(4.0, 2.0, 1.0) == 4.0
    assert neighbour_range_m(4.0, 2.0, 6.8) == pytest.approx(13.6)


def test_a_fast_neighbour_beyond_d_th_is_seen_with_a_lead_in_both_ways_of_building_spheres() -> None:
    assert len(PLAIN.constraints(POS, Spheres.empty(), AHEAD, VEL)) == 0
    assert len(LEAD.constraints(POS, Spheres.empty(), AHEAD, VEL)) == 1
    for planner, seen in ((PLAIN, False), (LEAD, True)):
        _, mask = planner.scene(POS[None], VEL[None], np.array([0]),
                                Spheres(np.vstack([POS, AHEAD.centre_ned_m]), np.vstack(
                                    [VEL, np.zeros(3)]), np.zeros(2)),
                                np.array([0, 0]), np.array([0]), Spheres.empty())
        assert bool(mask[0, 1]) is seen  # the neighbour's plain cone
    # the same neighbour slow relative to us: d_th alone
    assert len(LEAD.constraints(POS, Spheres.empty(), AHEAD, np.zeros(3))) == 0


def test_a_lead_needs_the_vehicles_velocity_and_a_negative_lead_is_refused() -> None:
    with pytest.raises(ValueError, match="velocity"):
        LEAD.constraints(POS, Spheres.empty(), AHEAD)
    with pytest.raises(ValueError, match="d_th_lead_s"):
        AvoidanceParams(d_th_lead_s=-1.0)


def test_the_lead_is_off_by_default_and_part_of_the_sih_fits_model() -> None:
    assert Limits().to_params(0.05).d_th_lead_s == 0.0
    assert Limits(d_th_lead_s=2.0).to_params(0.05).d_th_lead_s == 2.0
    line = Scenario(ScenarioInfo(name="line", duration_s=4.0),
                    Limits(v_max=5.0, accel_max=(3.0, 3.0, 3.0), accel_samples_per_axis=5),
                    [VehicleSpec(id=0, start=(0.0, 0.0, -10.0), target=(40.0, 0.0, -10.0))])
    assert with_response_model(line, AIRFRAMES["sih-fit"]).limits.d_th_lead_s == \
        RESPONSE_MODELS["sih-fit"].d_th_lead_s > 0.0
    assert with_response_model(line, AIRFRAMES["crisp"]).limits.d_th_lead_s == 0.0


def test_a_frozen_companions_vehicle_holds_and_flies_on_when_thawed() -> None:
    line = Scenario(ScenarioInfo(name="line", duration_s=6.0),
                    Limits(v_max=5.0, accel_max=(3.0, 3.0, 3.0), accel_samples_per_axis=5),
                    [VehicleSpec(id=0, start=(0.0, 0.0, -10.0), target=(40.0, 0.0, -10.0))])
    run = fly_airframe(line, Planner(line.params()), AIRFRAMES["sih-fit"], frozen={0: (2.0, 4.0)})
    north, speed = run.pos[:, 0, 0], np.abs(run.vel[:, 0, 0])
    k1, k2 = int(2.0 / 0.05), int(4.0 / 0.05)
    assert speed[k1] > 3.0  # it was flying when its companion froze
    # held: stopped within a few metres of where it froze (its braking distance and the
    # airframe's lag), and no longer moving before the thaw
    assert 0.0 < north[k2] - north[k1] < 4.0 and speed[k2 - 5:k2].max() < 0.5, (north, speed)
    assert north[-1] > north[k2] + 1.0  # thawed, it flies on
