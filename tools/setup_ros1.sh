#!/usr/bin/env bash
# Install Debian's ROS 1 (ros_comm 1.15, Noetic era) for the ROS 1 node and its tests. Needs root.
# Skips apt entirely when every package is already installed; runs `apt-get update` once otherwise.
set -euo pipefail

PACKAGES=(
    ros-core python3-rospy python3-rosbag python3-genpy python3-rostopic rosbash
    python3-std-msgs python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-venv
)

missing=()
for pkg in "${PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done

if ((${#missing[@]} == 0)); then
    echo "setup_ros1: Debian ROS 1 already installed"
    exit 0
fi

echo "setup_ros1: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "setup_ros1: done"
