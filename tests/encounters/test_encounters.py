"""fleet-sim encounters: the model, the batched flight against the offline simulator's replay,
determinism across worker counts, a worker killed mid-run, and bad inputs."""

from __future__ import annotations

import csv
import logging
import math
import os
import signal
import socket
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest

pytest.importorskip("distributed", reason="the encounters extra is not installed")

from companion.scenario import load_scenario, save_scenario  # noqa: E402
from sim.cli import main  # noqa: E402
from sim.encounters import flight  # noqa: E402
from sim.encounters.model import (  # noqa: E402
    EncounterModel,
    EncounterModelError,
    draw,
    draw_many,
    load_model,
    planner_of,
    slot_offset,
    to_scenario,
)
from sim.encounters.run import run_encounters  # noqa: E402
from sim.offline import run_offline  # noqa: E402

#: Small and short: 2 s to the closest approach, 0.1 s steps, both kinds of intruder.
SMALL = EncounterModel(time_to_cpa_s=2.0, duration_s=3.0, dt_s=0.1, v_max_mps=10.0,
                       intruder_speed_mps=(5.0, 10.0), cpa_horizontal_m=(0.0, 1.0),
                       cpa_vertical_m=(-0.5, 0.5), min_start_separation_m=10.0)


def test_same_seed_same_encounter_whatever_is_drawn_with_it() -> None:
    alone = draw(SMALL, 7, 5)
    together = draw_many(SMALL, 7, [3, 4, 5, 6])[2]
    assert alone.index == together.index == 5
    for field in ("start", "velocity", "target", "obstacle_start", "obstacle_velocity"):
        assert np.array_equal(getattr(alone, field), getattr(together, field)), field
    assert not np.array_equal(draw(SMALL, 8, 5).start[0] if len(draw(SMALL, 8, 5).start) > 1
                              else draw(SMALL, 8, 5).obstacle_start,
                              alone.start[0] if len(alone.start) > 1 else alone.obstacle_start)


def test_unequipped_flight_meets_the_drawn_offset() -> None:
    """With no avoidance, the formation's centre and the intruder pass at the drawn offset at
    time_to_cpa_s (measured on the flown paths, where the method's guidance bends them)."""
    model = msgspec.structs.replace(SMALL, cooperative_fraction=1.0)
    enc = draw(model, 1, 0)
    b = flight._assemble(model, [enc], 1)
    pos = flight._fly_method(model, planner_of(model), b, model.steps(), 1, False)
    k = int(round(model.time_to_cpa_s / model.dt_s))
    gap = np.linalg.norm(pos[k, 1] - pos[k, 0])
    assert gap == pytest.approx(enc.cpa_offset_m[0], abs=1e-6)


def test_batch_flies_each_encounter_as_its_replay_file() -> None:
    """Encounters flown side by side fly exactly as ``fleet-sim offline`` flies each one's
    scenario file (the worst-encounter files), position for position."""
    batch = 4
    encounters = draw_many(SMALL, 3, list(range(batch)))
    assert {e.all_cooperative for e in encounters} == {True, False}  # both kinds
    b = flight._assemble(SMALL, encounters, batch)
    pos = flight._fly_method(SMALL, planner_of(SMALL), b, SMALL.steps(), 3, True)
    start = 0
    for enc in encounters:
        scenario = to_scenario(SMALL, enc, slot_offset(SMALL, enc.index, batch), "e", "")
        track = run_offline(scenario).track
        v = len(enc.start)
        assert np.array_equal(track.vehicle_ned_m, pos[:, start:start + v]), enc.index
        start += v


def test_replay_file_loads_back(tmp_path: Path) -> None:
    enc = draw(SMALL, 3, 1)
    path = tmp_path / "1.toml"
    save_scenario(to_scenario(SMALL, enc, slot_offset(SMALL, 1, 4), "encounter_1", "x"), path)
    assert load_scenario(path).scenario.comm_delay_s == pytest.approx(0.1)


def _rows(out: Path) -> list[list[str]]:
    with (out / "encounters.csv").open() as f:
        return list(csv.reader(f))


@pytest.fixture(scope="module")
def cluster():  # type: ignore[no-untyped-def]
    """A local cluster of two worker processes, started by the test."""
    from distributed import Client, LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                     silence_logs=logging.ERROR)
    client = Client(c)
    yield c, client
    client.close()
    c.close()


def test_worker_killed_mid_run_loses_no_encounter(cluster, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """One of the two workers is killed after the first batch arrives: the scheduler resubmits
    its batch, the count is exact, and the results are those of one in-process flight of each
    batch (the same seed gives the same results whatever the number of workers)."""
    c, client = cluster
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    count, batch = 8, 2
    killed: list[int] = []

    def on_batch(done: int) -> None:
        if not killed:
            os.kill(victim, signal.SIGKILL)
            killed.append(done)

    summary = run_encounters(SMALL, seed=5, count=count, out=tmp_path, batch_size=batch,
                             scheduler=c.scheduler_address, worst=2, progress=False,
                             on_batch=on_batch)
    assert killed == [1]
    assert summary["count"] == count
    rows = _rows(tmp_path)[1:]
    assert [int(r[0]) for r in rows] == list(range(count))
    # One process flying every batch in turn gives the same file, digit for digit.
    serial_out = tmp_path / "serial"
    serial = [flight.fly_batch(SMALL, 5, first, batch, batch) for first in range(0, count, batch)]
    from sim.encounters.run import _write

    # RVO2-3D flies where it is installed (the bench extra), as run_encounters decided.
    again = _write(SMALL, 5, count, batch, 1, 1.0, 2, flight.rvo_available(), serial, serial_out)
    assert _rows(serial_out) == _rows(tmp_path)
    assert again["all"] == summary["all"] and again["worst"][0]["index"] == summary["worst"][0]["index"]
    assert victim not in client.run(os.getpid).values()  # it really died (the nanny restarted it)
    replay = load_scenario(tmp_path / "worst" / "1.toml")
    assert replay.scenario.name == f"encounter_{summary['worst'][0]['index']}"


# -- bad input: exit 2, the key named -------------------------------------------------------

@pytest.mark.parametrize("line, key", [
    ("d_safe_m = nan", "d_safe_m"),
    ("comm_loss = -0.1", "comm_loss"),
    ("position_noise_std_m = -1.0", "position_noise_std_m"),
    ("intruder_speed_mps = [5.0, nan]", "intruder_speed_mps"),
    ("cpa_horizontal_m = [-1.0, 2.0]", "cpa_horizontal_m"),
    ("time_to_cpa_s = 30.0", "time_to_cpa_s"),
    ("comm_delay_s = [0.5, 0.1]", "comm_delay_s"),
    ("no_such_key = 1", "no_such_key"),
])
def test_bad_model_exits_2_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          line: str, key: str) -> None:
    path = tmp_path / "model.toml"
    path.write_text(line + "\n")
    assert main(["encounters", "--model", str(path), "--count", "10", "--out",
                 str(tmp_path / "out")]) == 2
    assert key in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("count", ["0", str(10**9)])
def test_count_out_of_bounds_exits_2_with_the_bound(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str],
                                                    count: str) -> None:
    assert main(["encounters", "--count", count, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--count" in err and "10,000,000" in err


@pytest.mark.parametrize("args, key", [(["--workers", "0"], "--workers"),
                                       (["--batch-size", "0"], "--batch-size"),
                                       (["--worst", "-1"], "--worst")])
def test_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                            args: list[str], key: str) -> None:
    assert main(["encounters", "--count", "4", *args, "--out", str(tmp_path / "out")]) == 2
    assert key in capsys.readouterr().err


def test_scheduler_that_does_not_answer_exits_2_within_10_s(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t = time.monotonic()
    assert main(["encounters", "--count", "4", "--scheduler", f"tcp://127.0.0.1:{port}",
                 "--out", str(tmp_path / "out")]) == 2
    assert time.monotonic() - t < 10.0
    assert "--scheduler" in capsys.readouterr().err


def test_defaults_load_and_model_files_load() -> None:
    assert load_model(None) == EncounterModel()
    root = Path(__file__).resolve().parents[2] / "config" / "encounters"
    assert load_model(root / "pairwise.toml") == EncounterModel()
    assert load_model(root / "formation.toml").formation_size == 5
    assert load_model(root / "pairwise_impaired.toml").comm_loss == 0.2
    with pytest.raises(EncounterModelError, match="no such"):
        load_model(root / "missing.toml")


def test_risk_ratio_and_wilson() -> None:
    from sim.encounters.stats import rate, risk_ratio

    r = rate(0, 100)
    assert r["rate"] == 0.0 and r["ci95"][0] == 0.0 and 0.03 < r["ci95"][1] < 0.04  # ~3.7 %
    rr = risk_ratio(5, 50, 1000)
    assert rr["value"] == pytest.approx(0.1)
    lo, hi = rr["ci95"]
    assert lo < 0.1 < hi and math.isfinite(hi)
    assert risk_ratio(3, 0, 100)["value"] is None


def test_comm_loss_and_noise_are_seeded_and_change_the_flight() -> None:
    impaired = msgspec.structs.replace(SMALL, comm_loss=0.5, position_noise_std_m=0.3,
                                       cooperative_fraction=1.0)
    clean = msgspec.structs.replace(SMALL, cooperative_fraction=1.0)
    a = flight.fly_batch(impaired, 2, 0, 3, 3, with_rvo=False).min_separation_m["method"]
    b = flight.fly_batch(impaired, 2, 0, 3, 3, with_rvo=False).min_separation_m["method"]
    c = flight.fly_batch(clean, 2, 0, 3, 3, with_rvo=False).min_separation_m["method"]
    assert a == b
    assert a != c
