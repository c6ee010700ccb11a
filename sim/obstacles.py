"""Obstacle publisher: moves a scenario's obstacles on the scenario clock and publishes their
tracks on the fleet bus, as a tracker would (``fleet/<fleet>/obstacles/<id>``).

Before the mission go (``t0`` unknown) obstacles sit still at their starts. An added delay
``delay_s`` publishes, at wall time ``t``, the measurement of time ``t - delay_s`` (stamped so):
the receivers see tracks exactly ``delay_s`` old, as the offline simulator's ``comm_delay_s``.
"""

from __future__ import annotations

import threading
import time

import zenoh

from companion.bus import Keys
from companion.scenario import Scenario
from companion.schema import SCHEMA_VERSION, ObstacleTrack, encode


class ObstaclePublisher:
    def __init__(self, session: zenoh.Session, keys: Keys, scenario: Scenario, rate_hz: float,
                 delay_s: float) -> None:
        self.session, self.keys, self.scenario = session, keys, scenario
        self.period_s = 1.0 / rate_hz
        self.delay_s = delay_s
        self.t0_s: float | None = None
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="obstacles", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def publish_once(self, now_s: float) -> None:
        t_meas = now_s - self.delay_s
        moving = self.t0_s is not None and t_meas >= self.t0_s
        scenario_t = t_meas - self.t0_s if moving else 0.0
        spheres = self.scenario.obstacles_at(scenario_t)
        for k, spec in enumerate(self.scenario.obstacles):
            velocity = tuple(spheres.velocity_ned_mps[k]) if moving else (0.0, 0.0, 0.0)
            track = ObstacleTrack(SCHEMA_VERSION, spec.id, t_meas,
                                  tuple(float(x) for x in spheres.centre_ned_m[k]),
                                  tuple(float(x) for x in velocity), spec.radius_m, "scenario")
            self.session.put(self.keys.obstacle(spec.id), encode(track))
            self.published += 1

    def _run(self) -> None:
        next_s = time.time()
        while not self._stop.wait(max(0.0, next_s - time.time())):
            self.publish_once(time.time())
            next_s += self.period_s
