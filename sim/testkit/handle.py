"""What a test holds for one emulated PX4: where to connect, its truth, its fault switches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .process import ChildProcess

__all__ = ["VehicleHandle", "VehicleTruth"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class VehicleTruth:
    """The emulator's own state of a vehicle (not what MAVLink reports; no noise, no faults)."""

    sysid: int
    world_position_ned_m: Vec3  # shared world frame: the start offset plus the local position
    velocity_ned_mps: Vec3
    mode: str  # sim.emulator.FlightMode name, e.g. "OFFBOARD", "AUTO_LOITER" (Hold)
    armed: bool
    failsafe: bool
    landed: bool
    battery_remaining: float  # 0..1
    battery_warning: int  # PX4's battery_status warning: 0 none, 1 low, 2 critical, 3 emergency
    gps_ok: bool  # the receiver has a fix
    position_valid: bool  # EKF2 still has a horizontal position (dead-reckons EKF2_NOAID_TOUT)
    wind_ned_mps: Vec3  # mean wind now
    boots: int  # 1, plus one per reboot

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> VehicleTruth:
        return cls(int(d["sysid"]), tuple(d["world_position_ned_m"]), tuple(d["velocity_ned_mps"]),  # type: ignore[arg-type]
                   str(d["mode"]), bool(d["armed"]), bool(d["failsafe"]), bool(d["landed"]),
                   float(d["battery_remaining"]), int(d["battery_warning"]), bool(d["gps_ok"]),
                   bool(d["position_valid"]), tuple(d["wind_ned_mps"]), int(d["boots"]))  # type: ignore[arg-type]


class VehicleHandle:
    """One emulated PX4 of an :class:`~sim.testkit.EmulatedFleet`.

    Connect with MAVSDK (``await sdk.add_any_connection(handle.mavsdk_url)``) or pymavlink
    (``mavutil.mavlink_connection(handle.pymavlink_url)``) to the vehicle's API/offboard link,
    as to PX4 SITL's 14540+i. ``gcs_port`` is where its GCS link sends (shared by the fleet,
    as every SITL instance sends to QGroundControl's 14550).

    The fault switches are the emulator's (``sim.emulator.faults.Faults``, which says how each
    behaves as PX4 does): a call checks its arguments (``RequestRefused``, a ValueError, names
    what is wrong) and returns once the fault has taken effect, at the vehicle's next physics
    step. A call blocks for at most one physics step (4 ms), so it is fine inside a test's
    event loop.
    """

    def __init__(self, control: ChildProcess, instance: int, mavlink_port: int, gcs_port: int | None,
                 start_ned_m: Vec3) -> None:
        self._control = control
        self.instance = instance
        self.sysid = instance + 1
        self.mavlink_port = mavlink_port
        self.gcs_port = gcs_port
        self.start_ned_m = start_ned_m

    @property
    def mavsdk_url(self) -> str:
        """For MAVSDK's ``add_any_connection``: it listens where the vehicle sends."""
        return f"udpin://127.0.0.1:{self.mavlink_port}"

    @property
    def pymavlink_url(self) -> str:
        """For pymavlink's ``mavlink_connection`` (the same link as ``mavsdk_url``: use one)."""
        return f"udpin:127.0.0.1:{self.mavlink_port}"

    @property
    def gcs_url(self) -> str | None:
        """MAVSDK-style URL of the GCS link (every vehicle of the fleet, told apart by sysid)."""
        return None if self.gcs_port is None else f"udpin://127.0.0.1:{self.gcs_port}"

    def truth(self) -> VehicleTruth:
        """The emulator's state of this vehicle now."""
        return VehicleTruth.from_json(self._call("state"))

    def param(self, name: str) -> float:
        """A PX4 parameter's value now, as the vehicle uses it."""
        return float(self._call("param", name=name))

    # ---- fault switches ----------------------------------------------------------------
    def link_loss(self, duration_s: float) -> None:
        """Every link of the vehicle drops everything, both ways, for duration_s."""
        self._fault("link_loss", duration_s=duration_s)

    def gps_loss(self, on: bool = True) -> None:
        """on=True: the receiver loses its fix (PX4 then reports GPS and, once EKF2 stops
        dead-reckoning, position as invalid, and fails over); on=False: the fix comes back."""
        self._fault("gps_loss", on=on)

    def battery(self, remaining_pct: float) -> None:
        """Set the remaining charge (0-100 %); it keeps draining from there."""
        self._fault("battery", remaining_pct=remaining_pct)

    def low_battery(self, level: str = "low") -> None:
        """Charge just below PX4's BAT_LOW_THR ("low"), BAT_CRIT_THR ("critical") or
        BAT_EMERGEN_THR ("emergency"); COM_LOW_BAT_ACT says what PX4 does about it."""
        self._fault("low_battery", level=level)

    def wind(self, velocity_ned_mps: Vec3 = (0.0, 0.0, 0.0), gust_std_mps: float = 0.0,
             gust_time_constant_s: float = 2.0) -> None:
        """Mean wind (where the air moves to, local NED m/s) plus gusts (std per axis)."""
        self._fault("wind", velocity_ned_mps=list(velocity_ned_mps), gust_std_mps=gust_std_mps,
                    gust_time_constant_s=gust_time_constant_s)

    def set_param(self, name: str, value: float) -> None:
        """Change a PX4 parameter as a GCS would (the vehicle announces the new value)."""
        self._fault("set_param", name=name, value=value)

    def clock_rate(self, rate: float) -> None:
        """Run the boot clock (time_boot_ms) at ``rate`` x the wall clock from now on, as PX4
        SITL's lockstep time does on a busy machine."""
        self._fault("clock_rate", rate=rate)

    def clock_skew(self, skew_s: float) -> None:
        """Step the vehicle's GPS time (SYSTEM_TIME) to the wall clock plus ``skew_s``: a
        companion on this host then measures its clock ``-skew_s`` off the vehicle's."""
        self._fault("clock_skew", skew_s=skew_s)

    def reboot(self) -> None:
        """Reboot as PX4 does on MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: ignored while armed."""
        self._fault("reboot")

    def __repr__(self) -> str:
        return f"VehicleHandle(sysid={self.sysid}, mavsdk_url={self.mavsdk_url!r})"

    def _call(self, op: str, **fields: Any) -> Any:
        return self._control.request(op=op, vehicle=self.instance, **fields)

    def _fault(self, call: str, **args: Any) -> None:
        self._call("fault", call=call, args=args)
