#!/usr/bin/env bash
# Make a private CA and a router certificate for the TLS variant (router-tls.json5 / client-tls.json5).
#   compose/make_certs.sh OUT_DIR [EXTRA_DNS_NAME]
# Writes OUT_DIR/{ca.pem, ca-key.pem, router.pem, router-key.pem}; the router certificate is valid
# for "router" (the compose service name), "localhost", 127.0.0.1 and the optional extra name.
set -euo pipefail
out="${1:?usage: make_certs.sh OUT_DIR [EXTRA_DNS_NAME]}"
extra="${2:-}"
mkdir -p "$out"
cd "$out"
san="DNS:router,DNS:localhost,IP:127.0.0.1"
[ -n "$extra" ] && san="$san,DNS:$extra"
openssl req -x509 -newkey rsa:2048 -nodes -days 365 -subj "/CN=mstt-ca" \
  -keyout ca-key.pem -out ca.pem 2>/dev/null
openssl req -newkey rsa:2048 -nodes -subj "/CN=router" \
  -keyout router-key.pem -out router.csr 2>/dev/null
printf "subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n" "$san" > router.ext
openssl x509 -req -in router.csr -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days 365 \
  -extfile router.ext -out router.pem 2>/dev/null
rm -f router.csr router.ext ca.srl
echo "wrote $out/{ca.pem,router.pem,router-key.pem} (SAN $san)"
