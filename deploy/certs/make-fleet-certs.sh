#!/usr/bin/env bash
# make-fleet-certs.sh: a fleet CA and the certificates of every fleetmap node, for zenoh mTLS.
#
#   deploy/certs/make-fleet-certs.sh --out fleet-certs --robots r1,r2 --host fleet-server.local
#
# Layout of --out DIR:
#   DIR/ca/ca.key, ca.pem        the fleet CA. Keep ca.key off the robots (and ideally offline):
#                                whoever has it can mint a robot.
#   DIR/<name>/ca.pem cert.pem key.pem
#                                one bundle per node: install-robot.sh / install-server.sh --certs
#                                DIR/<name> copies it to /etc/fleetmap/tls/robot/ or tls/server/
# Nodes: the merge server (the zenoh router; default name merge-server, a server certificate
# whose SANs are --host names plus localhost/127.0.0.1, also usable as a client certificate),
# one client certificate per robot (CN = robot id: the identity the router's access control
# sees), and operator and viewer client certificates.
#
# Idempotent: an existing CA and existing keys are never replaced. A certificate is issued
# again (with the same key) only when it is missing, was not signed by this CA, no longer
# matches its requested subject/SANs, expires within 30 days, or is named by --renew.
# Keys are EC P-256 (--key ec, default) or RSA-2048 (--key rsa), PEM PKCS#8: both are
# accepted by zenoh's TLS (rustls). Re-run with more --robots to add robots.
set -euo pipefail

usage() {
    awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
    cat <<'USAGE'
Options:
  --out DIR            output directory (required)
  --robots ID[,ID...]  robot ids (repeatable); ids are 1-63 chars of a-z 0-9 _ -
  --server NAME        merge server / router identity (default: merge-server)
  --host NAME|IP       a name or address robots use to reach the router (repeatable; default
                       fleet-server and fleet-server.local; localhost and 127.0.0.1 always)
  --operators N[,N]    operator identities (default: operator; '' for none)
  --viewers N[,N]      viewer identities (default: viewer; '' for none)
  --days N             validity of node certificates in days (default: 1825)
  --ca-days N          validity of a new CA in days (default: 3650)
  --key ec|rsa         key type for new keys (default: ec)
  --renew NAME         issue NAME's certificate again even if it is still good (repeatable)
  -h, --help           this help
USAGE
}

die() { echo "make-fleet-certs: $*" >&2; exit 2; }

OUT="" SERVER="merge-server" DAYS=1825 CA_DAYS=3650 KEY=ec
ROBOTS=() HOSTS=() RENEW=() OPERATORS=(operator) VIEWERS=(viewer)
split() { local IFS=,; read -r -a _items <<<"$1"; }
while [ $# -gt 0 ]; do
    case "$1" in
        --out) OUT="${2:?--out needs a directory}"; shift 2 ;;
        --robots) split "${2?--robots needs ids}"; ROBOTS+=("${_items[@]}"); shift 2 ;;
        --server) SERVER="${2:?--server needs a name}"; shift 2 ;;
        --host) HOSTS+=("${2:?--host needs a name or address}"); shift 2 ;;
        --operators) split "${2?}"; OPERATORS=("${_items[@]}"); shift 2 ;;
        --viewers) split "${2?}"; VIEWERS=("${_items[@]}"); shift 2 ;;
        --days) DAYS="${2:?}"; shift 2 ;;
        --ca-days) CA_DAYS="${2:?}"; shift 2 ;;
        --key) KEY="${2:?}"; shift 2 ;;
        --renew) RENEW+=("${2:?--renew needs a name}"); shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) usage >&2; die "unknown argument: $1" ;;
    esac
done
[ -n "$OUT" ] || { usage >&2; die "--out DIR is required"; }
command -v openssl >/dev/null || die "openssl not found (apt-get install openssl)"
case "$KEY" in ec|rsa) ;; *) die "--key must be ec or rsa, got '$KEY'" ;; esac
[[ "$DAYS" =~ ^[1-9][0-9]*$ ]] || die "--days must be a positive integer, got '$DAYS'"
[[ "$CA_DAYS" =~ ^[1-9][0-9]*$ ]] || die "--ca-days must be a positive integer, got '$CA_DAYS'"
[ ${#HOSTS[@]} -gt 0 ] || HOSTS=(fleet-server fleet-server.local)

NAME_RE='^[a-z0-9][a-z0-9_.-]{0,62}$'
ROBOT_RE='^[a-z0-9][a-z0-9_-]{0,62}$'
declare -A SEEN=()
check_name() {  # role name regex
    [[ "$2" =~ $3 ]] \
        || die "invalid $1 name '$2': use 1-63 chars of a-z 0-9 _ - (and . for non-robots)"
    [ -z "${SEEN[$2]:-}" ] || die "'$2' is listed twice (as ${SEEN[$2]} and as $1)"
    SEEN[$2]=$1
}
check_name server "$SERVER" "$NAME_RE"
for n in "${ROBOTS[@]}"; do [ -z "$n" ] || check_name robot "$n" "$ROBOT_RE"; done
for n in "${OPERATORS[@]}"; do [ -z "$n" ] || check_name operator "$n" "$NAME_RE"; done
for n in "${VIEWERS[@]}"; do [ -z "$n" ] || check_name viewer "$n" "$NAME_RE"; done

umask 077
mkdir -p "$OUT/ca"
CA_KEY="$OUT/ca/ca.key" CA_PEM="$OUT/ca/ca.pem"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

new_key() {  # path
    if [ "$KEY" = ec ]; then
        openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null
    else
        openssl genpkey -algorithm RSA -pkeyopt rsa_keygen_bits:2048 -out "$1" 2>/dev/null
    fi
    chmod 600 "$1"
}

if [ -f "$CA_KEY" ] && [ -f "$CA_PEM" ]; then
    echo "kept     CA $CA_PEM ($(openssl x509 -in "$CA_PEM" -noout -subject))"
elif [ -e "$CA_KEY" ] || [ -e "$CA_PEM" ]; then
    die "$OUT/ca has only one of ca.key and ca.pem; refusing to replace a CA (move it away first)"
else
    new_key "$TMP/ca.key"
    cat >"$TMP/ca.cnf" <<CNF
[req]
distinguished_name = dn
prompt = no
x509_extensions = v3_ca
[dn]
O = fleetmap
CN = fleetmap fleet CA
[v3_ca]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid:always
CNF
    openssl req -new -x509 -config "$TMP/ca.cnf" -key "$TMP/ca.key" -sha256 \
        -days "$CA_DAYS" -set_serial "0x$(openssl rand -hex 16)" -out "$TMP/ca.pem"
    mv "$TMP/ca.key" "$CA_KEY"
    chmod 644 "$TMP/ca.pem" && mv "$TMP/ca.pem" "$CA_PEM"
    echo "created  CA $CA_PEM"
fi

san_for() {  # name role -> SAN list
    local name=$1 role=$2 out="DNS:$1"
    if [ "$role" = server ]; then
        local h
        local h entry
        for h in "${HOSTS[@]}" localhost 127.0.0.1; do
            if [[ "$h" =~ ^[0-9.]+$ || "$h" == *:* ]]; then entry="IP:$h"; else entry="DNS:$h"; fi
            case ",$out," in *",$entry,"*) ;; *) out+=",$entry" ;; esac
        done
    fi
    echo "$out"
}

issue() {  # name role
    local name=$1 role=$2 dir="$OUT/$1" reason="" eku san spec
    mkdir -p "$dir" && chmod 755 "$dir"
    if [ ! -f "$dir/key.pem" ]; then
        new_key "$dir/key.pem"
        reason="new key"
    fi
    san="$(san_for "$name" "$role")"
    if [ "$role" = server ]; then eku="serverAuth, clientAuth"; else eku="clientAuth"; fi
    spec="CN=$name role=$role san=$san eku=$eku"
    if [ -z "$reason" ]; then
        if [ ! -f "$dir/cert.pem" ]; then
            reason="missing certificate"
        elif ! openssl verify -CAfile "$CA_PEM" "$dir/cert.pem" >/dev/null 2>&1; then
            reason="not signed by this CA"
        elif [ "$(cat "$dir/cert.spec" 2>/dev/null)" != "$spec" ]; then
            reason="subject or SANs changed"
        elif ! openssl x509 -in "$dir/cert.pem" -noout -checkend $((30 * 86400)) >/dev/null; then
            reason="expires within 30 days"
        elif printf '%s\n' ${RENEW[@]+"${RENEW[@]}"} | grep -qxF -- "$name"; then
            reason="--renew"
        fi
    fi
    if [ -n "$reason" ]; then
        cat >"$TMP/$name.ext" <<EXT
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = $eku
subjectAltName = $san
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid, issuer
EXT
        openssl req -new -key "$dir/key.pem" -subj "/O=fleetmap/OU=$role/CN=$name" \
            -out "$TMP/$name.csr"
        openssl x509 -req -in "$TMP/$name.csr" -CA "$CA_PEM" -CAkey "$CA_KEY" -sha256 \
            -days "$DAYS" -set_serial "0x$(openssl rand -hex 16)" \
            -extfile "$TMP/$name.ext" -out "$TMP/$name.pem" 2>/dev/null
        chmod 644 "$TMP/$name.pem" && mv "$TMP/$name.pem" "$dir/cert.pem"
        printf '%s\n' "$spec" >"$dir/cert.spec"
        echo "issued   $role $name ($reason): $dir/cert.pem"
    else
        echo "kept     $role $name: $dir/cert.pem"
    fi
    if ! cmp -s "$CA_PEM" "$dir/ca.pem" 2>/dev/null; then
        cp "$CA_PEM" "$dir/ca.pem" && chmod 644 "$dir/ca.pem"
    fi
}

issue "$SERVER" server
for n in "${ROBOTS[@]}"; do [ -z "$n" ] || issue "$n" robot; done
for n in "${OPERATORS[@]}"; do [ -z "$n" ] || issue "$n" operator; done
for n in "${VIEWERS[@]}"; do [ -z "$n" ] || issue "$n" viewer; done
echo "done: on each node install-robot.sh or install-server.sh --certs $OUT/<name>;"
echo "      keep $CA_KEY secret"
