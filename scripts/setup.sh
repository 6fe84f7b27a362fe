#!/usr/bin/env bash
# Installs every Debian 12 package spreadlab needs to build, test and run.
# Idempotent; run as root (or with sudo) on a fresh machine: bash scripts/setup.sh
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git
  libeigen3-dev libsqlite3-dev libhdf5-dev libfftw3-dev libopencv-dev libceres-dev
  libcli11-dev catch2 libxrl-dev libopenmpi-dev openmpi-bin
  libtomlplusplus-dev nlohmann-json3-dev libssl-dev gnuplot-nox
  python3 python3-xraylib python3-numpy hdf5-tools sqlite3 time chromium
  clang libclang-rt-14-dev libomp-14-dev jq
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#packages[@]} packages already installed"
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
echo "setup: installing ${#missing[@]} packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "setup: done"
