#!/usr/bin/env bash
# ROS 1 for the ROS 1 node and its tests: Debian's ros_comm 1.15 (Noetic era), usable from Debian's Python only.
#   tools/setup_ros1.sh system       install the Debian packages (root; skipped when all are installed,
#                                    `apt-get update` runs once otherwise)
#   tools/setup_ros1.sh venv [DIR]   make DIR (default .venv-ros1) with /usr/bin/python3 -m venv
#                                    --system-site-packages (rospy, rosbag, genpy come from Debian) and install
#                                    the project and the core dependencies the node needs into it
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
    ros-core python3-rospy python3-rosbag python3-genpy python3-rostopic rosbash
    python3-std-msgs python3-std-srvs python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-venv
)
# What the node imports (cli → rich, spot_msgs → rosbags, streaming/model → numpy, scipy, scikit-learn,
# io.load_model → pyarrow); the version ranges are taken from pyproject.toml, the one place that pins them.
NODE_DEPS=(numpy scipy scikit-learn pyarrow rich rosbags)

system() {
    local missing=() pkg
    for pkg in "${PACKAGES[@]}"; do
        if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
            missing+=("$pkg")
        fi
    done
    if ((${#missing[@]} == 0)); then
        echo "setup_ros1: Debian ROS 1 already installed"
        return
    fi
    echo "setup_ros1: installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    echo "setup_ros1: done"
}

venv() {
    local dir="${1:-.venv-ros1}"
    /usr/bin/python3 -c 'import rospy, rosbag, genpy' 2>/dev/null \
        || { echo "setup_ros1: Debian ROS 1 is not installed (run: sudo tools/setup_ros1.sh system)" >&2; exit 1; }
    /usr/bin/python3 -m venv --clear --system-site-packages "$dir"
    mapfile -t specs < <(/usr/bin/python3 - "${NODE_DEPS[@]}" <<'PYEOF'
import re, sys, tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
wanted = set(sys.argv[1:])
for spec in deps:
    if re.split(r"[<>=!~\[; ]", spec, maxsplit=1)[0].lower() in wanted:
        print(spec)
PYEOF
)
    "$dir/bin/pip" install --quiet --disable-pip-version-check "${specs[@]}"
    "$dir/bin/pip" install --quiet --disable-pip-version-check --no-deps -e .
    "$dir/bin/python" -c 'import rospy, proprioterrain.cli'
    echo "setup_ros1: $dir ready ($("$dir/bin/python" --version), ${specs[*]})"
}

case "${1:-}" in
    system) system ;;
    venv) venv "${2:-}" ;;
    *) echo "usage: $0 system | venv [DIR]" >&2; exit 2 ;;
esac
