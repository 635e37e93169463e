#!/usr/bin/env bash
# install-server.sh: install fleetmap's merge server (the fleet's zenoh router) on a laptop
# or server (Debian, Ubuntu, Raspberry Pi OS).
#
#   sudo deploy/install-server.sh                      # from a checkout on the server
#   sudo deploy/install-server.sh --certs fleet-certs/merge-server --start
#   deploy/install-server.sh --dry-run                 # what it would do, as any user
#
# Does, each step only when needed (safe to re-run; re-running upgrades fleetmap):
#   1. checks Python >= 3.11 with venv;
#   2. creates the system user fleetmap;
#   3. creates the venv /opt/fleetmap/venv (--prefix) from a system Python (again when it
#      was made from another one), installs the locked dependencies (requirements/server.txt,
#      exact versions and hashes) and a fleetmap wheel built outside the checkout, then
#      runs merge-server --version as the service user;
#   4. copies deploy/config/server*.toml and the router, operator and viewer zenoh configs
#      into /etc/fleetmap, never overwriting local changes (a changed shipped version lands
#      as FILE.new); the router's users.txt and TLS key are made readable by fleetmap only;
#   5. installs merge-server.service, enables it (and starts it with --start);
#   6. with --with-view: also the browser view (fleetmap[view]) and fleetmap-view.service,
#      with a steering token in /etc/fleetmap/view-token (made once, readable by fleetmap).
# Without systemd (a container, a chroot) the unit steps are skipped with the reason, the
# rest completes, and the next run does them.
#
# Options of this script:
#   --with-view              also install `fleetmap view` as a service (see step 6)
set -euo pipefail
PROG=install-server.sh
# shellcheck source=deploy/install-lib.sh
. "$(dirname "${BASH_SOURCE[0]}")/install-lib.sh"

usage() {
    awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
    common_usage
}

parse_common "$@"
WITH_VIEW=0
for arg in ${REST[@]+"${REST[@]}"}; do
    case "$arg" in
        -h|--help) usage; exit 0 ;;
        --with-view) WITH_VIEW=1 ;;
        *) usage >&2; die "unknown argument: $arg" ;;
    esac
done

header server
check_python
check_certs
ensure_user ""
ensure_venv
if [ "$WITH_VIEW" = 1 ]; then extras=view; else extras=""; fi
pip_install "$extras" "$SOURCE_DIR/requirements/server.txt"
verify_venv merge-server
install_configs server router-lan.json5 router-tls.json5 \
    operator-lan.json5 operator-tls.json5 viewer-lan.json5 viewer-tls.json5
install_certs server
step "secrets readable by $SERVICE_USER only"
secrets_readable /etc/fleetmap/zenoh/users.txt /etc/fleetmap/tls/server/key.pem

install_unit merge-server.service

if [ "$WITH_VIEW" = 1 ]; then
    step "steering token of the view: /etc/fleetmap/view-token"
    if [ -e "$(at /etc/fleetmap/view-token)" ]; then
        say "    exists: /etc/fleetmap/view-token (kept)"
    else
        run sh -c "umask 077; od -An -N18 -tx1 /dev/urandom | tr -d ' \\n' > '$(at /etc/fleetmap/view-token)'"
    fi
    secrets_readable /etc/fleetmap/view-token
    install_unit fleetmap-view.service
fi

report_pending
report_new_configs

say "done. Next:"
say "  - access control for your fleet (robot ids), in the router config you use:"
say "      $VENV/bin/fleetmap acl --auth tls --robots r1,r2 \\"
say "          --config /etc/fleetmap/zenoh/router-tls.json5"
say "    or, on a trusted LAN without TLS (also creates the users' passwords):"
say "      $VENV/bin/fleetmap acl --auth usrpwd --robots r1,r2 \\"
say "          --config /etc/fleetmap/zenoh/router-lan.json5 --users /etc/fleetmap/zenoh/users.txt"
say "    and re-run this script so users.txt is readable by the service"
say "  - edit /etc/fleetmap/server.toml ([zenoh] config_file = one of the router configs)"
say "  - sudo systemctl start merge-server; journalctl -u merge-server -f"
if [ "$WITH_VIEW" = 1 ]; then
    say "  - the browser view: sudo systemctl start fleetmap-view; the address to open (with"
    say "    the steering token) is in: journalctl -u fleetmap-view"
else
    say "  - optional, the fleet live in a browser: re-run with --with-view (fleetmap-view.service)"
fi
