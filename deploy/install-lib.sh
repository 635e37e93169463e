# shellcheck shell=bash
# install-lib.sh: what install-robot.sh and install-server.sh share. Sourced, not run.
#
# Every change goes through `run` (prints the command; with --dry-run only prints it) or one
# of the helpers below, so a dry run lists every action. Paths under $ROOT (--root) are
# staged: `$ROOT/etc/...` instead of `/etc/...`; then the steps that act on the live system
# (useradd, usermod, udevadm, systemctl, chown to the service user) are skipped and say so.

DEPLOY_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SOURCE_DIR="$(dirname "$DEPLOY_DIR")"

PREFIX=/opt/fleetmap
ROOT=/
DRY_RUN=0
FROM=""
PYTHON=python3
PIP_ARGS=()
LOCK=""
VENV_ARGS=()
CERTS=""
ENABLE=1
START=0
SERVICE_USER=fleetmap
CHANGED_UNIT=0

die() { echo "$PROG: $*" >&2; exit 2; }
say() { printf '%s\n' "$*"; }
step() { printf '==> %s\n' "$*"; }
skip() { printf '    skipped: %s\n' "$*"; }
quoted() {
    local out="" a
    for a in "$@"; do out+="$(printf '%q' "$a") "; done
    printf '%s' "${out% }"
}

run() {
    if [ "$DRY_RUN" = 1 ]; then
        printf '    would run: %s\n' "$(quoted "$@")"
    else
        printf '    $ %s\n' "$(quoted "$@")"
        "$@"
    fi
}

common_usage() {
    cat <<'USAGE'
Options:
  --prefix DIR             install root of the venv (default /opt/fleetmap; venv in DIR/venv)
  --root DIR               install into DIR as if it were / (staging, tests); skips
                           useradd/usermod/udevadm/systemctl, which act on this system.
                           A venv is not relocatable: a staged one runs where it was made
  --dry-run                print every action without doing any of them
  --from PATH              source checkout or wheel to install (default: this checkout)
  --python PYTHON          interpreter for the venv (default python3; needs >= 3.11)
  --lock FILE              the locked requirements (exact versions with hashes) to install
                           the dependencies from (default: the checkout's requirements/,
                           robot.txt, runtime.txt without the pi extra, server.txt)
  --pip-arg ARG            extra argument for pip install (repeatable), e.g. offline from a
                           wheelhouse made by deploy/wheelhouse.sh:
                           --pip-arg=--no-index --pip-arg=--find-links=/media/usb/wheels
  --system-site-packages   let the venv see the system's Python packages (apt's)
  --certs DIR              install a make-fleet-certs.sh bundle (ca.pem, cert.pem, key.pem)
                           into /etc/fleetmap/tls/
  --no-enable              install the unit but do not enable it
  --start                  (re)start the unit at the end
  -h, --help               this help
USAGE
}

# parse_common "$@": consumes the shared options; leaves the rest in REST.
parse_common() {
    REST=()
    while [ $# -gt 0 ]; do
        case "$1" in
            --prefix) PREFIX="${2:?--prefix needs a directory}"; shift 2 ;;
            --prefix=*) PREFIX="${1#*=}"; shift ;;
            --root) ROOT="${2:?--root needs a directory}"; shift 2 ;;
            --root=*) ROOT="${1#*=}"; shift ;;
            --dry-run) DRY_RUN=1; shift ;;
            --from) FROM="${2:?--from needs a path}"; shift 2 ;;
            --from=*) FROM="${1#*=}"; shift ;;
            --python) PYTHON="${2:?--python needs an interpreter}"; shift 2 ;;
            --python=*) PYTHON="${1#*=}"; shift ;;
            --lock) LOCK="${2:?--lock needs a file}"; shift 2 ;;
            --lock=*) LOCK="${1#*=}"; shift ;;
            --pip-arg) PIP_ARGS+=("${2:?--pip-arg needs a value}"); shift 2 ;;
            --pip-arg=*) PIP_ARGS+=("${1#*=}"); shift ;;
            --system-site-packages) VENV_ARGS+=(--system-site-packages); shift ;;
            --certs) CERTS="${2:?--certs needs a directory}"; shift 2 ;;
            --certs=*) CERTS="${1#*=}"; shift ;;
            --no-enable) ENABLE=0; shift ;;
            --start) START=1; shift ;;
            *) REST+=("$1"); shift ;;
        esac
    done
    case "$PREFIX" in /*) ;; *) die "--prefix must be an absolute path, got '$PREFIX'" ;; esac
    [ -n "$FROM" ] || FROM="$SOURCE_DIR"
    [ -e "$FROM" ] || die "--from $FROM: no such file or directory"
    case "$ROOT" in /*) ;; *) ROOT="$(pwd)/$ROOT" ;; esac
    ROOT="${ROOT%/}"
    VENV="$PREFIX/venv"
    # LIVE: this run changes the running system (users, udev, systemd), not a staging tree
    LIVE=0
    if [ -z "$ROOT" ]; then
        if [ "$(id -u)" = 0 ]; then
            LIVE=1
        elif [ "$DRY_RUN" = 0 ]; then
            die "run as root (sudo $0 ...), or stage with --root DIR, or look with --dry-run"
        fi
    fi
    if [ "$LIVE" = 0 ]; then
        why="--root $ROOT given"
        [ -n "$ROOT" ] || why="not running as root"
    fi
}

# path /etc/x -> the staged path
at() { printf '%s%s' "$ROOT" "$1"; }

check_python() {
    step "check $PYTHON (fleetmap needs Python >= 3.11)"
    command -v "$PYTHON" >/dev/null \
        || die "$PYTHON not found (apt-get install python3 python3-venv)"
    "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
        || die "$PYTHON is $("$PYTHON" -V 2>&1); fleetmap needs Python >= 3.11"
    "$PYTHON" -c 'import venv, ensurepip' 2>/dev/null \
        || die "$PYTHON has no venv/ensurepip module (apt-get install python3-venv)"
    say "    $("$PYTHON" -V 2>&1)"
}

ensure_user() {  # "group group ..." (may be empty)
    local groups
    read -r -a groups <<<"$1"
    step "system user $SERVICE_USER${1:+ (groups: $1)}"
    if [ "$LIVE" = 0 ]; then
        skip "create system user $SERVICE_USER and add it to ${1:-no extra group} ($why)"
        return
    fi
    if getent passwd "$SERVICE_USER" >/dev/null; then
        say "    exists: $(id "$SERVICE_USER")"
    else
        run useradd --system --user-group --home-dir /var/lib/fleetmap --no-create-home \
            --shell /usr/sbin/nologin --comment "fleetmap daemons" "$SERVICE_USER"
    fi
    local g
    for g in ${groups[@]+"${groups[@]}"}; do
        if ! getent group "$g" >/dev/null; then
            say "    note: group $g does not exist on this system; not added"
        elif id -nG "$SERVICE_USER" 2>/dev/null | tr ' ' '\n' | grep -qx "$g"; then
            say "    already in group $g"
        else
            run usermod -aG "$g" "$SERVICE_USER"
        fi
    done
}

# make_dir PATH MODE [GROUP]: a directory, group-owned by GROUP on a live system.
make_dir() {
    local dir="$1" mode="$2" group="${3:-}"
    if [ -d "$(at "$dir")" ]; then
        say "    exists: $dir"
    else
        run install -d -m "$mode" "$(at "$dir")"
    fi
    if [ -n "$group" ] && [ "$LIVE" = 1 ]; then
        run chgrp "$group" "$(at "$dir")"
        run chmod "$mode" "$(at "$dir")"
    fi
}

ensure_venv() {
    step "venv $VENV"
    if [ -x "$(at "$VENV")/bin/python" ]; then
        say "    exists: $VENV ($("$(at "$VENV")/bin/python" -V 2>&1))"
    else
        make_dir "$PREFIX" 0755
        run "$PYTHON" -m venv ${VENV_ARGS[@]+"${VENV_ARGS[@]}"} "$(at "$VENV")"
    fi
}

pip_install() {  # extras (comma-separated, may be empty) and the default lock file
    local spec="$FROM" lock="${LOCK:-$2}"
    [ -z "$1" ] || spec="${FROM}[$1]"
    [ -f "$lock" ] || die "--lock $lock: no such file"
    step "install the locked dependencies into $VENV from $lock"
    run "$(at "$VENV")/bin/python" -m pip install --no-input --require-hashes \
        ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} -r "$lock"
    # the project itself: no dependency resolution (the lock is the truth) and no build
    # isolation (the build backend, setuptools, comes from the lock too, so an offline
    # wheelhouse needs nothing else)
    step "install fleetmap into $VENV from $FROM${1:+ (extras: $1)}"
    run "$(at "$VENV")/bin/python" -m pip install --upgrade --no-input --no-deps \
        --no-build-isolation ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} "$spec"
}

# install_config SRC DEST MODE [GROUP]: a configuration file the administrator edits.
# Never overwrites local changes: the shipped version is remembered under
# $PREFIX/share/fleetmap/shipped/, and when it changes while the installed file has local
# changes, the new version is written next to it as DEST.new.
install_config() {
    local src="$1" dest="$2" mode="$3" group="${4:-}"
    local shipped
    shipped="$PREFIX/share/fleetmap/shipped${dest}"
    local d s
    d="$(at "$dest")" s="$(at "$shipped")"
    if [ ! -e "$d" ]; then
        run install -D -m "$mode" "$src" "$d"
        [ -z "$group" ] || [ "$LIVE" = 0 ] || run chgrp "$group" "$d"
    elif cmp -s "$src" "$d"; then
        say "    unchanged: $dest"
    elif [ -e "$s" ] && cmp -s "$src" "$s"; then
        say "    kept: $dest (local changes; the shipped version did not change)"
    elif [ -e "$s" ] && cmp -s "$d" "$s"; then
        say "    updating: $dest (no local changes)"
        run install -m "$mode" "$src" "$d"
    else
        say "    kept: $dest (local changes); the new shipped version is $dest.new"
        run install -m "$mode" "$src" "$d.new"
        [ -z "$group" ] || [ "$LIVE" = 0 ] || run chgrp "$group" "$d.new"
    fi
    if [ ! -e "$s" ] || ! cmp -s "$src" "$s"; then
        run install -D -m 0644 "$src" "$s"
    fi
}

# install_file SRC DEST MODE: a file fleetmap owns (udev rule, unit); replaced when it differs.
install_file() {
    local src="$1" dest="$2" mode="$3"
    if [ -e "$(at "$dest")" ] && cmp -s "$src" "$(at "$dest")"; then
        say "    unchanged: $dest"
        return 1
    fi
    run install -D -m "$mode" "$src" "$(at "$dest")"
}

# install_configs robot|server JSON5...: the example TOML configs of deploy/config (a server
# gets server*.toml, a robot every other *.toml: robot.toml, sim.toml, ...), then the named
# zenoh configs.
install_configs() {
    local kind="$1"; shift
    step "configuration in /etc/fleetmap (never overwrites local changes)"
    make_dir /etc/fleetmap 0755
    local f name found=0
    for f in "$DEPLOY_DIR"/config/*.toml; do
        [ -e "$f" ] || continue
        name="$(basename "$f")"
        case "$kind:$name" in server:server*|robot:*) ;; *) continue ;; esac
        case "$kind:$name" in robot:server*) continue ;; esac
        found=1
        install_config "$f" "/etc/fleetmap/$name" 0640 "$SERVICE_USER"
    done
    [ "$found" = 1 ] \
        || say "    note: deploy/config has no $kind config yet; write /etc/fleetmap/$kind.toml"
    make_dir /etc/fleetmap/zenoh 0750 "$SERVICE_USER"
    for f in "$@"; do
        install_config "$DEPLOY_DIR/zenoh/$f" "/etc/fleetmap/zenoh/$f" 0640 "$SERVICE_USER"
    done
    make_dir /etc/fleetmap/tls 0750 "$SERVICE_USER"
}

install_certs() {
    [ -n "$CERTS" ] || return 0
    step "certificates from $CERTS into /etc/fleetmap/tls"
    local f
    for f in ca.pem cert.pem key.pem; do
        [ -f "$CERTS/$f" ] || die "--certs $CERTS: no $f (expected a make-fleet-certs.sh bundle)"
    done
    run install -m 0644 "$CERTS/ca.pem" "$(at /etc/fleetmap/tls/ca.pem)"
    run install -m 0644 "$CERTS/cert.pem" "$(at /etc/fleetmap/tls/cert.pem)"
    run install -m 0640 "$CERTS/key.pem" "$(at /etc/fleetmap/tls/key.pem)"
    [ "$LIVE" = 0 ] || run chgrp "$SERVICE_USER" "$(at /etc/fleetmap/tls/key.pem)"
}

# secrets_readable FILE...: existing secrets become root:fleetmap 0640 (readable by the daemon).
secrets_readable() {
    local f
    for f in "$@"; do
        [ -e "$(at "$f")" ] || continue
        if [ "$LIVE" = 1 ]; then
            run chgrp "$SERVICE_USER" "$(at "$f")"
            run chmod 0640 "$(at "$f")"
        else
            skip "chgrp $SERVICE_USER $f ($why)"
        fi
    done
}

install_unit() {  # name
    local name="$1" tmp
    step "systemd unit $name (deploy/systemd/$name with ExecStart under $VENV)"
    tmp="$(mktemp -d)"
    sed "s#/opt/fleetmap/venv/#$VENV/#g" "$DEPLOY_DIR/systemd/$name" >"$tmp/$name"
    if install_file "$tmp/$name" "/etc/systemd/system/$name" 0644; then CHANGED_UNIT=1; fi
    rm -rf "$tmp"
    if [ "$LIVE" = 0 ]; then
        skip "systemctl daemon-reload; systemctl enable $name ($why)"
        return
    fi
    [ "$CHANGED_UNIT" = 0 ] || run systemctl daemon-reload
    if [ "$ENABLE" = 1 ]; then
        if systemctl is-enabled --quiet "$name" 2>/dev/null; then
            say "    already enabled: $name"
        else
            run systemctl enable "$name"
        fi
    else
        say "    not enabled (--no-enable)"
    fi
    if [ "$START" = 1 ]; then
        run systemctl restart "$name"
    fi
}

header() {
    say "$PROG: fleetmap $1 install"
    local dry=""
    [ "$DRY_RUN" = 0 ] || dry=", DRY RUN: nothing is changed"
    say "    prefix $PREFIX, root ${ROOT:-/}, from $FROM$dry"
}
