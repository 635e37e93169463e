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
#   3. creates the venv /opt/fleetmap/venv (--prefix) from a system Python (again when it
#      was made from another one), installs the locked dependencies (requirements/robot.txt,
#      exact versions and hashes) and a fleetmap wheel built outside the checkout, then
#      runs robot-agent --version as the service user;
#   4. copies deploy/config/*.toml (all but server*.toml) and the robot zenoh configs into
#      /etc/fleetmap, never overwriting local changes (a changed shipped version lands as
#      FILE.new);
#   5. installs the RPLIDAR udev rule (/dev/rplidar) and reloads udev;
#   6. installs robot-agent.service, enables it (and starts it with --start).
# Without udev or systemd (a container, a chroot for an SD image) those steps are skipped
# with the reason, the rest completes, and the next run (on the robot) does them.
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
check_certs
ensure_user "dialout gpio"
ensure_venv
case ",$EXTRAS," in
    *,pi,*) ROBOT_LOCK="$SOURCE_DIR/requirements/robot.txt" ;;
    *) ROBOT_LOCK="$SOURCE_DIR/requirements/runtime.txt" ;;
esac
pip_install "$EXTRAS" "$ROBOT_LOCK"
verify_venv robot-agent
install_configs robot robot-lan.json5 robot-tls.json5
install_certs robot

step "udev rule: RPLIDAR (CP210x 10c4:ea60) -> /dev/rplidar"
RULE_CHANGED=0
if install_file "$DEPLOY_DIR/udev/99-rplidar.rules" /etc/udev/rules.d/99-rplidar.rules 0644; then
    RULE_CHANGED=1
fi
reload_udev "$RULE_CHANGED"

install_unit robot-agent.service
report_pending
report_new_configs

say "done. Next:"
say "  - edit /etc/fleetmap/robot.toml (robot-agent refuses it until [lidar] driver and"
say "    [motors] backend are set): [robot] id, [lidar] driver = \"rplidar\", [motors]"
say "    backend = \"gpio\" and the pins, [zenoh] config_file /etc/fleetmap/zenoh/robot-tls.json5"
say "    (or robot-lan.json5); a simulated robot: /etc/fleetmap/sim.toml shows how"
say "  - TLS: the robot's bundle from make-fleet-certs.sh in /etc/fleetmap/tls/robot (--certs DIR)"
say "  - sudo systemctl start robot-agent; journalctl -u robot-agent -f"
