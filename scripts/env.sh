# Source this (bash) after scripts/setup to get the serialdyn_ros environment:
#   source scripts/env.sh
# Activates .venv, exports AMENT_PREFIX_PATH=$VIRTUAL_ENV (so ament_index sees rclpy and the
# message packages from the wheels), sources install/setup.bash and sets safe ROS defaults.
# It keeps the calling shell's set -e/-u as they were.

if [ -z "${BASH_VERSION:-}" ]; then
    echo 'scripts/env.sh: source it from bash' >&2
    return 1
fi
if ! (return 0 2>/dev/null); then
    echo 'scripts/env.sh: source it (source scripts/env.sh), do not run it' >&2
    exit 1
fi

_serialdyn_env_main() {
    local root
    root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
    if [[ ! -f "$root/.venv/bin/activate" ]]; then
        echo "scripts/env.sh: $root/.venv is missing; run scripts/setup first" >&2
        return 1
    fi
    if [[ ! -f "$root/install/setup.bash" ]]; then
        echo "scripts/env.sh: $root/install is missing; run scripts/setup first" >&2
        return 1
    fi
    # shellcheck disable=SC1091
    source "$root/.venv/bin/activate"
    export AMENT_PREFIX_PATH="$VIRTUAL_ENV"
    # shellcheck disable=SC1091
    source "$root/install/setup.bash"
    export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
    # The package's executables live where `ros2 run` looks, which is not on PATH; append it
    # so that e.g. `serialdyn --help` works (last, so it shadows nothing).
    case ":$PATH:" in
        *":$root/install/serialdyn_ros/lib/serialdyn_ros:"*) ;;
        *) export PATH="$PATH:$root/install/serialdyn_ros/lib/serialdyn_ros" ;;
    esac
}

# Keep the caller's -e/-u (not via "$(set +o)": a command substitution drops errexit).
_serialdyn_env_e=+e
_serialdyn_env_u=+u
case $- in *e*) _serialdyn_env_e=-e ;; esac
case $- in *u*) _serialdyn_env_u=-u ;; esac
set +eu
_serialdyn_env_main
_serialdyn_env_rc=$?
set "$_serialdyn_env_e" "$_serialdyn_env_u"
unset -f _serialdyn_env_main
unset _serialdyn_env_e _serialdyn_env_u
return "$_serialdyn_env_rc"
