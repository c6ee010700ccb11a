#!/usr/bin/env bash
# Print the SHA-256 of the image's inputs in the tree at ROOT (default: this repository):
# docker/Dockerfile, .dockerignore, and every file and link the Dockerfile copies
# (pyproject.toml, README.md, companion/, sim/, config/) but what .dockerignore leaves out
# (__pycache__, *.pyc, *.egg-info): each file's path and content, each link's target.
# docker/build.sh labels the image with it (formation-companion.inputs) and rebuilds when it
# differs; tests/deploy/test_compose_flight.py fails when the image flown is not the tree's.
#
#   docker/inputs.sh [ROOT]
set -euo pipefail
cd "${1:-$(dirname "$0")/..}"
copied=(pyproject.toml README.md companion sim config)
for path in docker/Dockerfile .dockerignore "${copied[@]}"; do
    [ -e "$path" ] || { echo "inputs: $PWD/$path is missing: not this project's tree?" >&2; exit 1; }
done
{
    sha256sum docker/Dockerfile .dockerignore
    find "${copied[@]}" \( -name __pycache__ -o -name '*.egg-info' \) -prune \
        -o -type f ! -name '*.pyc' -print0 | LC_ALL=C sort -z | xargs -0 sha256sum
    find "${copied[@]}" \( -name __pycache__ -o -name '*.egg-info' \) -prune \
        -o -type l -printf '%p -> %l\n' | LC_ALL=C sort
} | sha256sum | cut -d' ' -f1
