#!/usr/bin/env bash
# snowpipe: install everything on Debian 12 (as root), build the native core, run the demo shot.
#   ./setup.sh            install + build + simulate and render shots/demo
#   ./setup.sh --no-demo  install + build only (used by ./test.sh)
# Idempotent: a second run only rebuilds what changed.
set -euo pipefail
cd "$(dirname "$0")"

APT_PACKAGES=(
  build-essential python3 python3-venv python3-dev
  libopenvdb-dev libopenvdb-tools libboost-dev libboost-iostreams-dev libtbb-dev
  libimath-dev libembree-dev libllvm19 ffmpeg chromium
)

log() { printf '%s setup: %s\n' "$(date -u +%Y-%m-%dT%H:%M:%S)" "$*" >&2; }

missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if ((${#missing[@]})); then
  log "installing Debian packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [[ ! -x .venv/bin/python ]]; then
  log "creating .venv with $PYTHON"
  "$PYTHON" -m venv .venv
fi

# Python dependencies: reinstalled only when pyproject.toml changes.
stamp=.venv/.snowpipe-deps
want=$(sha256sum pyproject.toml | cut -d' ' -f1)
if [[ ! -f $stamp || $(cat "$stamp") != "$want" ]]; then
  log "installing Python dependencies into .venv"
  .venv/bin/python -m pip install -q -U pip
  .venv/bin/python -m pip install -q "scikit-build-core>=0.10" "nanobind>=2.4" "cmake>=3.26,<4" ninja
  .venv/bin/python -m pip install -q --no-build-isolation -e ".[test]"
  echo "$want" > "$stamp"
else
  log "building the native core (incremental)"
  .venv/bin/python -m pip install -q --no-build-isolation --no-deps -e .
fi

if [[ ${1:-} != --no-demo ]]; then
  log "running the demo shot: shots/demo -> out/demo"
  .venv/bin/snowpipe run shots/demo
fi
