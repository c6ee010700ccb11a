#!/usr/bin/env bash
# Build the project's one image (FC_IMAGE, default formation-companion:local) from
# docker/Dockerfile on a base from docker/base.sh. Needs an engine: run it through
# docker/engine.sh (as `make image` does), which starts dockerd when none runs.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE=${FC_IMAGE:-formation-companion:local}
started_s=$SECONDS
base=$(docker/base.sh)
base_s=$((SECONDS - started_s))
echo "image: building $IMAGE on $base" >&2
docker build --network host --build-arg "BASE=$base" -f docker/Dockerfile -t "$IMAGE" . >&2
# Earlier builds of this image, now untagged: only ours (by label), never anyone else's.
docker image prune -f --filter label=org.opencontainers.image.title=formation-companion >/dev/null
echo "image: $IMAGE built (base ${base_s} s, build $((SECONDS - started_s - base_s)) s)" >&2
