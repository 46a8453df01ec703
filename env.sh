# Source me (bash or zsh): `source env.sh` activates the project venv and the ros_ws overlay,
# so `python -c "import rclpy, tdec_msgs.msg"` works and tdec's executables are on PATH.
# Run `make setup` once first.
if [ -n "${BASH_SOURCE[0]:-}" ]; then
  _tdec_root=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
else
  _tdec_root=$(cd "$(dirname "$0")" && pwd)
fi
if [ ! -f "$_tdec_root/ros_ws/install/setup.sh" ]; then
  echo "env.sh: no build found; run 'make setup' in $_tdec_root first" >&2
  return 1 2>/dev/null || exit 1
fi
# colcon's and the venv's scripts read unset variables: relax `set -u` while sourcing them.
case $- in *u*) _tdec_nounset=1; set +u ;; *) _tdec_nounset= ;; esac
# shellcheck disable=SC1091
. "$_tdec_root/.venv/bin/activate"
# The venv is the underlay: the ROS 2 wheels install their ament index and CMake files there.
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
_tdec_shell=bash
[ -n "${ZSH_VERSION:-}" ] && _tdec_shell=zsh
# shellcheck disable=SC1090
. "$_tdec_root/ros_ws/install/local_setup.$_tdec_shell"
# ros2cli is not installable from PyPI; put the `ros2 run` directories on PATH instead.
for _tdec_pkg in tdec_sim tdec_policy; do
  case ":$PATH:" in
    *":$_tdec_root/ros_ws/install/$_tdec_pkg/lib/$_tdec_pkg:"*) ;;
    *) PATH="$_tdec_root/ros_ws/install/$_tdec_pkg/lib/$_tdec_pkg:$PATH" ;;
  esac
done
export PATH TDEC_ROOT="$_tdec_root"
[ -n "$_tdec_nounset" ] && set -u
unset _tdec_root _tdec_shell _tdec_pkg _tdec_nounset
