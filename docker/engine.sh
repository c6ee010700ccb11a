#!/usr/bin/env bash
# A Docker engine for this project's image and compose fleet, on a machine that may have none.
#
#   docker/engine.sh run CMD...   start an engine if none answers, run CMD with DOCKER_HOST set,
#                                 then stop the engine again if this call started it
#   docker/engine.sh start        start one (prints `export DOCKER_HOST=...`); `stop` ends it
#   docker/engine.sh status       say which engine would be used
#
# An engine that already answers (DOCKER_HOST, else /var/run/docker.sock) is used as it is and
# never stopped. Otherwise, as root, Debian's dockerd is started with everything of its own under
# FC_DOCKER_DIR (default /var/tmp/formation-companion-docker): data root (kept between runs, so
# the imported base image and the build cache survive), exec root, socket and pidfile, so it never
# meets another dockerd. A lock on that folder, held by `flock` for as long as our dockerd lives,
# keeps two of ours off one data root. No iptables and no docker0 bridge (the host's network is
# left alone): every build and container uses the host network, as the compose fleet does.
# Missing Debian packages (docker.io, docker-compose) are installed with apt-get when root.
set -euo pipefail

DIR=${FC_DOCKER_DIR:-/var/tmp/formation-companion-docker}
SOCK=$DIR/docker.sock
PIDFILE=$DIR/dockerd.pid
OURS=$DIR/started-by-engine.sh      # present while a dockerd started by this script runs
LOG=$DIR/dockerd.log
START_TIMEOUT_S=${FC_DOCKER_START_TIMEOUT_S:-60}

say() { echo "engine: $*" >&2; }
die() { say "$*"; exit 1; }

answers() {  # does the engine at $1 (a DOCKER_HOST value) answer?
    DOCKER_HOST=$1 timeout 10 docker version --format '{{.Server.Version}}' >/dev/null 2>&1
}

need_packages() {  # $1: also dockerd (to start one)
    local missing=()
    if [ "${1:-}" = dockerd ]; then command -v dockerd >/dev/null || missing+=(docker.io); fi
    command -v docker >/dev/null || missing+=(docker.io)
    command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 \
        || missing+=(docker-compose)
    [ ${#missing[@]} -eq 0 ] && return 0
    [ "$(id -u)" -eq 0 ] || die "needs ${missing[*]}: sudo apt-get install ${missing[*]}"
    say "installing Debian's ${missing[*]} (apt-get)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null \
        || die "apt-get install ${missing[*]} failed"
}

existing_host() {  # prints the DOCKER_HOST of an engine that answers, if any
    if [ -n "${DOCKER_HOST:-}" ] && answers "$DOCKER_HOST"; then echo "$DOCKER_HOST"; return 0; fi
    if [ -S /var/run/docker.sock ] && answers unix:///var/run/docker.sock; then
        echo unix:///var/run/docker.sock; return 0
    fi
    if [ -S "$SOCK" ] && answers "unix://$SOCK"; then echo "unix://$SOCK"; return 0; fi
    return 1
}

STARTED=0       # set by start() when it started a dockerd
ENGINE_HOST=    # set by start(): the DOCKER_HOST to use

start() {
    local host
    if [ -e "$OURS" ] && ! kill -0 "$(cat "$PIDFILE" 2>/dev/null || echo 0)" 2>/dev/null; then
        rm -f "$OURS"   # left by a dockerd of ours that died
    fi
    if command -v docker >/dev/null && host=$(existing_host); then
        need_packages
        say "using the running engine at $host"
        ENGINE_HOST=$host
        return 0
    fi
    need_packages dockerd
    [ "$(id -u)" -eq 0 ] || die "no Docker engine answers and only root can start dockerd here \
(sudo $0 start, or start Docker yourself)"
    mkdir -p "$DIR/data" "$DIR/exec"
    if ! flock -n "$DIR/lock" true; then
        say "another dockerd of ours holds $DIR; waiting for it"
        flock -w "$START_TIMEOUT_S" "$DIR/lock" true || die "$DIR stays locked (lsof $DIR/lock)"
        if host=$(existing_host); then ENGINE_HOST=$host; return 0; fi
    fi
    rm -f "$PIDFILE" "$SOCK"
    # flock -o: the lock stays with the flock process (alive as long as dockerd), not with
    # dockerd's children (containerd, shims).
    setsid flock -o "$DIR/lock" dockerd --iptables=false --ip-masq=false --bridge=none \
        --storage-driver=overlay2 --data-root="$DIR/data" --exec-root="$DIR/exec" \
        --pidfile="$PIDFILE" --host="unix://$SOCK" >"$LOG" 2>&1 </dev/null &
    local waited=0
    until answers "unix://$SOCK"; do
        sleep 1
        waited=$((waited + 1))
        if [ "$waited" -ge "$START_TIMEOUT_S" ] || ! kill -0 $! 2>/dev/null; then
            tail -20 "$LOG" >&2
            die "dockerd did not come up in ${waited} s (log: $LOG)"
        fi
    done
    touch "$OURS"
    STARTED=1
    ENGINE_HOST=unix://$SOCK
    say "started dockerd $(cat "$PIDFILE") (data root $DIR/data, log $LOG) in ${waited} s"
}

stop() {
    if [ ! -e "$OURS" ]; then
        say "no dockerd started by this script runs; nothing stopped"
        return 0
    fi
    local pid
    pid=$(cat "$PIDFILE" 2>/dev/null || true)
    if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
        kill -TERM "$pid"
        for _ in $(seq 60); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
        kill -0 "$pid" 2>/dev/null && { say "dockerd $pid ignores SIGTERM; SIGKILL"; kill -KILL "$pid"; }
        say "stopped dockerd $pid"
    fi
    # dockerd leaves its default network namespace mounted in the exec root: unmount whatever
    # is still mounted under our folder (ours alone), so it can be removed.
    awk -v d="$DIR/" 'index($2, d) == 1 {print $2}' /proc/self/mounts | sort -r \
        | while read -r mnt; do umount "$mnt" 2>/dev/null || umount -l "$mnt" || true; done
    rm -f "$OURS"
}

case "${1:-}" in
    start) start; echo "export DOCKER_HOST=$ENGINE_HOST" ;;
    stop) stop ;;
    status)
        if host=$(existing_host); then echo "engine at $host"; [ -e "$OURS" ] && echo "(started by $0)"
        else echo "no engine answers"; exit 1; fi ;;
    run)
        shift
        [ $# -gt 0 ] || die "usage: $0 run CMD..."
        start
        export DOCKER_HOST=$ENGINE_HOST
        rc=0
        "$@" || rc=$?
        if [ "$STARTED" -eq 1 ]; then stop; fi
        exit "$rc" ;;
    *) echo "usage: $0 start|stop|status|run CMD..." >&2; exit 2 ;;
esac
