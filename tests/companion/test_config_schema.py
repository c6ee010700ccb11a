"""Config loading (strict, errors name the key) and the bus payload schema."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec
import pytest

from companion.config import ConfigError, load_config
from companion.schema import SCHEMA_VERSION, BadPayload, DecisionMsg, ObstacleTrack, VehicleState, decode, encode

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "fleet" / "example.toml"


def test_example_fleet_file_loads_with_per_vehicle_overrides():
    c0, c1 = load_config(EXAMPLE, 0), load_config(EXAMPLE, 1)
    assert c0.members == [0, 1] and c1.index == 1
    assert c0.mission.on_arrival == "hold" and c1.mission.on_arrival == "land"
    assert c0.mavlink_url == "udpin://0.0.0.0:14540" and c1.mavlink_url.endswith(":14541")
    assert c0.limits.v_max == 10.0 and c0.period_s == pytest.approx(0.05)


@pytest.mark.parametrize("edit, key", [
    ('takeoff_alt_m = 5.0', 'takeoff_alt_m = "high"'),
    ('takeoff_alt_m = 5.0', 'takeoff_altitude = 5.0'),
    ('rate_hz = 20.0', 'rate_hz = -1.0'),
    ('d_th_m = 4.0', 'd_th_m = 0.5'),
])
def test_bad_values_name_the_key(tmp_path, edit, key):
    bad = tmp_path / "fleet.toml"
    bad.write_text(EXAMPLE.read_text().replace(edit, key, 1))
    with pytest.raises(ConfigError) as err:
        load_config(bad, 0)
    message = str(err.value)
    assert str(bad) in message
    table = {"takeoff": "$.mission", "rate_hz": "$.control.rate_hz", "d_th": "$.limits"}
    assert any(k in key and v in message for k, v in table.items()), message


def test_unknown_vehicle_is_an_error():
    with pytest.raises(ConfigError, match="vehicle 7 is not in the fleet"):
        load_config(EXAMPLE, 7)


def _state(**kw) -> VehicleState:
    base = dict(v=SCHEMA_VERSION, id=3, t_meas_s=100.0, position_ned_m=(1.0, 2.0, -3.0),
                velocity_ned_mps=(0.5, 0.0, 0.0), accel_ned_mps2=(0.0, 0.0, 0.0),
                target_ned_m=(10.0, 2.0, -3.0), index=3, mode="OFFBOARD", armed=True, group=0,
                status="flying")
    return VehicleState(**{**base, **kw})


def test_round_trip_every_payload():
    payloads = [_state(),
                DecisionMsg(SCHEMA_VERSION, 3, 1.0, (0.0, 0.6, 0.0), True, 0, 0, 40, False,
                            "formation", (), math.inf, 0.002, 0.004),
                ObstacleTrack(SCHEMA_VERSION, "o1", 1.0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 5.0,
                              "scenario")]
    for p in payloads:
        assert decode(encode(p)) == p
    assert len(encode(_state())) < 200  # 100 neighbours x 20 Hz: < 400 kB/s


@pytest.mark.parametrize("data", [
    b"", b"\x00garbage", b"\xc1", encode(_state(v=SCHEMA_VERSION + 1)),
    encode(_state(position_ned_m=(math.nan, 0.0, 0.0))), encode(_state(t_meas_s=math.inf)),
    msgspec.msgpack.encode(["state", 1, "three"]), msgspec.json.encode({"id": 1}),
])
def test_garbage_nan_and_other_versions_are_refused(data):
    with pytest.raises(BadPayload):
        decode(data)
