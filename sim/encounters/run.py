"""Run a Monte Carlo set of encounters on Dask distributed and write what it measured.

Why Dask, not Ray: a :class:`distributed.LocalCluster` is plain Python processes started by
the command itself, with no daemon or object store to install, ``dask scheduler`` / ``dask worker ADDRESS`` join
machines with two commands, and a task whose worker dies is resubmitted by the scheduler to
another worker (up to ``distributed.scheduler.allowed-failures`` times): a lost worker loses
no encounter. The task is one batch of encounters (:func:`~sim.encounters.flight.fly_batch`),
keyed by its first index; which worker flies it changes nothing in its result.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np

from .flight import METHODS, BatchResult, fly_batch, rvo_available
from .model import MAX_COUNT, EncounterModel, EncounterModelError, draw, slot_offset, to_scenario
from .stats import rate, risk_ratio

__all__ = ["MAX_BATCH", "SCHEDULER_TIMEOUT_S", "check_count", "run_encounters"]

#: Seconds to wait for a scheduler given by ``--scheduler`` before giving up (exit 2).
SCHEDULER_TIMEOUT_S = 5.0
MAX_BATCH = 2000


def check_count(count: int, batch_size: int) -> None:
    if not 1 <= count <= MAX_COUNT:
        raise EncounterModelError(f"--count: must be in [1, {MAX_COUNT:,}] (10^7), got {count:,}")
    if not 1 <= batch_size <= MAX_BATCH:
        raise EncounterModelError(f"--batch-size: must be in [1, {MAX_BATCH}], got {batch_size}")


def _client(scheduler: str | None, workers: int | None):  # type: ignore[no-untyped-def]
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise EncounterModelError(
                f"--scheduler {scheduler}: no Dask scheduler answered within "
                f"{SCHEDULER_TIMEOUT_S:g} s ({type(exc).__name__}); start one with `dask "
                f"scheduler` and workers with `dask worker {scheduler}`, or leave --scheduler "
                f"out for a local cluster") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster), cluster


class _Progress:
    """A bar on a terminal (rich), else a line every 10 % of the encounters."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.done, self.next_tenth = total, 0, 1
        self.bar = None
        self.start = time.monotonic()
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn
            self.bar = Progress("encounters", BarColumn(), MofNCompleteColumn(),
                                TimeElapsedColumn(), TimeRemainingColumn(), transient=False)
            self.task = self.bar.add_task("flying", total=total)
            self.bar.start()
        self.enabled = enabled

    def advance(self, n: int) -> None:
        self.done += n
        if self.bar is not None:
            self.bar.update(self.task, completed=self.done)
        elif self.enabled and self.done * 10 >= self.next_tenth * self.total:
            self.next_tenth = self.done * 10 // self.total + 1
            rate_s = self.done / max(time.monotonic() - self.start, 1e-9)
            print(f"fleet-sim encounters: {self.done}/{self.total} "
                  f"({100 * self.done // self.total} %), {rate_s:.1f} encounters/s",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def run_encounters(model: EncounterModel, *, seed: int, count: int, out: Path,
                   batch_size: int = 50, scheduler: str | None = None,
                   workers: int | None = None, worst: int = 5, with_rvo: bool = True,
                   progress: bool = True,
                   on_batch: Callable[[int], None] | None = None) -> dict[str, object]:
    """Fly ``count`` encounters of ``seed`` (each three ways), write OUT/encounters.json,
    OUT/encounters.csv, OUT/table.txt and OUT/worst/K.toml, and return the summary.

    ``on_batch(done)`` is called after each batch arrives (the tests kill a worker there)."""
    check_count(count, batch_size)
    if with_rvo and not rvo_available():
        with_rvo = False
    draw(model, seed, 0)  # a model that cannot give an encounter fails here, not on a worker
    out.mkdir(parents=True, exist_ok=True)
    client, cluster = _client(scheduler, workers)
    results: dict[int, BatchResult] = {}
    wall_start = time.perf_counter()
    bar = _Progress(count, progress)
    try:
        from distributed import as_completed

        n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
        futures = [client.submit(fly_batch, model, seed, first, min(batch_size, count - first),
                                 batch_size, with_rvo, key=f"encounters-{seed}-{first}",
                                 pure=False, retries=2)
                   for first in range(0, count, batch_size)]
        for fut in as_completed(futures):
            r: BatchResult = fut.result()
            results[r.indices[0]] = r
            bar.advance(len(r.indices))
            if on_batch is not None:
                on_batch(len(results))
            fut.release()
    finally:
        bar.close()
        client.close()
        if cluster is not None:
            cluster.close()
    wall_s = time.perf_counter() - wall_start
    return _write(model, seed, count, batch_size, n_workers, wall_s, worst, with_rvo,
                  [results[k] for k in sorted(results)], out)


def _write(model: EncounterModel, seed: int, count: int, batch_size: int, n_workers: int,
           wall_s: float, worst: int, with_rvo: bool, batches: list[BatchResult],
           out: Path) -> dict[str, object]:
    out.mkdir(parents=True, exist_ok=True)
    index = np.array([i for b in batches for i in b.indices])
    if len(index) != count or np.any(index != np.arange(count)):
        raise RuntimeError(f"{len(index)} encounters came back for {count}: a batch was lost")
    sep = {k: np.array([x for b in batches for x in b.min_separation_m[k]]) for k in METHODS}
    coop = [c for b in batches for c in b.cooperative]
    all_coop = np.array([all(c) for c in coop])
    d_safe, hit = model.d_safe_m, model.collision_distance_m

    def rates(which: np.ndarray) -> dict[str, dict[str, object]]:
        out_r: dict[str, dict[str, object]] = {}
        for k in METHODS:
            if k == "rvo" and not with_rvo:
                continue
            s = sep[k][which & ~np.isnan(sep[k])]
            out_r[k] = {"nmac": rate(int(np.sum(s < d_safe)), len(s)),
                        "collision": rate(int(np.sum(s < hit)), len(s)),
                        "min_separation_m": float(s.min()) if len(s) else None,
                        "median_min_separation_m": float(np.median(s)) if len(s) else None}
        return out_r

    everything = np.ones(count, bool)
    summary: dict[str, object] = {
        "model": {f: msgspec.to_builtins(getattr(model, f)) for f in model.__struct_fields__},
        "seed": seed, "count": count,
        "batch_size": batch_size, "workers": n_workers,
        "definitions": {
            "separation": "smallest distance over the flight (between steps too) between two "
                          "vehicles' centres, or a vehicle's centre and a non-cooperative "
                          "intruder's surface, within one encounter",
            "nmac": f"separation < d_safe_m = {d_safe:g} m",
            "collision": f"separation < collision_distance_m = {hit:g} m",
            "ci95": "Wilson score interval, 95 % (scipy.stats.binomtest)",
            "rvo": "RVO2-3D (jt-pyrvo23d), only where every intruder is cooperative; it sees "
                   "the truth (no delay, loss or noise) and has no acceleration limit"},
        "all": rates(everything),
        "cooperative_only": {"encounters": int(all_coop.sum()), **rates(all_coop)},
        "risk_ratio": {
            "method_vs_none": {
                "nmac": risk_ratio(int(np.sum(sep["method"] < d_safe)),
                                   int(np.sum(sep["none"] < d_safe)), count),
                "collision": risk_ratio(int(np.sum(sep["method"] < hit)),
                                        int(np.sum(sep["none"] < hit)), count)},
        },
        "wall_s": wall_s, "encounters_per_s": count / wall_s,
        "method_decide_s": sum(b.decide_s for b in batches),
    }
    if with_rvo and all_coop.any():
        n_c = int(all_coop.sum())
        summary["risk_ratio"]["rvo_vs_none_cooperative"] = {  # type: ignore[index]
            "nmac": risk_ratio(int(np.sum(sep["rvo"][all_coop] < d_safe)),
                               int(np.sum(sep["none"][all_coop] < d_safe)), n_c)}
        summary["risk_ratio"]["method_vs_none_cooperative"] = {  # type: ignore[index]
            "nmac": risk_ratio(int(np.sum(sep["method"][all_coop] < d_safe)),
                               int(np.sum(sep["none"][all_coop] < d_safe)), n_c)}
    summary["worst"] = _write_worst(model, seed, batch_size, sep, worst, out)
    with (out / "encounters.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["index", "cooperative", "crossing_angle_deg", "intruder_speed_mps",
                    "cpa_offset_m", "comm_delay_s", "sep_method_m", "sep_none_m", "sep_rvo_m"])
        flat = [(c, a, s, o, d) for b in batches for c, a, s, o, d in
                zip(b.cooperative, b.angle_deg, b.speed_mps, b.cpa_offset_m, b.delay_s)]
        for i, (c, a, s, o, d) in enumerate(flat):
            w.writerow([i, ";".join("1" if x else "0" for x in c),
                        ";".join(f"{x:.2f}" for x in a), ";".join(f"{x:.2f}" for x in s),
                        ";".join(f"{x:.3f}" for x in o), f"{d:.3f}",
                        f"{sep['method'][i]:.4f}", f"{sep['none'][i]:.4f}",
                        "" if np.isnan(sep["rvo"][i]) else f"{sep['rvo'][i]:.4f}"])
    (out / "encounters.json").write_text(json.dumps(summary, indent=1, allow_nan=False,
                                                    default=_json_default) + "\n")
    text = table(summary)
    (out / "table.txt").write_text(text)
    return summary


def _json_default(x: object) -> object:
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    raise TypeError(type(x).__name__)


def _write_worst(model: EncounterModel, seed: int, batch_size: int,
                 sep: dict[str, np.ndarray], k: int, out: Path) -> list[dict[str, object]]:
    """The ``k`` encounters of least separation with the method (ties: lower index first),
    each as a scenario file that ``fleet-sim offline`` replays."""
    folder = out / "worst"
    folder.mkdir(exist_ok=True)
    for old in folder.glob("*.toml"):
        old.unlink()
    order = np.lexsort((np.arange(len(sep["method"])), sep["method"]))[:k]
    impaired = model.comm_loss > 0 or model.position_noise_std_m > 0
    listed = []
    for rank, i in enumerate(order.tolist(), start=1):
        enc = draw(model, seed, i)
        seps = {m: (None if np.isnan(sep[m][i]) else float(sep[m][i])) for m in METHODS}
        about = (f"fleet-sim encounters: encounter {i} of seed {seed} (model {model.name}), "
                 f"worst {rank}: separation {seps['method']:.3f} m with the method, "
                 f"{seps['none']:.3f} m with no avoidance. Flown at its batch slot "
                 f"(batch size {batch_size}), where it flew.")
        if impaired:
            about += (" The model's comm loss and position noise are not in this file: "
                      "fleet-sim offline replays the geometry and delay without them.")
        path = folder / f"{rank}.toml"
        from companion.scenario import save_scenario

        save_scenario(to_scenario(model, enc, slot_offset(model, i % batch_size, batch_size),
                                  f"encounter_{i}", about), path)
        listed.append({"rank": rank, "index": i, "file": str(path),
                       "min_separation_m": seps, "cooperative": list(enc.cooperative),
                       "replay": f"fleet-sim offline {path} --out OUT"})
    return listed


def _fmt_rate(r: dict[str, object]) -> str:
    if r["rate"] is None:
        return "-"
    lo, hi = r["ci95"]  # type: ignore[misc]
    return f"{r['events']:>6d} {r['rate']:.2e} [{lo:.1e}, {hi:.1e}]"


def table(summary: dict[str, object]) -> str:
    """The short text table of a summary."""
    lines = [f"fleet-sim encounters: {summary['count']:,} encounters of model "
             f"{summary['model']['name']!r}, seed {summary['seed']}, "  # type: ignore[index]
             f"{summary['workers']} workers, {summary['wall_s']:.0f} s, "
             f"{summary['encounters_per_s']:.1f} encounters/s",
             f"NMAC: separation < d_safe {summary['model']['d_safe_m']:g} m; collision: < "  # type: ignore[index]
             f"{summary['model']['collision_distance_m']:g} m; 95 % Wilson intervals",  # type: ignore[index]
             "", f"{'set':<14}{'flown':<8}{'flights':>8}  {'NMAC  rate [95 % CI]':<34}"
             f"{'collisions  rate [95 % CI]':<34}{'min sep [m]':>11}"]
    names = {"method": "the method", "none": "no avoidance", "rvo": "RVO2-3D"}
    for part, label in (("all", "all"), ("cooperative_only", "cooperative")):
        block = summary[part]  # type: ignore[index]
        for k, v in block.items():  # type: ignore[union-attr]
            if k == "encounters":
                continue
            if k == "rvo" and part == "all":
                continue
            n = v["nmac"]["trials"]
            ms = v["min_separation_m"]
            lines.append(f"{label:<14}{names[k]:<14}{n:>8d}  {_fmt_rate(v['nmac']):<34}"
                         f"{_fmt_rate(v['collision']):<34}"
                         f"{'-' if ms is None else f'{ms:.2f}':>11}")
    lines.append("")
    for key, rr in summary["risk_ratio"].items():  # type: ignore[union-attr]
        v = rr["nmac"]
        if v["value"] is None:
            lines.append(f"risk ratio (NMAC) {key}: undefined ({v['why']})")
        else:
            lines.append(f"risk ratio (NMAC) {key}: {v['value']:.3g} "
                         f"[{v['ci95'][0]:.2g}, {v['ci95'][1]:.2g}] ({v['method']})")
    worst = summary["worst"]
    if worst:
        lines.append("")
        lines.append("worst encounters (fleet-sim offline FILE --out DIR replays one):")
        for w in worst:  # type: ignore[union-attr]
            s = w["min_separation_m"]
            lines.append(f"  {w['file']}: encounter {w['index']}, method {s['method']:.3f} m, "
                         f"no avoidance {s['none']:.3f} m"
                         + ("" if s["rvo"] is None else f", RVO2-3D {s['rvo']:.3f} m"))
    return "\n".join(lines) + "\n"
