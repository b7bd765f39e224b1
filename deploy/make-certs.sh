#!/usr/bin/env bash
# Certificates for a deployment's mutual TLS: one CA, and one certificate per identity, its common
# name being what deploy/zenoh/acl.json5 grants rights to (a node's identity is its app).
#
#   deploy/make-certs.sh                          -> deploy/zenoh/certs/ (the router on this machine only)
#   deploy/make-certs.sh OUT --host 10.0.0.2      -> the router's certificate also valid at 10.0.0.2
#                                                    (each address or name the nodes connect to; IPv6 too)
#   --ca-dir DIR    where the CA's key is kept (default: OUT-ca, beside OUT, never inside it: OUT is what
#                   the nodes read and what is copied to other hosts). An existing CA there is reused,
#                   so certificates made earlier stay valid.
#   --days N        validity (default 3650: a lab tool, not a public service)
#   --force         replace certificates and keys already in OUT (without it, nothing is overwritten)
#
# Nothing in OUT changes unless every certificate was made: they are made in a scratch folder first.
# To revoke everything at once, make a new CA (a new --ca-dir) and remake every host's files.
set -euo pipefail

usage="usage: deploy/make-certs.sh [OUT] [--host H]... [--ca-dir DIR] [--days N] [--force]"
fail() { echo "error: make-certs.sh: $*" >&2; exit 2; }

out="deploy/zenoh/certs"
hosts=("localhost" "127.0.0.1" "::1")
ca_dir=""
days=3650
force=0
if [[ $# -gt 0 && "$1" != --* ]]; then out="$1"; shift; fi
while [[ $# -gt 0 ]]; do
  case "$1" in
    --host) [[ $# -ge 2 ]] || fail "--host needs a host name or address ($usage)"; hosts+=("$2"); shift 2 ;;
    --ca-dir) [[ $# -ge 2 ]] || fail "--ca-dir needs a folder ($usage)"; ca_dir="$2"; shift 2 ;;
    --days) [[ $# -ge 2 && "$2" =~ ^-?[0-9]+$ ]] || fail "--days needs a whole number ($usage)"; days="$2"; shift 2 ;;
    --force) force=1; shift ;;
    *) fail "unknown argument $1 ($usage)" ;;
  esac
done
command -v openssl >/dev/null || fail "openssl is needed (apt install openssl)"
out="${out%/}"
ca_dir="${ca_dir:-$out-ca}"
ca_dir="${ca_dir%/}"
[[ "$(realpath -m "$ca_dir")" != "$(realpath -m "$out")" ]] || fail "--ca-dir must not be OUT ($out): the CA key stays out of the folder the nodes read"

identities=(router launcher operator observer plant_sim mocap_bridge estimator sequencer
            altitude_controller planar_controller radio_bridge experiment teleop)

if [[ $force -eq 0 ]]; then
  existing=()
  for id in "${identities[@]}"; do
    for f in "$out/$id.pem" "$out/$id.key"; do [[ -e "$f" ]] && existing+=("$f"); done
  done
  [[ ${#existing[@]} -eq 0 ]] || fail "$out already has ${#existing[@]} certificate and key files (${existing[0]} ...); nothing was changed. Add --force to replace them"
fi

scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
trap 'echo "error: make-certs.sh failed at line $LINENO ($BASH_COMMAND); openssl said: $(tail -n 3 "$scratch/openssl.log" 2>/dev/null)" >&2; echo "nothing in $out was changed" >&2' ERR
log="$scratch/openssl.log"

mkdir -p "$ca_dir"
chmod 700 "$ca_dir"
if [[ -f "$out/ca.key" && ! -f "$ca_dir/ca.key" ]]; then  # the layout of an older make-certs.sh
  mv "$out/ca.key" "$ca_dir/ca.key"; cp "$out/ca.pem" "$ca_dir/ca.pem"
  echo "moved the CA key out of $out into $ca_dir"
fi
if [[ -f "$ca_dir/ca.key" && -f "$ca_dir/ca.pem" ]]; then
  echo "reusing the CA of $ca_dir"
elif [[ -f "$ca_dir/ca.pem" || -f "$out/ca.pem" ]] && [[ ! -f "$ca_dir/ca.key" ]] && [[ $force -eq 0 ]]; then
  fail "a CA certificate exists but its key is not in $ca_dir; give --ca-dir where ca.key is, or --force to make a new CA (then every host's certificates must be remade)"
else
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 3650 \
    -keyout "$ca_dir/ca.key" -out "$ca_dir/ca.pem" -subj "/CN=blimp-ca" >>"$log" 2>&1
  chmod 600 "$ca_dir/ca.key"
  echo "new CA in $ca_dir (keep ca.key off the robot's network)"
fi

san=""
for h in "${hosts[@]}"; do
  # an address (IPv4 or IPv6) is an IP SAN: a TLS client checks an address against those, never DNS names
  h="${h#[}"; h="${h%]}"
  if [[ "$h" =~ ^[0-9.]+$ || "$h" == *:* ]]; then san+="IP:$h,"; else san+="DNS:$h,"; fi
done
# The router's certificate alone is a server's (serverAuth) and names the hosts the nodes reach it by;
# every other identity's is a client's only (clientAuth, no host names): a node's TLS then refuses a
# "router" that shows any other identity's certificate, so holding one (a dashboard's observer) is not
# enough to pose as the router to the nodes.
printf "subjectAltName=%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n" \
  "${san%,}" > "$scratch/router.ext"
printf "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=clientAuth\n" > "$scratch/client.ext"
for id in "${identities[@]}"; do
  ext="$scratch/client.ext"
  [[ "$id" == router ]] && ext="$scratch/router.ext"
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout "$scratch/$id.key" \
    -out "$scratch/$id.csr" -subj "/CN=$id" >>"$log" 2>&1
  openssl x509 -req -in "$scratch/$id.csr" -CA "$ca_dir/ca.pem" -CAkey "$ca_dir/ca.key" \
    -CAserial "$ca_dir/ca.srl" -CAcreateserial -days "$days" -out "$scratch/$id.pem" -extfile "$ext" >>"$log" 2>&1
done
chmod 600 "$scratch"/*.key
cp "$ca_dir/ca.pem" "$scratch/ca.pem"

mkdir -p "$out"
for id in "${identities[@]}"; do mv -f "$scratch/$id.key" "$scratch/$id.pem" "$out/"; done
mv -f "$scratch/ca.pem" "$out/ca.pem"
echo "certificates for ${#identities[@]} identities in $out (CA $out/ca.pem, its key in $ca_dir; router valid for ${hosts[*]})"
