#!/usr/bin/env bash
# Print the base image for docker/Dockerfile (its ARG BASE), making one when none can be had.
#
#   BASE=$(docker/base.sh)        (needs a Docker engine: DOCKER_HOST, see docker/engine.sh)
#
# 1. FC_BASE (default python:3.11-slim) if the engine has it or can pull it;
# 2. else the local Debian base FC_LOCAL_BASE (default formation-companion/base:bookworm) if the
#    engine already has it (kept in the data root between runs);
# 3. else that base is made from Debian packages: `debootstrap --variant=minbase bookworm` with
#    python3 and python3-venv (Python 3.11, as python:3.11-slim), the machine's CA certificates
#    (pip verifies TLS against them: PIP_CERT), then `docker import` (~45 s). As root only;
#    debootstrap is installed with apt-get when missing.
# What it chose, and why, goes to stderr.
set -euo pipefail

BASE=${FC_BASE:-python:3.11-slim}
LOCAL_BASE=${FC_LOCAL_BASE:-formation-companion/base:bookworm}
MIRROR=${FC_DEBIAN_MIRROR:-http://deb.debian.org/debian}
SUITE=bookworm
PULL_TIMEOUT_S=${FC_PULL_TIMEOUT_S:-30}
CA_BUNDLE=/etc/ssl/certs/ca-certificates.crt

say() { echo "base: $*" >&2; }
die() { say "$*"; exit 1; }
have() { docker image inspect "$1" >/dev/null 2>&1; }

if have "$BASE"; then say "using $BASE (already in the engine)"; echo "$BASE"; exit 0; fi
if timeout "$PULL_TIMEOUT_S" docker pull -q "$BASE" >/dev/null 2>&1; then
    say "pulled $BASE"; echo "$BASE"; exit 0
fi
say "cannot pull $BASE (no image registry reachable?)"
if have "$LOCAL_BASE"; then
    say "using $LOCAL_BASE, made earlier from Debian packages (docker rmi it to remake)"
    echo "$LOCAL_BASE"; exit 0
fi

[ "$(id -u)" -eq 0 ] || die "making $LOCAL_BASE with debootstrap needs root (sudo make image), \
or give a base that exists: make image BASE=IMAGE"
if ! command -v debootstrap >/dev/null; then
    say "installing Debian's debootstrap (apt-get)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null \
        || die "apt-get install debootstrap failed"
fi
say "making $LOCAL_BASE from Debian packages: debootstrap $SUITE from $MIRROR, then docker import"
started_s=$SECONDS
root=$(mktemp -d /var/tmp/fc-rootfs.XXXXXX)
trap 'rm -rf "$root"' EXIT
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
    "$SUITE" "$root" "$MIRROR" >"$root.log" 2>&1 \
    || { tail -20 "$root.log" >&2; die "debootstrap failed (log $root.log)"; }
rm -f "$root.log"
# The machine's CA certificates: a TLS-inspecting proxy's CA is trusted here, so pip must too.
[ -r "$CA_BUNDLE" ] && cp "$CA_BUNDLE" "$root/etc/ssl/certs/ca-certificates.crt"
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
tar -C "$root" -c . | docker import \
    --change "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin" \
    --change "ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt" \
    --change "ENV LANG=C.UTF-8" \
    --change 'CMD ["bash"]' \
    --message "debootstrap --variant=minbase $SUITE + python3 python3-venv ca-certificates" \
    - "$LOCAL_BASE" >/dev/null
say "made $LOCAL_BASE in $((SECONDS - started_s)) s"
echo "$LOCAL_BASE"
