# shellcheck shell=bash
# Run-time environment of the project's venv (ROS 2 Jazzy from PyPI wheels + aghf_interfaces).
# Source it (bash), from any folder:  source scripts/env.sh
# Sourced by every project script; safe under `set -euo pipefail` and when sourced twice.
# Make the venv first with scripts/setup.sh.

case "${BASH_SOURCE[0]}" in
  */*) _aghf_root="${BASH_SOURCE[0]%/*}/.." ;;
  *) _aghf_root=.. ;;
esac
_aghf_root="$(cd "$_aghf_root" && pwd)"
_aghf_venv="$_aghf_root/.venv"

# Put $2 first in the colon-separated variable named $1 (moving it there if already present).
_aghf_prepend() {
  local rest=":${!1:-}:"
  rest="${rest//:"$2":/:}"
  rest="${rest#:}"
  rest="${rest%:}"
  export "$1=$2${rest:+:$rest}"
}

export AGHF_ROOT="$_aghf_root"
export VIRTUAL_ENV="$_aghf_venv"
_aghf_prepend PATH "$_aghf_venv/bin"
# setup.sh links the console scripts where ament (ros2 run) looks, <prefix>/lib/aghf_planner,
# and registers the venv as aghf_planner's ament prefix (share/aghf_planner, the ament index).
_aghf_prepend PATH "$_aghf_venv/lib/aghf_planner"

# The wheels install in the venv prefix itself: Python packages in its site-packages (so no
# PYTHONPATH is needed), shared libraries in lib/ with no RPATH, CMake and ament index files in
# share/, and some vendored libraries in site-packages/ros_*.libs.
_aghf_prepend AMENT_PREFIX_PATH "$_aghf_venv"
_aghf_prepend CMAKE_PREFIX_PATH "$_aghf_venv"
for _aghf_libs in "$_aghf_venv"/lib/python3.*/site-packages/ros_*.libs; do
  if [ -d "$_aghf_libs" ]; then _aghf_prepend LD_LIBRARY_PATH "$_aghf_libs"; fi
done
_aghf_prepend LD_LIBRARY_PATH "$_aghf_venv/lib"
# ros_wheels_bootstrapper.pth would otherwise re-execute every venv python to set the same
# LD_LIBRARY_PATH; with it set here that is not needed.
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1

# Fast DDS is the only middleware installed.
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"

# DDS discovery stays on this machine's loopback, always (a hard rule of the workplace).
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# The project's own DDS domain unless the caller chose one.
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"

if [ ! -x "$_aghf_venv/bin/python" ]; then
  echo "[env] no venv at $_aghf_venv yet: run scripts/setup.sh" >&2
fi
unset _aghf_root _aghf_venv _aghf_libs
unset -f _aghf_prepend
