#!/usr/bin/env bash
# Build the project's one image (FC_IMAGE, default formation-companion:local) from
# docker/Dockerfile on a base from docker/base.sh. Needs an engine: run it through
# docker/engine.sh (as `make image` does), which starts dockerd when none runs.
#
# The image is labelled with the hash of its inputs (docker/inputs.sh: the files it copies,
# the Dockerfile) and its base's id; an image whose labels match the tree is kept as it is,
# any other is rebuilt, so what is flown is what the tree says.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE=${FC_IMAGE:-formation-companion:local}
started_s=$SECONDS
base=$(docker/base.sh)
base_s=$((SECONDS - started_s))
inputs=$(docker/inputs.sh)
base_id=$(docker image inspect --format '{{.Id}}' "$base")
label() { docker image inspect --format "{{index .Config.Labels \"$1\"}}" "$IMAGE" 2>/dev/null || true; }
if [ "$(label formation-companion.inputs)" = "$inputs" ] && [ "$(label formation-companion.base)" = "$base_id" ]; then
    echo "image: $IMAGE is up to date (inputs ${inputs:0:12}, base $base)" >&2
    exit 0
fi
echo "image: building $IMAGE on $base (inputs ${inputs:0:12})" >&2
docker build --network host --build-arg "BASE=$base" --label "formation-companion.inputs=$inputs" \
    --label "formation-companion.base=$base_id" -f docker/Dockerfile -t "$IMAGE" . >&2
# Earlier builds of this image, now untagged: only ours (by label), never anyone else's.
docker image prune -f --filter label=org.opencontainers.image.title=formation-companion >/dev/null
echo "image: $IMAGE built (base ${base_s} s, build $((SECONDS - started_s - base_s)) s, inputs ${inputs:0:12})" >&2
