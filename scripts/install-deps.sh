#!/usr/bin/env bash
# Installs failbank's build, test and figure dependencies from Debian 12's archive. Idempotent.
set -euo pipefail
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
PKGS=(build-essential cmake pkg-config git ccache
      libeigen3-dev catch2 libfcl-dev libccd-dev libmujoco-dev nlohmann-json3-dev
      libbenchmark-dev libssl-dev libcli11-dev libalglib-dev clang libclang-rt-14-dev
      libboost-dev libmsgpack-cxx-dev python3-websockets python3-msgpack
      libopenmpi-dev openmpi-bin
      python3 python3-numpy python3-matplotlib python3-torch)
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "install-deps: installing ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "install-deps: all ${#PKGS[@]} packages present"
fi
