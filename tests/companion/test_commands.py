"""Operator commands (companion.commands): the wire format, the vehicle's acceptance rules
(sequence numbers, duplicates, stale times, unknown formations, go while flying), the access
control's binding of the command key to the mission role, and the CLI's refusals before
anything is sent."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion import cli
from companion.commands import CommandBook, addressed, verdict
from companion.keys import Keys
from companion.schema import SCHEMA_VERSION, BadPayload, CommandAck, MissionCommand, decode, encode
from companion.security import acl

NOW = 1_000_000.0
FORMATIONS = {0: "a", 1: "a", 2: "b"}


def command(seq: int, action: str = "hold", at: float = NOW + 0.5,
            formations: tuple[str, ...] = ()) -> MissionCommand:
    return MissionCommand(SCHEMA_VERSION, seq, action, at, formations, NOW)  # type: ignore[arg-type]


def book(vehicle: int = 0) -> CommandBook:
    return CommandBook(vehicle, FORMATIONS[vehicle], FORMATIONS)


def test_command_and_ack_round_trip_and_refuse_bad_input() -> None:
    c = command(7, "land", formations=("a",))
    assert decode(encode(c)) == c
    ack = CommandAck(SCHEMA_VERSION, 2, 7, "land", False, "why", NOW, "holding")
    assert decode(encode(ack)) == ack
    with pytest.raises(BadPayload):  # an action the schema does not know
        decode(encode(command(7)).replace(b"hold", b"jump"))
    with pytest.raises(BadPayload):  # a non-finite effective time
        decode(encode(command(7, at=float("nan"))))


def test_keys_of_commands_and_answers() -> None:
    keys = Keys("f")
    assert keys.command == "fleet/f/command" and keys.parse(keys.command) == ("command", "")
    assert keys.ack(3) == "fleet/f/vehicles/3/ack" and keys.parse(keys.ack(3)) == ("ack", "3")


def test_duplicates_and_stale_sequence_numbers_are_refused() -> None:
    b = book()
    assert b.receive(command(10), "flying", True, NOW) == (True, "holding position in offboard, "
                                                                 "still avoiding")
    assert b.due(NOW + 0.4) is None and b.due(NOW + 0.5).seq == 10  # acts at its time, once
    assert b.due(NOW + 1.0) is None
    ok, why = b.receive(command(10), "holding", True, NOW)
    assert not ok and "duplicate" in why
    ok, why = b.receive(command(9, "resume"), "holding", True, NOW)
    assert not ok and "stale" in why and "last seen 10" in why
    assert b.pending is None  # nothing refused waits to act
    assert b.receive(command(11, "resume"), "holding", True, NOW)[0]


def test_stale_or_far_future_effective_times_are_refused() -> None:
    b = book()
    ok, why = b.receive(command(1, at=NOW - 5.0), "flying", True, NOW)
    assert not ok and "stale" in why
    ok, why = b.receive(command(2, at=NOW + 3600.0), "flying", True, NOW)
    assert not ok and "ahead" in why


def test_an_unknown_formation_is_refused_by_every_vehicle() -> None:
    c = command(1, formations=("nope",))
    for vehicle in FORMATIONS:
        b = book(vehicle)
        assert b.is_for_me(c)
        ok, why = b.receive(c, "flying", True, NOW)
        assert not ok and "unknown formation 'nope'" in why and "'a', 'b'" in why


def test_a_formation_is_addressed_alone() -> None:
    c = command(1, formations=("b",))
    assert not book(0).is_for_me(c) and book(2).is_for_me(c)
    assert addressed(("b",), FORMATIONS) == [2] and addressed((), FORMATIONS) == [0, 1, 2]


def test_go_while_flying_is_refused_with_the_reason() -> None:
    for phase in ("flying", "arrived", "holding"):
        ok, why = verdict("go", phase, True)
        assert not ok and "already flying" in why
    assert verdict("go", "ready", False)[0] and not verdict("go", "ready", True)[0]
    b = book()
    assert b.receive(command(1, "go"), "ready", False, NOW)[0] and b.pending is None


def test_each_action_in_each_phase() -> None:
    assert not verdict("hold", "ready", False)[0]  # nothing to hold before the go
    assert verdict("hold", "holding", True) == (True, "already holding")
    assert not verdict("resume", "flying", True)[0]
    assert verdict("land", "aborted", True)[0] and not verdict("land", "takeoff", False)[0]
    assert verdict("abort", "landing", True)[0] and not verdict("abort", "starting", False)[0]
    assert not any(verdict(a, "stopped", True)[0]  # type: ignore[arg-type]
                   for a in ("go", "hold", "resume", "land", "abort"))


def test_only_a_pending_command_blocks_the_next_and_abort_never_waits() -> None:
    b = book()
    assert b.receive(command(1), "flying", True, NOW)[0]
    ok, why = b.receive(command(2, "land"), "flying", True, NOW)
    assert not ok and "still pending" in why
    assert b.receive(command(3, "abort"), "flying", True, NOW)[0] and b.pending.seq == 3


def test_only_the_mission_role_may_put_commands() -> None:
    rules = {r["id"]: r for r in acl("f", [0, 1], authority="f")["rules"]}
    assert rules["mission@f"]["key_exprs"] == ["fleet/f/mission", "fleet/f/command"]
    for role in ("vehicle-0@f", "vehicle-1@f", "tracker@f"):
        assert not [k for k in rules[role]["key_exprs"] if k.endswith("command")]
    # its own keys (the ack key too) and the ADS-B traffic it hears, nothing else
    assert rules["vehicle-1@f"]["key_exprs"] == ["fleet/f/vehicles/1/*", "fleet/f/obstacles/adsb-$*"]


def test_the_cli_refuses_an_unknown_formation_before_joining_the_bus(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fleet = tmp_path / "fleet.toml"
    fleet.write_text('[fleet]\nname = "f"\n[zenoh]\ninsecure = true\nconnect = ["tcp/127.0.0.1:9"]\n'
                     '[[vehicles]]\nid = 0\ntarget = [0.0, 0.0, -5.0]\nformation = "a"\n')
    assert cli.main(["mission", "hold", "--config", str(fleet), "--formation", "nope"]) == 2
    err = capsys.readouterr().err
    assert "'nope': not a formation" in err and "'a'" in err


def test_goto_moves_every_target_by_the_same_offset_and_refuses_underground() -> None:
    b = CommandBook(0, "a", FORMATIONS, (10.0, 0.0, -10.0), floor_m=2.0)
    move = MissionCommand(SCHEMA_VERSION, 1, "goto", NOW + 0.5, ("a",), NOW, (5.0, -3.0, 1.0))
    assert b.receive(move, "holding", True, NOW) == (True, "flying to the new target")
    assert b.goto_target(b.due(NOW + 1.0)) == (15.0, -3.0, -9.0)
    deep = MissionCommand(SCHEMA_VERSION, 2, "goto", NOW + 0.5, ("a",), NOW, (0.0, 0.0, 10.5))
    ok, why = b.receive(deep, "flying", True, NOW)
    assert not ok and "on or under the ground" in why and "below the floor" in why
    low = MissionCommand(SCHEMA_VERSION, 3, "goto", NOW + 0.5, ("a",), NOW, (0.0, 0.0, 9.0))
    ok, why = b.receive(low, "flying", True, NOW)  # 1 m up: above ground, below the 2 m floor
    assert not ok and "below the floor" in why and "ground" not in why
    assert not verdict("goto", "landing", True)[0] and not verdict("goto", "aborted", True)[0]


def test_goto_puts_the_centroid_of_the_formations_targets_at_the_point() -> None:
    from companion.config import ConfigError, ZenohSettings
    from companion.mission_cli import FleetTarget, goto_offset

    target = FleetTarget("f", FORMATIONS, {0: (0.0, 0.0, -10.0), 1: (10.0, 0.0, -10.0),
                                           2: (99.0, 99.0, -5.0)}, [], ZenohSettings())
    assert goto_offset(target, ["a"], [105.0, 20.0, -12.0]) == (100.0, 20.0, -2.0)
    with pytest.raises(ConfigError, match="give --formation"):  # two formations: which one?
        goto_offset(target, [], [0.0, 0.0, -10.0])
    with pytest.raises(ConfigError, match="three finite numbers"):
        goto_offset(target, ["a"], [0.0, float("nan"), -10.0])


def test_companion_check_checks_the_operators_bus_too(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    fleet = tmp_path / "fleet.toml"
    body = ('[fleet]\nname = "f"\n[zenoh]\ninsecure = true\nconnect = ["tcp/127.0.0.1:9"]\n'
            '[[vehicles]]\nid = 0\ntarget = [0.0, 0.0, -5.0]\n')
    fleet.write_text(body + '[operator]\nzenoh = { mode = "bogus" }\n')
    assert cli.main(["check", "--config", str(fleet)]) == 2
    assert "[operator]" in capsys.readouterr().err
    fleet.write_text(body + '[operator]\nzenoh = { mode = "client" }\n')
    assert cli.main(["check", "--config", str(fleet)]) == 0
