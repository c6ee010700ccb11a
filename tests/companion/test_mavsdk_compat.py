"""The installed MAVSDK still has every private piece ``companion/mavsdk_compat.py`` relies on.

The adapter takes the blocking plugin that MAVSDK's asyncio wrappers keep in ``_plugin`` and
calls four of its methods positionally. A MAVSDK release that renames the attribute, builds it
differently or reorders those parameters would otherwise show up as a flight that never gets
telemetry or setpoints; these tests fail first, naming the MAVSDK version and the piece.
No C library is touched: the wrappers are built around recording stand-ins of the plugins.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

import pytest
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.offboard import (
    AccelerationNed,
    OffboardAsync,
    PositionNedYaw,
    VelocityNedYaw,
)
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import Offboard

from companion import mavsdk_compat
from companion.mavsdk_compat import MAVSDK_VERSION, MavsdkPrivateApiChanged

#: What the adapter (and the callers handed its plugin) call, with the parameters in the order
#: they pass them. ``MavlinkMessage`` is public, but built positionally by the daemon and
#: ``companion.gcsreport``.
SIGNATURES: dict[str, tuple[Any, list[str]]] = {
    "MavlinkDirect.subscribe_message": (MavlinkDirect.subscribe_message,
                                        ["self", "message_name", "callback", "user_data"]),
    "MavlinkDirect.unsubscribe_message": (MavlinkDirect.unsubscribe_message,
                                          ["self", "handle"]),
    "MavlinkDirect.send_message": (MavlinkDirect.send_message, ["self", "message"]),
    "Offboard.set_position_velocity_acceleration_ned": (
        Offboard.set_position_velocity_acceleration_ned,
        ["self", "position_ned_yaw", "velocity_ned_yaw", "acceleration_ned"]),
    "MavlinkMessage.__init__": (MavlinkMessage.__init__,
                                ["self", "message_name", "system_id", "component_id",
                                 "target_system_id", "target_component_id", "fields_json"]),
}


def _changed(what: str) -> str:
    return (f"MAVSDK {MAVSDK_VERSION} changed {what}: companion/mavsdk_compat.py (and its "
            f"callers) must follow, or pin the MAVSDK version that pyproject.toml names")


@pytest.mark.parametrize("name", list(SIGNATURES))
def test_each_method_keeps_its_parameters(name: str) -> None:
    method, expected = SIGNATURES[name]
    found = list(inspect.signature(method).parameters)
    assert found == expected, _changed(f"{name}{tuple(found)}, expected {tuple(expected)}")


def test_the_subscription_default_user_data_is_none() -> None:
    """The adapter subscribes with ``(name, callback)`` alone; MAVSDK calls back
    ``callback(message, user_data)`` and the callers ignore the second argument."""
    user_data = inspect.signature(MavlinkDirect.subscribe_message).parameters.get("user_data")
    assert user_data is not None and user_data.default is None, _changed(
        "MavlinkDirect.subscribe_message's user_data (no longer optional)")


class _FakeSystem:
    """An asyncio ``System`` as the wrappers see it: the blocking system in ``_system``."""

    def __init__(self) -> None:
        self._system = object()


class _RecordingDirect(MavlinkDirect):
    """A ``MavlinkDirect`` that records what it is built from and called with, with no C."""

    def __init__(self, system: object) -> None:  # noqa: D107  no C plugin is created
        self.built_from = system
        self.calls: list[tuple[str, tuple[Any, ...]]] = []

    def subscribe_message(self, message_name: Any, callback: Any, user_data: Any = None) -> Any:
        self.calls.append(("subscribe_message", (message_name, callback)))
        return "handle-1"

    def unsubscribe_message(self, handle: Any) -> None:
        self.calls.append(("unsubscribe_message", (handle,)))

    def destroy(self) -> None:
        """Nothing to free: no C plugin was made."""


class _RecordingOffboard(Offboard):
    def __init__(self, system: object) -> None:  # noqa: D107  no C plugin is created
        self.built_from = system
        self.calls: list[tuple[Any, ...]] = []

    def set_position_velocity_acceleration_ned(self, position_ned_yaw: Any,
                                               velocity_ned_yaw: Any,
                                               acceleration_ned: Any) -> Any:
        self.calls.append((position_ned_yaw, velocity_ned_yaw, acceleration_ned))

    def destroy(self) -> None:
        """Nothing to free: no C plugin was made."""


def _wrapper(monkeypatch: pytest.MonkeyPatch, wrapper_cls: type, plugin_name: str,
             recorder: type) -> tuple[Any, _FakeSystem]:
    """``wrapper_cls`` built on a fake system, its blocking plugin class swapped for
    ``recorder`` where the wrapper's module looks it up."""
    module_globals = wrapper_cls.__init__.__globals__
    assert module_globals.get(plugin_name) is not None, _changed(
        f"{wrapper_cls.__name__}'s module: it no longer names {plugin_name}")
    monkeypatch.setitem(module_globals, plugin_name, recorder)
    system = _FakeSystem()
    return wrapper_cls(system), system


@pytest.mark.parametrize(("wrapper_cls", "plugin_name", "recorder"), [
    (MavlinkDirectAsync, "MavlinkDirect", _RecordingDirect),
    (OffboardAsync, "Offboard", _RecordingOffboard),
])
def test_the_wrapper_keeps_its_blocking_plugin_in_plugin(
        monkeypatch: pytest.MonkeyPatch, wrapper_cls: type, plugin_name: str,
        recorder: type) -> None:
    wrapper, system = _wrapper(monkeypatch, wrapper_cls, plugin_name, recorder)
    plugin = getattr(wrapper, "_plugin", None)
    assert isinstance(plugin, recorder), _changed(
        f"{wrapper_cls.__name__}: its {plugin_name} is no longer in '_plugin' "
        f"(found {type(plugin).__name__})")
    assert plugin.built_from is system._system, _changed(
        f"{wrapper_cls.__name__}: its '_plugin' is no longer built from system._system")


def test_the_adapter_subscribes_and_unsubscribes_on_the_wrappers_plugin(
        monkeypatch: pytest.MonkeyPatch) -> None:
    direct, _ = _wrapper(monkeypatch, MavlinkDirectAsync, "MavlinkDirect", _RecordingDirect)

    def callback(message: MavlinkMessage, user_data: Any) -> None:
        """Never called here: MAVSDK would call it on its own thread."""

    handle = mavsdk_compat.subscribe_message(direct, "LOCAL_POSITION_NED", callback)
    mavsdk_compat.unsubscribe_message(direct, handle)
    assert mavsdk_compat.direct_plugin(direct) is direct._plugin  # noqa: SLF001
    assert direct._plugin.calls == [  # noqa: SLF001
        ("subscribe_message", ("LOCAL_POSITION_NED", callback)),
        ("unsubscribe_message", ("handle-1",))]


def test_the_adapter_sends_the_setpoint_on_the_wrappers_plugin(
        monkeypatch: pytest.MonkeyPatch) -> None:
    offboard, _ = _wrapper(monkeypatch, OffboardAsync, "Offboard", _RecordingOffboard)
    p, v = PositionNedYaw(1.0, 2.0, -3.0, math.nan), VelocityNedYaw(0.5, 0.0, 0.0, math.nan)
    a = AccelerationNed(0.1, 0.2, 0.3)
    mavsdk_compat.set_position_velocity_acceleration_ned(offboard, p, v, a)
    assert mavsdk_compat.offboard_plugin(offboard) is offboard._plugin  # noqa: SLF001
    assert offboard._plugin.calls == [(p, v, a)]  # noqa: SLF001


def test_a_wrapper_without_the_plugin_fails_naming_the_version_and_the_piece() -> None:
    """What a flight would see on a MAVSDK that moved ``_plugin``: this error, at once."""
    class Moved:
        """A wrapper that keeps its plugin elsewhere."""

    with pytest.raises(MavsdkPrivateApiChanged) as raised:
        mavsdk_compat.direct_plugin(Moved())  # type: ignore[arg-type]
    text = str(raised.value)
    assert f"MAVSDK {MAVSDK_VERSION}" in text and "'_plugin'" in text and "Moved" in text
    assert "companion/mavsdk_compat.py" in text
