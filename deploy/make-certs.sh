#!/usr/bin/env bash
# A private certificate authority and the certificates of one site, for zenoh's mutual TLS.
#
#   deploy/make-certs.sh DIR [--days N] [--host NAME]... [--service CN]... \
#                        [--publisher STRUCTURE]... [--dashboard CN]... [--operator CN]...
#
# Writes into DIR (created, mode 700):
#   ca.pem, ca-key.pem           the site's CA (keep ca-key.pem offline once the site is set up)
#   router.pem, router-key.pem   the zenohd router: SAN DNS:localhost, IP:127.0.0.1 and each --host
#   <cn>.pem, <cn>-key.pem       one client certificate per --service CN (default shm-service),
#                                per --publisher S (CN publisher-S), per --dashboard CN and
#                                per --operator CN
# The router's access control names clients by these common names (deploy/zenohd.json5).
# An existing CA in DIR is reused, so the script also issues new or renewed certificates
# (rotation: deploy/OPERATIONS.md). Keys are EC P-256; certificates valid --days (default 825).
set -euo pipefail

usage() { sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
[ $# -ge 1 ] || usage
dir=$1; shift
days=825; hosts=(); services=(); publishers=(); dashboards=(); operators=()
while [ $# -gt 0 ]; do
    case $1 in
        --days) days=$2; shift 2 ;;
        --host) hosts+=("$2"); shift 2 ;;
        --service) services+=("$2"); shift 2 ;;
        --publisher) publishers+=("$2"); shift 2 ;;
        --dashboard) dashboards+=("$2"); shift 2 ;;
        --operator) operators+=("$2"); shift 2 ;;
        -h|--help) usage ;;
        *) echo "make-certs.sh: unknown argument $1" >&2; exit 2 ;;
    esac
done
[ ${#services[@]} -gt 0 ] || services=(shm-service)
command -v openssl >/dev/null || { echo "make-certs.sh: openssl not found" >&2; exit 1; }
chunk='^[A-Za-z0-9_.-]+$'
for name in "${services[@]}" "${publishers[@]}" "${dashboards[@]}" "${operators[@]}"; do
    [[ $name =~ $chunk ]] || { echo "make-certs.sh: '$name' is not a plain name" >&2; exit 2; }
done

mkdir -p "$dir"; chmod 700 "$dir"; cd "$dir"
umask 077

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

if [ ! -f ca.pem ]; then
    key ca-key.pem
    openssl req -x509 -new -key ca-key.pem -sha256 -days $((days * 4)) -subj "/CN=shm site CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" -out ca.pem
fi

# issue NAME CN SAN: NAME.pem and NAME-key.pem signed by the CA
issue() {
    local name=$1 cn=$2 san=$3 ext
    key "$name-key.pem.new"
    ext=$(mktemp)
    printf '%s\n' "basicConstraints=critical,CA:FALSE" \
        "keyUsage=critical,digitalSignature,keyEncipherment" \
        "extendedKeyUsage=serverAuth,clientAuth" "subjectAltName=$san" >"$ext"
    openssl req -new -key "$name-key.pem.new" -subj "/CN=$cn" 2>/dev/null |
        openssl x509 -req -CA ca.pem -CAkey ca-key.pem -CAcreateserial -sha256 -days "$days" \
            -extfile "$ext" -out "$name.pem.new" 2>/dev/null
    rm -f "$ext"
    mv "$name-key.pem.new" "$name-key.pem"; mv "$name.pem.new" "$name.pem"
    echo "$dir/$name.pem  CN=$cn"
}

san="DNS:localhost,IP:127.0.0.1"
for h in "${hosts[@]}"; do
    if [[ $h =~ ^[0-9.]+$|: ]]; then san="$san,IP:$h"; else san="$san,DNS:$h"; fi
done
issue router zenohd "$san"
for cn in "${services[@]}"; do issue "$cn" "$cn" "DNS:$cn"; done
for s in "${publishers[@]}"; do issue "publisher-$s" "publisher-$s" "DNS:publisher-$s"; done
for cn in "${dashboards[@]}" "${operators[@]}"; do issue "$cn" "$cn" "DNS:$cn"; done
chmod 644 ./*.pem; chmod 600 ./*-key.pem
