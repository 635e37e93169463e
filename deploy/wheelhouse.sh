#!/usr/bin/env bash
# wheelhouse.sh: every wheel a robot needs, for the robot's platform, from the lock.
#
#   deploy/wheelhouse.sh --out DIR [--python-version 3.11] [--platform aarch64|x86_64]
#                        [--lock requirements/robot.txt] [--check]
#
# Downloads, with their locked hashes, the binary wheels of every package in the lock for that
# platform and Python (Raspberry Pi OS bookworm: aarch64, Python 3.11), plus a wheel of fleetmap
# itself, so that a robot without Internet installs with
#   sudo deploy/install-robot.sh --wheelhouse DIR      (no package index: pip --no-index)
# --check only reports, package by package, which locked packages have no such wheel (each one
# is tried on its own, so one missing wheel does not hide the others); exit 1 if any.
set -euo pipefail
PROG=wheelhouse.sh
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SOURCE_DIR="$(dirname "$HERE")"
OUT=""
PYVER=3.11
ARCH=aarch64
LOCK="$SOURCE_DIR/requirements/robot.txt"
CHECK=0
PYTHON=${PYTHON:-python3}
while [ $# -gt 0 ]; do
    case "$1" in
        --out) OUT="${2:?--out needs a directory}"; shift 2 ;;
        --python-version) PYVER="${2:?--python-version needs e.g. 3.11}"; shift 2 ;;
        --platform) ARCH="${2:?--platform needs aarch64 or x86_64}"; shift 2 ;;
        --lock) LOCK="${2:?--lock needs a file}"; shift 2 ;;
        --check) CHECK=1; shift ;;
        -h|--help) sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "$PROG: unknown option $1" >&2; exit 2 ;;
    esac
done
[ -f "$LOCK" ] || { echo "$PROG: --lock $LOCK: no such file" >&2; exit 2; }
case "$ARCH" in aarch64|x86_64) ;; *) echo "$PROG: --platform must be aarch64 or x86_64" >&2; exit 2 ;; esac
if [ "$CHECK" = 0 ] && [ -z "$OUT" ]; then echo "$PROG: --out DIR is required" >&2; exit 2; fi
# pip does not widen an explicit --platform to older manylinux levels: list them (glibc 2.36 is
# bookworm's)
PLATFORMS=()
for tag in manylinux_2_36 manylinux_2_35 manylinux_2_34 manylinux_2_31 manylinux_2_28 \
           manylinux_2_27 manylinux_2_24 manylinux_2_17 manylinux2014 linux; do
    PLATFORMS+=(--platform "${tag}_${ARCH}")
done
ABI="cp${PYVER/./}"
PIP=("$PYTHON" -m pip download --quiet --no-deps --only-binary=:all: "${PLATFORMS[@]}"
     --python-version "$PYVER" --implementation cp --abi "$ABI" --abi abi3 --abi none)

# the lock's requirement blocks (name==version ; marker \ --hash ...), one per package, with
# the markers evaluated for the target Python and platform
blocks() {
    "$PYTHON" - "$LOCK" "$PYVER" "$ARCH" <<'PY'
import re, sys
lock, pyver, arch = sys.argv[1:]
text = open(lock).read().replace("\\\n", " ")
env = {"python_full_version": pyver + ".0", "python_version": pyver, "sys_platform": "linux",
       "platform_machine": arch, "platform_python_implementation": "CPython",
       "implementation_name": "cpython", "os_name": "posix", "platform_system": "Linux"}
def holds(marker: str) -> bool:
    expr = marker
    for key, value in env.items():
        expr = expr.replace(key, repr(value))
    expr = re.sub(r"'([^']*)' (<|<=|>|>=) '([^']*)'",
                  lambda m: f"{tuple(map(int, m[1].split('.')))} {m[2]} {tuple(map(int, m[3].split('.')))}"
                  if m[1][0].isdigit() else m[0], expr)
    return bool(eval(expr, {"__builtins__": {}}))
for line in text.splitlines():
    line = line.strip()
    if not line or line.startswith("#"):
        continue
    req, _, rest = line.partition(" --hash")
    rest = "--hash" + rest if rest else ""
    spec, _, marker = req.partition(";")
    if marker.strip() and not holds(marker.strip()):
        continue
    print(spec.strip() + " " + rest)
PY
}

missing=()
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
dest="${OUT:-$tmp/wheels}"
mkdir -p "$dest"
while read -r spec hashes; do
    printf '%s %s\n' "$spec" "$hashes" >"$tmp/one.txt"
    if "${PIP[@]}" --require-hashes -r "$tmp/one.txt" -d "$dest" 2>"$tmp/err"; then
        echo "ok       $spec"
    else
        echo "MISSING  $spec: no $ABI wheel for $ARCH"
        missing+=("$spec")
    fi
done < <(blocks)
if [ "$CHECK" = 0 ]; then
    # built from a copy, so that nothing (build/, *.egg-info) is written into the checkout
    mkdir -p "$tmp/src"
    tar -C "$SOURCE_DIR" --exclude=./.git --exclude=./.venv --exclude=./build --exclude=./dist \
        --exclude='*.egg-info' --exclude=__pycache__ -cf - . | tar -C "$tmp/src" -xf -
    "$PYTHON" -m pip wheel --quiet --no-deps --no-build-isolation "$tmp/src" -w "$dest" \
        || { echo "$PROG: building the fleetmap wheel failed (needs setuptools: make venv)" >&2; exit 1; }
    echo "fleetmap wheel and ${#missing[@]} missing package(s); wheelhouse in $dest"
fi
if [ "${#missing[@]}" -gt 0 ]; then
    echo "no wheel for: ${missing[*]}" >&2
    exit 1
fi
