#!/usr/bin/env bash
# `docker compose` (the v2 plugin) when the engine's client has it, else Debian's
# `docker-compose` (v1), on docker/compose.yaml: docker/compose.sh up | ps | logs | down ...
set -euo pipefail
file="$(cd "$(dirname "$0")" && pwd)/compose.yaml"
if docker compose version >/dev/null 2>&1; then exec docker compose -f "$file" "$@"; fi
command -v docker-compose >/dev/null \
    || { echo "compose: neither 'docker compose' nor 'docker-compose' (apt-get install docker-compose)" >&2; exit 1; }
exec docker-compose -f "$file" "$@"
