"""The chaos flight (tests/companion/chaos_flight.py) on the emulator flying PX4 SIH's fit
(SIH_KDV 1, EMU_TILT_TAU 0.3), so the runner writes the fit's response model into the fleet
files; ``NO_LEAD=1`` flies the model without its ``d_th_lead_s`` (the control case).

Run it in a network namespace, as tests/companion/test_chaos.py runs the flight (its iptables
rules must not touch the host):

    ip netns add chaos && ip -n chaos link set lo up
    ip netns exec chaos env PYTHONPATH=. .venv/bin/python benchmarks/chaos_sih.py OUT
    ip netns del chaos

The results are in OUT/chaos.json; benchmarks/airframe_margins.out.txt keeps the runs.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "companion"))

import dataclasses  # noqa: E402

import chaos_flight  # noqa: E402

import sim.airframe  # noqa: E402

SIH_FIT = {"SIH_KDV": 1.0, "EMU_TILT_TAU": 0.3}
_options = chaos_flight.RunOptions


def _sih_options(**kw: Any) -> Any:
    kw["emulator_params"] = {**kw.get("emulator_params", {}), **SIH_FIT}
    return _options(**kw)


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    chaos_flight.RunOptions = _sih_options
    if os.environ.get("NO_LEAD"):
        fit = sim.airframe.RESPONSE_MODELS["sih-fit"]
        sim.airframe.RESPONSE_MODELS["sih-fit"] = dataclasses.replace(fit, d_th_lead_s=0.0)
    return int(chaos_flight.main(Path(sys.argv[1])))


if __name__ == "__main__":
    sys.exit(main())
