#!/usr/bin/env bash
# Makes the certificates of a PPL-rs cluster on TLS with mutual authentication (ops/README.md):
# one CA, one router certificate whose subject alternative names are the names and addresses
# clients dial, and one client certificate per role, its common name being the role that
# ops/router-tls.json5's access-control list grants: learner, worker, deploy, bridge,
# operator. ECDSA P-256 keys, PKCS#8 PEM, what Zenoh's rustls reads. Keys never go into the
# repository (`certs/` is ignored); keep ca-key.pem offline.
#
#   ops/make-certs.sh DIR ROUTER_NAMES ROLE...
#   ops/make-certs.sh certs router.example,10.0.0.2 learner worker deploy bridge operator
#
# An existing CA in DIR is reused, so more clients can be added later with the same command;
# the router certificate is made anew each time, for the names given.
set -euo pipefail

if [ $# -lt 3 ]; then
    sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
fi
dir=$1
router_names=$2
shift 2
command -v openssl >/dev/null || { echo "error: openssl is not installed" >&2; exit 1; }
for client in "$@"; do
    if ! [[ $client =~ ^[A-Za-z0-9._-]+$ ]] || [ "$client" = router ] || [ "$client" = ca ]; then
        echo "error: client name '$client': letters, digits, '.', '_' and '-' only, not 'router' or 'ca'" >&2
        exit 2
    fi
done

mkdir -p "$dir"
cd "$dir"
umask 077 # private keys readable by their owner only

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$1" 2>/dev/null; }

if [ ! -f ca.pem ] || [ ! -f ca-key.pem ]; then
    key ca-key.pem
    openssl req -x509 -new -key ca-key.pem -days 3650 -subj "/CN=PPL-rs cluster CA" \
        -out ca.pem
    echo "made CA: $dir/ca.pem (its key ca-key.pem signs every certificate: keep it offline)"
fi

# sign NAME EXTENSIONS: a key and a CA-signed certificate with common name NAME.
sign() {
    local name=$1 extensions=$2
    key "$name-key.pem"
    openssl req -new -key "$name-key.pem" -subj "/CN=$name" -out "$name.csr"
    printf '%b' "$extensions" > "$name.ext"
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial \
        -days 825 -extfile "$name.ext" -out "$name.pem" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
    openssl verify -CAfile ca.pem "$name.pem" >/dev/null
}

# The router: every name or address clients put in `tls/<name>:7448` must be listed, as Zenoh
# checks the router's certificate against the name it dialled.
alt_names=""
IFS=',' read -ra names <<< "$router_names"
for n in "${names[@]}"; do
    if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then entry="IP:$n"; else entry="DNS:$n"; fi
    alt_names="${alt_names:+$alt_names,}$entry"
done
sign router "subjectAltName=$alt_names\nextendedKeyUsage=serverAuth\n"
echo "made router certificate for $alt_names: $dir/router.pem, $dir/router-key.pem"

for client in "$@"; do
    sign "$client" "extendedKeyUsage=clientAuth\n"
    echo "made client certificate $client: $dir/$client.pem, $dir/$client-key.pem"
done
