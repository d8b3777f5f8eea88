#!/usr/bin/env bash
# Installs the Debian 12 packages loom needs (build, tests, tools). Idempotent: when every package
# is already installed it does nothing. Usable by CI and by a new user (as root, or with sudo).
#   bash tools/setup.sh [PACKAGE...]     (extra packages, e.g. tools/fuzz.sh's clang)
set -euo pipefail

packages=(
  # toolchain
  g++ cmake ninja-build pkg-config git
  # libraries (see ../shared/reference/deps.md for the CMake targets)
  libeigen3-dev libtbb-dev libopencv-dev libsundials-dev libsuitesparse-dev libchipmunk-dev
  libhdf5-dev libopenmpi-dev openmpi-bin libcli11-dev nlohmann-json3-dev libspdlog-dev libfmt-dev
  libblosc-dev zlib1g-dev
  # GEMM backends (ops/gemm.h): OpenBLAS (OpenMP build), oneDNN and libxsmm for the benchmark
  libopenblas-openmp-dev libdnnl-dev libxsmm-dev
  # tests and benchmarks
  libgtest-dev libgmock-dev libbenchmark-dev
  # plots of the study
  gnuplot-nox
  # what the caller needs besides
  "$@"
)

missing=()
for p in "${packages[@]}"; do
  status=$(dpkg-query -W -f='${Status}' "$p" 2>/dev/null || true)
  [[ "$status" == "install ok installed" ]] || missing+=("$p")
done

if [[ ${#missing[@]} -eq 0 ]]; then
  echo "setup: all ${#packages[@]} packages present"
  exit 0
fi

echo "setup: installing ${#missing[@]} packages: ${missing[*]}"
sudo_cmd=()
[[ $(id -u) -eq 0 ]] || sudo_cmd=(sudo)
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -q
"${sudo_cmd[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
