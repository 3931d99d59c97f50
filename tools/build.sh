#!/usr/bin/env bash
# colcon-build the interface package and the Python package into install/.
# The repository root is itself a package, so colcon would not crawl into msg_defs/:
# both are named as base paths (in a ROS workspace: --base-paths src/<repo> src/<repo>/msg_defs).
set -euo pipefail
cd "$(dirname "$0")/.."
source .venv/bin/activate
export AMENT_PREFIX_PATH="$VIRTUAL_ENV"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV"
colcon --log-base log build --base-paths . msg_defs --symlink-install \
  --event-handlers console_cohesion- summary+ status- \
  --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$VIRTUAL_ENV/bin/python"
