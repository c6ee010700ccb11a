"""The emulator's clocks and forwarding, as PX4 SITL's (benchmarks/px4_clock_and_forwarding.py
measured PX4): SYSTEM_TIME is the realtime clock (plus the ``clock_skew`` fault), TIMESYNC is
answered with the boot time, and a companion component's STATUSTEXT and COLLISION sent to the
onboard port reach the GCS port with their own ids; TIMESYNC does not."""

from __future__ import annotations

import asyncio
import time

from pymavlink import mavutil

from sim.emulator import Fleet, PortBases
from sim.ports import free_udp_block

from .conftest import Client


def ports() -> PortBases:
    return PortBases(api_bind=free_udp_block(1), api_remote=free_udp_block(1),
                     gcs_bind=free_udp_block(1), gcs_remote=free_udp_block(1))


async def test_system_time_skew_timesync_and_forwarding_to_the_gcs_port() -> None:
    async with Fleet(1, ports()) as fleet:
        api, gcs = Client(fleet.ports.api_remote), Client(fleet.ports.gcs_remote, 255, 190)
        try:
            await api.connected()
            await gcs.connected()
            st = await api.arecv("SYSTEM_TIME", 2.5)
            assert st is not None and abs(st.time_unix_usec / 1e6 - time.time()) < 0.05
            fleet.vehicles[0].faults.clock_skew(0.2)
            await asyncio.sleep(0.05)
            api.flush()
            st = await api.arecv("SYSTEM_TIME", 2.5)
            assert st is not None and abs(st.time_unix_usec / 1e6 - time.time() - 0.2) < 0.05

            lp = await api.arecv("LOCAL_POSITION_NED", 1.0)
            api.mav.timesync_send(0, 123456789)
            reply = await api.arecv("TIMESYNC", 1.0, cond=lambda m: m.tc1 != 0)
            assert reply is not None and reply.ts1 == 123456789
            assert abs(reply.tc1 / 1e6 - lp.time_boot_ms) < 200  # the boot clock, ns

            # A second component on the onboard port, from another UDP port than the partner's
            # (as PX4 takes it): its broadcasts come out of the GCS port with its ids.
            companion = mavutil.mavlink_connection(
                f"udpout:127.0.0.1:{fleet.ports.api_bind}", source_system=1, source_component=191,
                dialect="common")
            try:
                companion.mav.statustext_send(4, b"Avoiding vehicle 3: CPA in 2.0s, 1m")
                companion.mav.collision_send(1, 3, 3, 2, 2.0, 0.5, 1.0)
                companion.mav.timesync_send(0, 42)
                text = await gcs.arecv("STATUSTEXT", 2.0, cond=lambda m: m.get_srcComponent() == 191)
                col = await gcs.arecv("COLLISION", 2.0)
                assert text is not None and text.text.startswith("Avoiding vehicle 3")
                assert text.get_srcSystem() == 1
                assert col is not None and (col.get_srcSystem(), col.get_srcComponent()) == (1, 191)
                assert (col.id, col.action, col.threat_level) == (3, 3, 2)
                assert await gcs.arecv("TIMESYNC", 0.5, cond=lambda m: m.ts1 == 42) is None
            finally:
                companion.close()
        finally:
            api.close()
            gcs.close()


def test_the_clock_skew_fault_switch_and_its_bounds() -> None:
    import pytest

    from sim.emulator.faults import Faults
    from sim.emulator.faultspec import parse_timed_fault

    spec = parse_timed_fault("10@0:clock_skew=-3600")
    assert (spec.vehicle, spec.kind, spec.at_s) == (0, "clock_skew", 10.0)
    applied: list[float] = []

    class Target:
        params = None

        def apply_clock_skew(self, skew_s: float) -> None:
            applied.append(skew_s)

    faults = Faults(Target())  # type: ignore[arg-type]
    spec.apply(faults)
    faults.apply_pending()
    assert applied == [-3600.0]
    with pytest.raises(ValueError, match="skew_s"):
        faults.clock_skew(1e6)
    with pytest.raises(ValueError, match="clock_skew takes"):
        parse_timed_fault("1@0:clock_skew=1,2")
