# Source me (bash): venv, ROS 2 environment of the built workspace, executables, Fast DDS profile.
_bifocal_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
if [ ! -f "$_bifocal_root/install/setup.bash" ]; then
  echo "env.sh: run 'make setup' first" >&2
  return 1 2>/dev/null || exit 1
fi
source "$_bifocal_root/.venv/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# install/setup.bash reads unset variables (COLCON_TRACE): relax nounset around it.
case $- in *u*) _bifocal_nounset=1; set +u ;; *) _bifocal_nounset=0 ;; esac
source "$_bifocal_root/install/setup.bash"
[ "$_bifocal_nounset" = 1 ] && set -u
export PATH="$_bifocal_root/install/bifocal_reid_ros/lib/bifocal_reid_ros:$PATH"
export FASTRTPS_DEFAULT_PROFILES_FILE="${FASTRTPS_DEFAULT_PROFILES_FILE:-$_bifocal_root/config/fastdds_profile.xml}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
export BIFOCAL_ROOT="$_bifocal_root"
unset _bifocal_root _bifocal_nounset
