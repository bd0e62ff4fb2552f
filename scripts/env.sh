# Source this file (bash) to run anything of modrobot_ros: `. scripts/env.sh`.
# It activates .venv (the ROS 2 Jazzy prefix from PyPI wheels), sources the colcon
# workspace in install/ and keeps DDS traffic on this machine. Run scripts/setup.sh
# (make setup) first. Sourcing it twice is harmless.
#
# Every Python start in .venv re-executes itself once with LD_LIBRARY_PATH set
# (the wheels' ros_wheels_bootstrapper.pth); that is expected and cheap.

_modrobot_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
if [ ! -f "$_modrobot_root/.venv/bin/activate" ] || [ ! -f "$_modrobot_root/install/setup.bash" ]; then
    echo "env.sh: $_modrobot_root/.venv or install/setup.bash is missing: run scripts/setup.sh (make setup) first" >&2
    unset _modrobot_root
    return 1
fi

# activate and colcon's setup.bash read unset variables: relax `set -u` while sourcing.
case $- in *u*) _modrobot_nounset=1; set +u ;; *) _modrobot_nounset= ;; esac

# shellcheck disable=SC1091
. "$_modrobot_root/.venv/bin/activate"
# The venv is the underlay prefix that ament_index looks in for rclpy, std_msgs, the
# rmw and type support; install/setup.bash only adds our two packages in front of it.
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
# shellcheck disable=SC1091
. "$_modrobot_root/install/setup.bash"

[ -z "$_modrobot_nounset" ] || set -u
unset _modrobot_nounset _modrobot_root

# Jazzy's replacement for ROS_LOCALHOST_ONLY: discovery stays on loopback.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
