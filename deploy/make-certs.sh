#!/usr/bin/env bash
# Test certificates for a secured zendyn deployment: a CA, a router certificate and one
# client certificate per role (driver, worker, source, dashboard), signed by the CA, and
# with --workers one per worker identity (a count N: w0 ... w<N-1>, or ID,ID,...).
#   deploy/make-certs.sh [--workers N|ID,ID,...] OUT_DIR [ROUTER_NAME_OR_IP ...]
# The router certificate names localhost, 127.0.0.1 and ::1 plus the names and addresses
# given. Client certificates carry the role or the worker's id as their common name
# (zenoh's ACL can match it: `zendyn acl --match cert_common_names [--workers ...]`).
# Test use only: keys are unencrypted and the CA lives next to them.
set -euo pipefail
usage="usage: make-certs.sh [--workers N|ID,ID,...] OUT_DIR [ROUTER_NAME_OR_IP ...]"
workers=()
if [[ ${1:-} == --workers ]]; then
  spec=${2:?$usage}
  shift 2
  if [[ $spec =~ ^[0-9]+$ ]]; then
    for ((i = 0; i < spec; i++)); do workers+=("w$i"); done
  else
    IFS=, read -r -a workers <<< "$spec"
  fi
  for w in "${workers[@]}"; do
    [[ $w =~ ^[A-Za-z0-9_.-]+$ ]] || { echo "make-certs.sh: bad worker id '$w'" >&2; exit 2; }
  done
fi
out=${1:?$usage}
shift
mkdir -p "$out"
cd "$out"
days=365
san="DNS:localhost,IP:127.0.0.1,IP:::1"
for name in "$@"; do
  if [[ $name =~ ^[0-9.]+$ || $name == *:* ]]; then san+=",IP:$name"; else san+=",DNS:$name"; fi
done
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days "$days" \
  -subj "/CN=zendyn test CA" -keyout ca.key -out ca.pem 2>/dev/null
issue() {  # issue NAME SUBJECT_ALT_NAMES EXTENDED_KEY_USAGE
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
    -subj "/CN=$1" -keyout "$1.key" -out "$1.csr" 2>/dev/null
  printf 'subjectAltName=%s\nextendedKeyUsage=%s\nbasicConstraints=CA:FALSE\n' "$2" "$3" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" \
    -extfile "$1.ext" -out "$1.pem" 2>/dev/null
  rm -f "$1.csr" "$1.ext"
}
issue router "$san" "serverAuth,clientAuth"
for role in driver worker source dashboard "${workers[@]}"; do
  issue "$role" "DNS:$role" "clientAuth"
done
rm -f ca.srl
echo "certificates in $PWD: ca.pem, router.{pem,key}, {driver,worker,source,dashboard}.{pem,key}${workers:+ and one per worker: ${workers[*]}}"
