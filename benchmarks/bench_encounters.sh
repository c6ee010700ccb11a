#!/bin/sh
# The targets of issue 25 (fleet-sim encounters): a pairwise set and a formation-versus-intruder
# set, each flown three ways, on a local Dask cluster of every core. Output kept in
# benchmarks/bench_encounters.out.txt and benchmarks/encounters/{pairwise,formation}/
# (encounters.json, table.txt, worst/K.toml; the per-encounter CSV is left out of git).
# Run: sh benchmarks/bench_encounters.sh [PAIRWISE_COUNT] [FORMATION_COUNT]
set -e
cd "$(dirname "$0")/.."
PAIRWISE=${1:-100000}
FORMATION=${2:-10000}
for set in "pairwise $PAIRWISE" "formation $FORMATION"; do
    set -- $set
    echo "\$ fleet-sim encounters --model config/encounters/$1.toml --count $2 --seed 1 --out benchmarks/encounters/$1"
    date -u
    .venv/bin/fleet-sim encounters --model "config/encounters/$1.toml" --count "$2" --seed 1 \
        --out "benchmarks/encounters/$1"
    uptime
done
