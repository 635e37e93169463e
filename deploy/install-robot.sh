#!/usr/bin/env bash
# install-robot.sh: install fleetmap's robot agent on a robot (Raspberry Pi OS, Debian, Ubuntu).
#
#   sudo deploy/install-robot.sh                       # from a checkout on the robot
#   sudo deploy/install-robot.sh --certs fleet-certs/r1 --start
#   deploy/install-robot.sh --dry-run                  # what it would do, as any user
#
# Does, each step only when needed (safe to re-run; re-running upgrades fleetmap):
#   1. checks Python >= 3.11 with venv;
#   2. creates the system user fleetmap, in the dialout (lidar) and gpio (motors) groups;
#   3. creates the venv /opt/fleetmap/venv (--prefix), installs the locked dependencies
#      (requirements/robot.txt, exact versions and hashes) and fleetmap[pi] into it;
#   4. copies deploy/config/*.toml (all but server*.toml) and the robot zenoh configs into
#      /etc/fleetmap, never overwriting local changes (a changed shipped version lands as
#      FILE.new);
#   5. installs the RPLIDAR udev rule (/dev/rplidar) and reloads udev;
#   6. installs robot-agent.service, enables it (and starts it with --start).
set -euo pipefail
PROG=install-robot.sh
# shellcheck source=deploy/install-lib.sh
. "$(dirname "${BASH_SOURCE[0]}")/install-lib.sh"

EXTRAS=pi
usage() {
    awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
    common_usage
    cat <<'USAGE'
  --extras LIST            pip extras to install (default: pi = lgpio for the motors;
                           '' for none, e.g. on a simulated robot)
USAGE
}

parse_common "$@"
set -- ${REST[@]+"${REST[@]}"}
while [ $# -gt 0 ]; do
    case "$1" in
        --extras) EXTRAS="${2?--extras needs a value}"; shift 2 ;;
        --extras=*) EXTRAS="${1#*=}"; shift ;;
        -h|--help) usage; exit 0 ;;
        *) usage >&2; die "unknown argument: $1" ;;
    esac
done

header robot
check_python
ensure_user "dialout gpio"
ensure_venv
case ",$EXTRAS," in
    *,pi,*) ROBOT_LOCK="$SOURCE_DIR/requirements/robot.txt" ;;
    *) ROBOT_LOCK="$SOURCE_DIR/requirements/runtime.txt" ;;
esac
pip_install "$EXTRAS" "$ROBOT_LOCK"
install_configs robot robot-lan.json5 robot-tls.json5
install_certs

step "udev rule: RPLIDAR (CP210x 10c4:ea60) -> /dev/rplidar"
if install_file "$DEPLOY_DIR/udev/99-rplidar.rules" /etc/udev/rules.d/99-rplidar.rules 0644; then
    if [ "$LIVE" = 1 ]; then
        run udevadm control --reload
        run udevadm trigger --subsystem-match=tty --action=add
    else
        skip "udevadm control --reload; udevadm trigger ($why)"
    fi
fi

install_unit robot-agent.service

say "done. Next:"
say "  - edit /etc/fleetmap/robot.toml: robot id, lidar port /dev/rplidar, motor pins, [zenoh]"
say "    (config_file /etc/fleetmap/zenoh/robot-tls.json5 or robot-lan.json5, connect address)"
say "  - TLS: the robot's bundle from make-fleet-certs.sh in /etc/fleetmap/tls (--certs DIR)"
say "  - sudo systemctl start robot-agent; journalctl -u robot-agent -f"
