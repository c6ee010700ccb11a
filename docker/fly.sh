#!/usr/bin/env bash
# Build the image and fly the compose fleet once (SCENARIO, default paper_keeping): up until
# mission control has judged the flight, then down (companions stop offboard first); exit code
# mission control's (0: no collision, every vehicle arrived). Outputs in OUT_DIR/SCENARIO
# (default out/compose/). Needs an engine: `make fleet` runs it through docker/engine.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
export SCENARIO=${SCENARIO:-paper_keeping}
export OUT_DIR=${OUT_DIR:-$PWD/out/compose}
mkdir -p "$OUT_DIR"
docker/build.sh
rc=0
docker/compose.sh up --no-build --exit-code-from mission || rc=$?
docker/compose.sh down --timeout 15
echo "fly: mission exit code $rc; outputs in $OUT_DIR/$SCENARIO (summary.json, flight.mcap)"
exit "$rc"
