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
PYTHON=""
PIP_ARGS=()
WHEELHOUSE=""
LOCK=""
VENV_ARGS=()
CERTS=""
ENABLE=1
START=0
SERVICE_USER=fleetmap
CHANGED_UNIT=0
NEW_CONFIGS=()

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
  --from PATH              source checkout or wheel to install (default: this checkout; a
                           checkout is built into a wheel in a temporary directory, so
                           nothing is written into it, and a re-run leaves exactly the new
                           version in the venv)
  --python PYTHON          interpreter for the venv: a system one (needs >= 3.11 with venv;
                           default: python3 on PATH if the service can run it, else
                           /usr/bin/python3). Interpreters in home directories (pyenv,
                           conda, uv) are refused: the unit's ProtectHome=yes hides them.
                           A venv made from another interpreter is made again
  --lock FILE              the locked requirements (exact versions with hashes) to install
                           the dependencies from (default: the checkout's requirements/,
                           robot.txt, runtime.txt without the pi extra, server.txt)
  --wheelhouse DIR         install offline from DIR, made by deploy/wheelhouse.sh (every
                           locked wheel and a fleetmap wheel): no package index is used, and
                           --from defaults to DIR's fleetmap wheel
  --pip-arg ARG            extra argument for pip install (repeatable)
  --system-site-packages   let the venv see the system's Python packages (apt's)
  --certs DIR              install a make-fleet-certs.sh bundle (ca.pem, cert.pem, key.pem)
                           into /etc/fleetmap/tls/robot/ (robot) or tls/server/ (server)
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
            --wheelhouse) WHEELHOUSE="${2:?--wheelhouse needs a directory}"; shift 2 ;;
            --wheelhouse=*) WHEELHOUSE="${1#*=}"; shift ;;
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
    if [ -n "$WHEELHOUSE" ]; then
        [ -d "$WHEELHOUSE" ] || die "--wheelhouse $WHEELHOUSE: no such directory"
        PIP_ARGS+=(--no-index --find-links "$WHEELHOUSE")
        if [ -z "$FROM" ]; then
            FROM="$(find "$WHEELHOUSE" -maxdepth 1 -name 'fleetmap-*.whl' | sort -V | tail -n 1)"
            [ -n "$FROM" ] || die "--wheelhouse $WHEELHOUSE: no fleetmap-*.whl (deploy/wheelhouse.sh --out $WHEELHOUSE makes one)"
        fi
    fi
    [ -n "$FROM" ] || FROM="$SOURCE_DIR"
    [ -e "$FROM" ] || die "--from $FROM: no such file or directory"
    case "$ROOT" in /*) ;; *) ROOT="$(pwd)/$ROOT" ;; esac
    ROOT="${ROOT%/}"
    VENV="$PREFIX/venv"
    # LIVE: this run acts on the running system (users, udev, systemd), not a staging tree;
    # a dry run without --root shows that plan, as any user
    LIVE=0
    if [ -z "$ROOT" ]; then
        if [ "$(id -u)" = 0 ] || [ "$DRY_RUN" = 1 ]; then
            LIVE=1
        else
            die "run as root (sudo $0 ...), or stage with --root DIR, or look with --dry-run"
        fi
    fi
    why="--root $ROOT given: the live steps run when this script runs on the target"
    PENDING="$PREFIX/share/fleetmap/pending"
}

# path /etc/x -> the staged path
at() { printf '%s%s' "$ROOT" "$1"; }

# python_problem PY: why a service could not run a venv made from PY (nothing if it can).
# Sets PYTHON_BASE to the interpreter's real path.
python_problem() {
    local py="$1" where p
    PYTHON_BASE=""
    command -v "$py" >/dev/null || { echo "$py not found (apt-get install python3 python3-venv)"; return; }
    "$py" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null \
        || { echo "$py is $("$py" -V 2>&1); fleetmap needs Python >= 3.11"; return; }
    "$py" -c 'import venv, ensurepip' 2>/dev/null \
        || { echo "$py has no venv/ensurepip module (apt-get install python3-venv)"; return; }
    where="$("$py" -c 'import os, sys
print(os.path.realpath(sys._base_executable))
print(os.path.realpath(sys.base_prefix))')" || { echo "$py does not run"; return; }
    PYTHON_BASE="$(head -n 1 <<<"$where")"
    while read -r p; do
        case "$p" in
            /root/*|/home/*|/run/user/*)
                echo "$py is $PYTHON_BASE, in a home directory: the unit's ProtectHome=yes hides it from the service" ;;
            */.pyenv/*|*/pyenv/*|*conda*|*/miniforge*|*/mambaforge*|*/micromamba/*|*/uv/python/*|*/.local/share/*)
                echo "$py is $PYTHON_BASE, a per-user interpreter (pyenv, conda or uv), not one the service user can rely on" ;;
            *) continue ;;
        esac
        return
    done <<<"$where"
}

# check_python: PYTHON as given (refused if the service could not run it), or the first
# usable system interpreter.
check_python() {
    step "Python for the venv (fleetmap needs >= 3.11, one the service user can run)"
    local problem cand
    if [ -n "$PYTHON" ]; then
        problem="$(python_problem "$PYTHON")"
        [ -z "$problem" ] || die "--python $problem; use a system interpreter, e.g. /usr/bin/python3"
    else
        for cand in python3 /usr/bin/python3 /usr/local/bin/python3 /usr/bin/python3.13 \
                /usr/bin/python3.12 /usr/bin/python3.11; do
            problem="$(python_problem "$cand")"
            if [ -z "$problem" ]; then PYTHON="$cand"; break; fi
            if command -v "$cand" >/dev/null; then say "    not $cand: $problem"; fi
        done
        [ -n "$PYTHON" ] || die "no system Python >= 3.11 with venv found (apt-get install python3 python3-venv), or name one with --python"
    fi
    PYTHON="$(command -v "$PYTHON")"
    PYTHON_BASE="$("$PYTHON" -c 'import os, sys; print(os.path.realpath(sys._base_executable))')"
    say "    $PYTHON: $("$PYTHON" -V 2>&1) ($PYTHON_BASE)"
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
    local v made_from=""
    v="$(at "$VENV")"
    if [ -e "$v/pyvenv.cfg" ]; then
        made_from="$(sed -n 's/^executable *= *//p' "$v/pyvenv.cfg")"
        [ -n "$made_from" ] && made_from="$(realpath -m "$made_from")"
    fi
    if [ -x "$v/bin/python" ] && [ "$made_from" = "$PYTHON_BASE" ]; then
        say "    exists: $VENV ($("$v/bin/python" -V 2>&1), from $made_from)"
        return
    fi
    if [ -e "$v" ]; then
        say "    made again: $VENV was made from ${made_from:-an unknown interpreter}, not $PYTHON_BASE"
        run rm -rf "$v"
    fi
    make_dir "$PREFIX" 0755
    run "$PYTHON" -m venv ${VENV_ARGS[@]+"${VENV_ARGS[@]}"} "$v"
}

pip_install() {  # extras (comma-separated, may be empty; they choose the lock) and the lock
    local lock="${LOCK:-$2}" py wheel tmp=""
    py="$(at "$VENV")/bin/python"
    [ -f "$lock" ] || die "--lock $lock: no such file"
    step "install the locked dependencies into $VENV from $lock"
    run "$py" -m pip install --no-input --require-hashes ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} -r "$lock"
    # the project itself: no dependency resolution (the lock is the truth) and no build
    # isolation (the build backend, setuptools, comes from the lock too, so an offline
    # wheelhouse needs nothing else)
    wheel="$FROM"
    if [ -d "$FROM" ]; then
        step "build a fleetmap wheel from $FROM, in a temporary directory (not in the checkout)"
        if [ "$DRY_RUN" = 1 ]; then
            tmp="/tmp/fleetmap-build.XXXXXX"
        else
            tmp="$(mktemp -d /tmp/fleetmap-build.XXXXXX)"
            # shellcheck disable=SC2064  # expand now: the directory of this run
            trap "rm -rf '$tmp'" EXIT
        fi
        say "    copy of $FROM in $tmp/src (without .git, .venv, build/, *.egg-info)"
        if [ "$DRY_RUN" = 0 ]; then
            mkdir -p "$tmp/src"
            tar -C "$FROM" --exclude=./.git --exclude=./.venv --exclude=./build \
                --exclude=./dist --exclude='*.egg-info' --exclude=__pycache__ -cf - . \
                | tar -C "$tmp/src" -xf -
        fi
        run "$py" -m pip wheel --no-input --no-deps --no-build-isolation \
            ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} -w "$tmp/dist" "$tmp/src"
        if [ "$DRY_RUN" = 1 ]; then
            wheel="$tmp/dist/fleetmap-VERSION-py3-none-any.whl"
        else
            wheel="$(find "$tmp/dist" -name 'fleetmap-*.whl' | head -n 1)"
            [ -n "$wheel" ] || die "pip wheel made no fleetmap wheel in $tmp/dist"
        fi
    fi
    # --force-reinstall: the installed fleetmap is removed first (its files, by its RECORD),
    # also when the version number did not change, so nothing of an older build lingers
    step "install fleetmap into $VENV from $(basename "$wheel")${1:+ (extras from the lock: $1)}"
    run "$py" -m pip install --no-input --no-deps --force-reinstall \
        ${PIP_ARGS[@]+"${PIP_ARGS[@]}"} "$wheel"
    if [ -n "$tmp" ] && [ "$DRY_RUN" = 0 ]; then
        rm -rf "$tmp"
        trap - EXIT
    fi
}

# verify_venv COMMAND: run the venv's COMMAND --version as the service user, as the unit
# will (it imports every module the daemon needs); a failure stops before the unit is enabled.
verify_venv() {
    local cmd="$VENV/bin/$1" out
    step "the service user runs the venv: $cmd --version as $SERVICE_USER"
    if [ "$LIVE" = 0 ]; then
        skip "run $cmd as $SERVICE_USER ($why)"
        return
    fi
    if [ "$DRY_RUN" = 1 ]; then
        run runuser -u "$SERVICE_USER" -- "$cmd" --version
        return
    fi
    printf '    $ %s\n' "$(quoted runuser -u "$SERVICE_USER" -- "$cmd" --version)"
    if out="$(cd / && runuser -u "$SERVICE_USER" -- "$cmd" --version 2>&1)"; then
        say "    ok: $out"
    else
        printf '%s\n' "$out" | sed 's/^/    | /' >&2
        echo "$PROG: $SERVICE_USER cannot run $cmd (above); the unit is not enabled." \
            "Its interpreter, $PYTHON_BASE, and the venv must be readable by $SERVICE_USER" \
            "outside /root and /home: re-run with --python /usr/bin/python3" >&2
        exit 1
    fi
}

# --- steps a machine may not be able to do (no udev, no systemd: a container, a chroot
# for an SD image, a staged --root): each is skipped with the reason, noted in $PENDING,
# and retried by every later run until it succeeds.

pending_has() { [ -f "$(at "$PENDING")" ] && grep -qxF "$1" "$(at "$PENDING")"; }
pending_set() {  # NAME 0|1
    local f
    f="$(at "$PENDING")"
    [ "$DRY_RUN" = 0 ] || return 0
    if [ "$2" = 1 ]; then
        pending_has "$1" && return 0
        mkdir -p "$(dirname "$f")"
        printf '%s\n' "$1" >>"$f"
    elif [ -f "$f" ]; then
        grep -vxF "$1" "$f" >"$f.tmp" || true
        if [ -s "$f.tmp" ]; then mv "$f.tmp" "$f"; else rm -f "$f.tmp" "$f"; fi
    fi
}

# later NAME WHY: say NAME is skipped and why; the next run retries it.
later() {
    if [ "$DRY_RUN" = 1 ]; then
        skip "$1 ($2); a real run notes it in $PENDING and the next run retries it"
    else
        skip "$1 ($2); noted in $PENDING, the next run retries it"
        pending_set "$1" 1
    fi
}

# try NAME COMMAND...: run COMMAND; a failure is reported, noted and retried next run.
try() {
    local name="$1"; shift
    if run "$@"; then
        pending_set "$name" 0
    else
        say "    FAILED (exit $?): $(quoted "$@"); noted in $PENDING, the next run retries it"
        pending_set "$name" 1
    fi
}

no_udev() {  # prints why udev cannot be reloaded here (nothing if it can)
    if [ "$LIVE" = 0 ]; then echo "$why"
    elif ! command -v udevadm >/dev/null; then echo "udevadm not found: no udev on this system (a container?)"
    fi
}

no_systemd() {  # prints why systemctl cannot act here (nothing if it can)
    if [ "$LIVE" = 0 ]; then echo "$why"
    elif ! command -v systemctl >/dev/null; then echo "systemctl not found: no systemd on this system (a container?)"
    fi
}

systemd_down() {  # prints why systemd is not running (nothing if it is)
    [ -d /run/systemd/system ] \
        || echo "systemd is not running here (a container or a chroot); it loads the unit when it boots"
}

# reload_udev CHANGED: reload the rules when CHANGED=1 or an earlier reload did not happen
reload_udev() {
    local reason
    if [ "$1" = 0 ] && pending_has udev-reload; then
        say "    retrying the udev reload an earlier run could not do"
    fi
    [ "$1" = 1 ] || pending_has udev-reload || return 0
    reason="$(no_udev)"
    if [ -n "$reason" ]; then
        later udev-reload "$reason"
    else
        try udev-reload udevadm control --reload
        pending_has udev-reload \
            || try udev-reload udevadm trigger --subsystem-match=tty --action=add
    fi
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
    if [ -e "$d.new" ]; then
        if cmp -s "$d" "$d.new"; then
            say "    resolved: $dest is $dest.new now"
            run rm -f "$d.new"
        else
            NEW_CONFIGS+=("$dest")
        fi
    fi
}

# report_new_configs: every run ends with the *.new files still waiting, until resolved.
report_new_configs() {
    [ "${#NEW_CONFIGS[@]}" -gt 0 ] || return 0
    local f
    say "ATTENTION: a newer shipped version waits beside your edited configuration:"
    for f in "${NEW_CONFIGS[@]}"; do
        say "  - $f.new (diff $f $f.new; merge what you want, then delete $f.new)"
    done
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
    make_dir "/etc/fleetmap/tls/$kind" 0750 "$SERVICE_USER"
}

# check_certs: a --certs bundle is complete (checked before anything is installed).
check_certs() {
    [ -n "$CERTS" ] || return 0
    local f
    for f in ca.pem cert.pem key.pem; do
        [ -f "$CERTS/$f" ] || die "--certs $CERTS: no $f (expected a make-fleet-certs.sh bundle)"
    done
}

install_certs() {  # robot|server
    [ -n "$CERTS" ] || return 0
    local dir="/etc/fleetmap/tls/$1"
    step "certificates from $CERTS into $dir"
    run install -m 0644 "$CERTS/ca.pem" "$(at "$dir/ca.pem")"
    run install -m 0644 "$CERTS/cert.pem" "$(at "$dir/cert.pem")"
    run install -m 0640 "$CERTS/key.pem" "$(at "$dir/key.pem")"
    [ "$LIVE" = 0 ] || run chgrp "$SERVICE_USER" "$(at "$dir/key.pem")"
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
    local name="$1" tmp reason
    step "systemd unit $name (deploy/systemd/$name with ExecStart under $VENV)"
    tmp="$(mktemp -d)"
    sed "s#/opt/fleetmap/venv/#$VENV/#g" "$DEPLOY_DIR/systemd/$name" >"$tmp/$name"
    if install_file "$tmp/$name" "/etc/systemd/system/$name" 0644; then CHANGED_UNIT=1; fi
    rm -rf "$tmp"
    reason="$(no_systemd)"
    if [ -n "$reason" ]; then
        if [ "$CHANGED_UNIT" = 1 ] || pending_has daemon-reload; then
            later daemon-reload "$reason"
        fi
        if [ "$ENABLE" = 1 ]; then later "enable $name" "$reason"; fi
        [ "$START" = 0 ] || skip "systemctl restart $name ($reason)"
        return
    fi
    if [ "$CHANGED_UNIT" = 1 ] || pending_has daemon-reload; then
        [ "$CHANGED_UNIT" = 1 ] || say "    retrying the daemon-reload an earlier run could not do"
        reason="$(systemd_down)"
        if [ -n "$reason" ]; then later daemon-reload "$reason"; else try daemon-reload systemctl daemon-reload; fi
    fi
    if [ "$ENABLE" = 1 ]; then
        if systemctl is-enabled --quiet "$name" 2>/dev/null; then
            say "    already enabled: $name"
            pending_set "enable $name" 0
        else
            # works without a running systemd too (it only makes the symlinks)
            try "enable $name" systemctl enable "$name"
        fi
    else
        say "    not enabled (--no-enable)"
    fi
    if [ "$START" = 1 ]; then
        reason="$(systemd_down)"
        if [ -n "$reason" ]; then skip "systemctl restart $name ($reason)"; else run systemctl restart "$name"; fi
    fi
}

# report_pending: what is still to do on this machine (retried by the next run).
report_pending() {
    local f
    f="$(at "$PENDING")"
    [ "$DRY_RUN" = 0 ] && [ -s "$f" ] || return 0
    say "NOT DONE here (skipped or failed above; re-run this script where it can be done):"
    sed 's/^/  - /' "$f"
}

header() {
    say "$PROG: fleetmap $1 install"
    local dry=""
    [ "$DRY_RUN" = 0 ] || dry=", DRY RUN: nothing is changed"
    say "    prefix $PREFIX, root ${ROOT:-/}, from $FROM$dry"
}
