"""Benchmark: what the test kit costs a test (sim/testkit).

Run: .venv/bin/python benchmarks/bench_testkit.py   (output kept in bench_testkit.out.txt)
- start: EmulatedFleet(count=N).start() until every vehicle's links are bound (a child
  process: Python start-up, imports, bind), and stop(); median of 5.
- truth(): one request/reply over the control pipe; median of 500.
- fault: a fault call (set_param), which returns after the vehicle's next physics step
  (250 Hz); median of 200.
- router: ZenohRouter start until it listens; median of 3.
"""

from __future__ import annotations

import statistics
import time

import _header  # benchmarks/_header.py: the run's header and footer

from sim.testkit import EmulatedFleet, ZenohRouter


def median_s(fn, n: int) -> float:  # type: ignore[no-untyped-def]
    samples = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    return statistics.median(samples)


def main() -> None:
    for count in (1, 3, 10):
        fleets: list[EmulatedFleet] = []

        def start() -> None:
            fleets.append(EmulatedFleet(count=count))
            fleets[-1].start()

        start_s = median_s(start, 5)
        stop_s = median_s(lambda: fleets.pop().stop(), 5)
        print(f"fleet of {count:2d}: start {start_s * 1e3:6.0f} ms  stop {stop_s * 1e3:5.0f} ms")
    with EmulatedFleet(count=3) as fleet:
        v = fleet[1]
        print(f"truth() round trip: {median_s(v.truth, 500) * 1e3:.2f} ms")
        print(f"fault call (set_param): {median_s(lambda: v.set_param('MIS_TAKEOFF_ALT', 3.0), 200) * 1e3:.2f} ms")
    routers: list[ZenohRouter] = []

    def start_router() -> None:
        routers.append(ZenohRouter())
        routers[-1].start()

    print(f"router start: {median_s(start_router, 3) * 1e3:.0f} ms")
    for r in routers:
        r.stop()


if __name__ == "__main__":
    run = _header.start()
    main()
    run.finish()
