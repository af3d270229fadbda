#!/usr/bin/env bash
# Make a local certificate authority and a Zenoh router certificate signed by it.
#
#   deploy/tls_make_ca.sh OUT_DIR [HOST_OR_IP ...]
#
# Writes into OUT_DIR (made with mode 0700 if it does not exist):
#   ca.pem      the CA certificate: every client trusts it (transport.link.tls.root_ca_certificate)
#   ca.key      the CA's private key (mode 0600)
#   router.pem  the router's certificate, signed by the CA, for the given names and addresses
#   router.key  the router's private key (mode 0600)
#
# The names default to 127.0.0.1 and localhost (a run on one machine). For a multi-host run
# list every name or address the clients connect to, e.g. `... tls 10.0.0.1 router.lan`:
# a TLS client checks that the address in its endpoint is one of them.
# An existing CA in OUT_DIR (ca.pem + ca.key) is kept and signs a new router certificate,
# so that one CA can serve several routers. NAO_TLS_DAYS sets the validity (default 30 days).
set -euo pipefail

if [[ $# -lt 1 || "$1" == -h || "$1" == --help ]]; then
    sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//'
    [[ $# -ge 1 ]] && exit 0 || exit 2
fi
command -v openssl >/dev/null || { echo "tls_make_ca: openssl not found" >&2; exit 1; }

out=$1
shift
hosts=("$@")
[[ ${#hosts[@]} -gt 0 ]] || hosts=(127.0.0.1 localhost)
days=${NAO_TLS_DAYS:-30}
[[ "$days" =~ ^[1-9][0-9]*$ ]] || { echo "tls_make_ca: NAO_TLS_DAYS must be a positive integer" >&2; exit 2; }

# The subject alternative names: an IP entry for addresses, a DNS entry for names.
san=""
for h in "${hosts[@]}"; do
    if [[ "$h" =~ ^[0-9]+(\.[0-9]+){3}$ || "$h" == *:* ]]; then
        entry="IP:$h"
    elif [[ "$h" =~ ^[A-Za-z0-9]([A-Za-z0-9.-]*[A-Za-z0-9])?$ ]]; then
        entry="DNS:$h"
    else
        echo "tls_make_ca: '$h' is neither an IP address nor a host name" >&2
        exit 2
    fi
    san+="${san:+,}$entry"
done

# Everything made here is private to the owner (keys 0600); certificates are public anyway.
umask 077
mkdir -p "$out"
work=$(mktemp -d "$out/.make-ca.XXXXXX")
trap 'rm -rf "$work"' EXIT

if [[ -f "$out/ca.pem" && -f "$out/ca.key" ]]; then
    echo "tls_make_ca: keeping the CA in $out"
else
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
        -keyout "$work/ca.key" -out "$work/ca.pem" -days "$days" -sha256 \
        -subj "/CN=nao-home local CA" \
        -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -addext "subjectKeyIdentifier=hash" 2>/dev/null
    mv "$work/ca.key" "$out/ca.key"
    mv "$work/ca.pem" "$out/ca.pem"
    chmod 0644 "$out/ca.pem"
fi

openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -keyout "$work/router.key" -out "$work/router.csr" -subj "/CN=${hosts[0]}" 2>/dev/null
cat >"$work/router.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth
subjectAltName=$san
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid
EOF
openssl x509 -req -in "$work/router.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
    -CAcreateserial -CAserial "$work/ca.srl" -out "$work/router.pem" -days "$days" -sha256 \
    -extfile "$work/router.ext" 2>/dev/null
openssl verify -CAfile "$out/ca.pem" "$work/router.pem" >/dev/null
mv "$work/router.key" "$out/router.key"
mv "$work/router.pem" "$out/router.pem"
chmod 0644 "$out/router.pem"
echo "tls_make_ca: router certificate for $san in $out"
