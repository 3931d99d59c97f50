#!/usr/bin/env bash
# colcon-build the interface package and the Python package into install/.
# The repository root is itself a package, so colcon would not crawl into msg_defs/:
# both are named as base paths (in a ROS workspace: --base-paths src/<repo> src/<repo>/msg_defs).
set -euo pipefail
cd "$(dirname "$0")/.."
source .venv/bin/activate
export AMENT_PREFIX_PATH="$VIRTUAL_ENV"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV"
# tf2_msgs (for /tf_static) is not among the ROS wheels: where the environment has none, build
# compat/tf2_msgs (upstream's TFMessage definition, hence tf2's type hash); a full ROS 2 install
# brings its own and this package is left out.
base_paths=(. msg_defs)
if ! python -c "from ament_index_python.packages import get_package_prefix as p; p('tf2_msgs')" 2>/dev/null; then
  base_paths+=(compat/tf2_msgs)
fi
colcon --log-base log build --base-paths "${base_paths[@]}" --symlink-install \
  --event-handlers console_cohesion- summary+ status- \
  --cmake-args -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$VIRTUAL_ENV/bin/python"
