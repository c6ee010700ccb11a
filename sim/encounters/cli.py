"""``fleet-sim encounters``: the command line of the Monte Carlo safety evaluation."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["add_parser"]


def _whole(text: str) -> int:
    try:
        return int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def _run(args: argparse.Namespace) -> int:
    from .model import EncounterModelError, load_model

    try:
        from .run import check_count, run_encounters
    except ImportError as exc:
        raise EncounterModelError(
            f"fleet-sim encounters needs Dask distributed and scipy ({exc.name} is missing): "
            f"pip install 'formation-companion[encounters]'") from None

    model = load_model(args.model)
    check_count(args.count, args.batch_size)
    if args.workers is not None and not 1 <= args.workers <= 4096:
        raise EncounterModelError(f"--workers: must be in [1, 4096], got {args.workers}")
    if not 0 <= args.worst <= 1000:
        raise EncounterModelError(f"--worst: must be in [0, 1000], got {args.worst}")
    summary = run_encounters(model, seed=args.seed, count=args.count, out=Path(args.out),
                             batch_size=args.batch_size, scheduler=args.scheduler,
                             workers=args.workers, worst=args.worst, with_rvo=not args.no_rvo,
                             progress=not args.quiet)
    from .run import table

    print(table(summary), end="")
    print(f"wrote {args.out}/encounters.json, encounters.csv, table.txt and worst/")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("encounters", help="Monte Carlo safety evaluation: NMAC and collision "
                                          "rates over many encounters, on Dask")
    p.add_argument("--model", default=None,
                   help="encounter model TOML (docs/encounters.md; default: the built-in, "
                        "pairwise, the paper's limits)")
    p.add_argument("--count", type=_whole, default=1000,
                   help="encounters to fly, 1 to 10^7 (default 1000)")
    p.add_argument("--seed", type=_whole, default=0, help="seed of the encounters (default 0)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="join a running Dask cluster (tcp://HOST:8786); default: a local "
                        "cluster with one worker per core")
    p.add_argument("--workers", type=_whole, default=None,
                   help="workers of the local cluster (default: every core)")
    p.add_argument("--batch-size", type=_whole, default=50,
                   help="encounters flown side by side in one vectorised step (default 50); "
                        "part of the result's identity only through the replay files' slots")
    p.add_argument("--worst", type=_whole, default=5,
                   help="worst encounters written as OUT/worst/K.toml (default 5)")
    p.add_argument("--no-rvo", action="store_true", help="skip the RVO2-3D flights")
    p.add_argument("--quiet", action="store_true", help="no progress bar or lines")
    p.set_defaults(func=_run)
