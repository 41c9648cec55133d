#!/usr/bin/env bash
# One entry point for a fresh machine: sets up what is missing, then runs a job.
#   bash run.sh demo        set up, then run the main job (benchmark on the default simulated log)
#   bash run.sh test        set up, then run the test suite
#   bash run.sh lint        set up, then run ruff (lint and format check)
#   bash run.sh setup       set up only
#   bash run.sh tslam ARGS  set up, then run the tslam command
# The virtual environment lives in .venv (override with TSLAM_VENV). Set-up is skipped when
# pyproject.toml and constraints.txt have not changed since the last one.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
VENV="${TSLAM_VENV:-.venv}"
PY="${PYTHON:-python3}"

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

# Another package manager (unattended-upgrades, a second apt) may hold the dpkg or apt lock:
# wait for it, up to APT_LOCK_WAIT_S seconds, instead of failing.
APT_LOCK_WAIT_S="${APT_LOCK_WAIT_S:-600}"
apt_get() {
    as_root env DEBIAN_FRONTEND=noninteractive apt-get -o "DPkg::Lock::Timeout=$APT_LOCK_WAIT_S" "$@"
}

# apt-get update takes the lists lock, which DPkg::Lock::Timeout does not cover: retry while
# the failure is a held lock, fail at once on any other error.
apt_update() {
    local deadline=$((SECONDS + APT_LOCK_WAIT_S)) err said=0
    while ! err=$(apt_get update -qq 2>&1 >/dev/null); do
        if [[ "$err" != *"Could not get lock"* ]] || ((SECONDS >= deadline)); then
            echo "$err" >&2
            return 1
        fi
        if [ "$said" = 0 ]; then
            echo "run.sh: waiting for another package manager to release the apt lists lock" >&2
            said=1
        fi
        sleep 2
    done
}

apt_updated=0
apt_install() {
    command -v apt-get >/dev/null || { echo "run.sh: please install $* with your package manager" >&2; exit 1; }
    if [ "$apt_updated" = 0 ]; then apt_update; apt_updated=1; fi
    apt_get install -y -qq "$@" >/dev/null
}

# The linker cache is read whole before it is searched: `ldconfig -p | grep -q` under pipefail
# reports a missing library whenever grep's early exit kills ldconfig with SIGPIPE.
have_library() {
    local cache
    cache=$(ldconfig -p 2>/dev/null || /sbin/ldconfig -p 2>/dev/null || true)
    [[ "$cache" == *"$1"* ]]
}

ensure_libusb() {
    # open3d loads libusb-1.0 at import time.
    if ! have_library libusb-1.0.so.0; then
        echo "run.sh: installing libusb-1.0-0 (needed by open3d)" >&2
        apt_install libusb-1.0-0
    fi
}

setup() {
    ensure_libusb
    if [ ! -x "$VENV/bin/python" ]; then
        echo "run.sh: creating $VENV" >&2
        if ! "$PY" -m venv "$VENV" 2>/dev/null; then
            rm -rf "$VENV"
            ver=$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
            apt_install "python${ver}-venv" || apt_install python3-venv
            "$PY" -m venv "$VENV"
        fi
    fi
    stamp="$VENV/.tslam-setup"
    want=$(cat pyproject.toml constraints.txt | sha256sum | cut -d' ' -f1)
    if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
        echo "run.sh: installing tslam and its dependencies into $VENV" >&2
        "$VENV/bin/python" -m pip install -q --upgrade pip
        "$VENV/bin/python" -m pip install -q -c constraints.txt -e ".[dev,view]"
        echo "$want" > "$stamp"
    fi
    # numba compiles each kernel on its first call (about 15 s of CPU): here, once per change of
    # the sources, rather than in the first run (tslam/warm_up.py).
    warm="$VENV/.tslam-warm"
    sources=$(find tslam -name '*.py' -print0 | LC_ALL=C sort -z | xargs -0 cat | sha256sum | cut -d' ' -f1)
    if [ ! -f "$warm" ] || [ "$(cat "$warm")" != "$sources" ]; then
        echo "run.sh: compiling the numba kernels (once per change of the sources)" >&2
        if "$VENV/bin/python" -m tslam.warm_up >/dev/null; then
            echo "$sources" > "$warm"
        else
            echo "run.sh: the warm-up failed; runs will compile the kernels on first use" >&2
        fi
    fi
}

# Sourcing run.sh (the tests do) defines the functions above and runs nothing.
[[ "${BASH_SOURCE[0]}" != "$0" ]] && return 0

cmd="${1:-demo}"
[ $# -gt 0 ] && shift
case "$cmd" in
    setup) setup ;;
    demo)  setup; exec "$VENV/bin/tslam" demo "$@" ;;
    test)  setup; exec "$VENV/bin/python" -m pytest "$@" ;;
    lint)  setup; "$VENV/bin/ruff" check . && "$VENV/bin/ruff" format --check . ;;
    tslam) setup; exec "$VENV/bin/tslam" "$@" ;;
    *) echo "usage: bash run.sh demo|test|lint|setup|tslam ARGS" >&2; exit 2 ;;
esac
