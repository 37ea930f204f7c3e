#!/usr/bin/env bash
# Installs every Debian package ILE needs (idempotent) and builds Release into build/.
set -euo pipefail
cd "$(dirname "$0")/.."

packages=(
  build-essential cmake ninja-build pkg-config ccache
  libtorch-dev libopencv-dev libeigen3-dev libcli11-dev libhdf5-dev
  clang libfuzzer-14-dev libclang-rt-14-dev
  libgtest-dev libssl-dev libtomlplusplus-dev nlohmann-json3-dev libspdlog-dev libopenblas0-openmp libdnnl-dev libgloo-dev
  # PyTorch for the tests' and benchmarks' reference side and for importing torchvision weights; ile itself
  # (run, export, classify) needs no Python.
  python3-torch python3-torchvision python3-matplotlib python3-numpy
  dataset-fashion-mnist
  # ip, tc and taskset: two hosts on this machine across a shaped link (scripts/netns_hosts.sh)
  iproute2 util-linux
  # ROS 1, for the node ile-ros and its messages (a master, roscpp, image_transport, cv_bridge, actionlib,
  # rosbag, the generators, and the command-line clients)
  ros-base-dev libcv-bridge-dev libimage-transport-dev libactionlib-dev librosbag-dev ros-sensor-msgs
  ros-std-srvs python3-rosmaster python3-gencpp python3-genpy python3-rospy python3-rostopic python3-rosservice
  python3-std-msgs python3-sensor-msgs python3-actionlib-msgs python3-actionlib python3-std-srvs python3-roslaunch
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
fi

cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release
cmake --build build -j "$(nproc)"
