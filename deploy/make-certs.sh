#!/usr/bin/env bash
# Certificates for a deployment's mutual TLS: one CA, and one certificate per identity, its common
# name being what deploy/zenoh/acl.json5 grants rights to (a node's identity is its app).
#
#   deploy/make-certs.sh                          -> deploy/zenoh/certs/ (loopback only)
#   deploy/make-certs.sh OUT --host 10.0.0.2      -> also valid for the router at 10.0.0.2 (multi-host)
#   deploy/make-certs.sh OUT --ca-from OTHER      -> new certificates signed by OTHER's CA (adds identities)
#
# The CA key stays in OUT/ca.key: keep it off the robot's network. Certificates last 10 years (a lab
# tool, not a public service); remake them with a new OUT to revoke everything at once.
set -euo pipefail

out="deploy/zenoh/certs"
hosts=("localhost" "127.0.0.1")
ca_from=""
if [[ $# -gt 0 && "$1" != --* ]]; then out="$1"; shift; fi
while [[ $# -gt 0 ]]; do
  case "$1" in
    --host) hosts+=("$2"); shift 2 ;;
    --ca-from) ca_from="$2"; shift 2 ;;
    *) echo "error: unknown argument $1 (usage: deploy/make-certs.sh [OUT] [--host H]... [--ca-from DIR])" >&2; exit 2 ;;
  esac
done
command -v openssl >/dev/null || { echo "error: openssl is needed (apt install openssl)" >&2; exit 1; }

identities=(router launcher operator observer plant_sim mocap_bridge estimator sequencer
            altitude_controller planar_controller radio_bridge experiment)
mkdir -p "$out"
if [[ -n "$ca_from" ]]; then
  cp "$ca_from/ca.pem" "$ca_from/ca.key" "$out/"
elif [[ ! -f "$out/ca.pem" ]]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 3650 \
    -keyout "$out/ca.key" -out "$out/ca.pem" -subj "/CN=blimp-ca" 2>/dev/null
fi
san=""
for h in "${hosts[@]}"; do
  if [[ "$h" =~ ^[0-9.]+$ ]]; then san+="IP:$h,"; else san+="DNS:$h,"; fi
done
ext="$(mktemp)"
trap 'rm -f "$ext" "$out"/*.csr' EXIT
printf "subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n" \
  "${san%,}" > "$ext"
for id in "${identities[@]}"; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$out/$id.key" -out "$out/$id.csr" \
    -subj "/CN=$id" 2>/dev/null
  openssl x509 -req -in "$out/$id.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" -CAcreateserial -days 3650 \
    -out "$out/$id.pem" -extfile "$ext" 2>/dev/null
done
chmod 600 "$out"/*.key
echo "certificates for ${#identities[@]} identities in $out (CA $out/ca.pem; valid for ${hosts[*]})"
