#!/usr/bin/env bash
# A lab CA and the certificates of docker/compose.tls.yaml, made with openssl (EC P-256):
#
#   docker/tls/make-certs.sh [DIR]        # default: docker/certs
#
#   DIR/ca.pem                 the lab's CA certificate (its key, ca.key, stays in DIR)
#   DIR/router/{cert,key}.pem  the zenoh router: router, localhost, 127.0.0.1
#   DIR/rig-a/{cert,key}.pem   node rig-a, for its zenoh links and its HTTPS port
#   DIR/rig-b/{cert,key}.pem   node rig-b, likewise
#   DIR/client/{cert,key}.pem  a zenoh client (an operator's or a dashboard's)
#
# Every certificate is for both ends of a link (serverAuth and clientAuth): a node shows
# the same one to the router it connects to and to a client of its own port. The names
# are the compose services' (what the others connect to) plus localhost and 127.0.0.1 (the
# ports compose publishes on the host's loopback). Run as root, each key is given to the
# image user that reads it (the router's 10002, the nodes' 10001) with mode 0600; run as
# another user, keys are left readable by all (0644) so the containers can read them.
# Existing files are kept: delete DIR to start over. For a lab beyond one machine, use
# certificates of the university's CA instead (docs/deployment.md, TLS).
set -euo pipefail
dir=${1:-$(cd "$(dirname "$0")/.." && pwd)/certs}
days=${PENDULAB_CERT_DAYS:-825}
mkdir -p "$dir"
cd "$dir"

ec=(-newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes)
if [[ ! -f ca.pem ]]; then
  openssl req -x509 "${ec[@]}" -keyout ca.key -out ca.pem -days "$days" \
    -subj "/O=pendulab lab/CN=pendulab lab CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
  chmod 0600 ca.key
fi

# issue NAME UID SAN...: NAME/cert.pem and NAME/key.pem signed by the CA.
issue() {
  local name=$1 uid=$2
  shift 2
  [[ -f $name/cert.pem ]] && return 0
  mkdir -p "$name"
  local san
  san=$(printf 'DNS:%s,' "$@" | sed 's/DNS:\([0-9.]*\),/IP:\1,/g; s/,$//')
  openssl req "${ec[@]}" -keyout "$name/key.pem" -out "$name/req.csr" \
    -subj "/O=pendulab lab/CN=$name" 2>/dev/null
  printf 'subjectAltName=%s\nextendedKeyUsage=serverAuth,clientAuth\nkeyUsage=critical,digitalSignature\nbasicConstraints=CA:FALSE\n' \
    "$san" > "$name/ext.cnf"
  openssl x509 -req -in "$name/req.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
    -out "$name/cert.pem" -days "$days" -extfile "$name/ext.cnf" 2>/dev/null
  rm -f "$name/req.csr" "$name/ext.cnf"
  if [[ $(id -u) == 0 ]]; then
    chown "$uid:$uid" "$name/key.pem"
    chmod 0600 "$name/key.pem"
  else
    chmod 0644 "$name/key.pem"
  fi
  echo "$dir/$name: $(openssl x509 -in "$name/cert.pem" -noout -ext subjectAltName | tail -n 1 | xargs)"
}

issue router 10002 router localhost 127.0.0.1
issue rig-a 10001 rig-a localhost 127.0.0.1
issue rig-b 10001 rig-b localhost 127.0.0.1
# The host's checks and an operator's tools run as whoever runs them: the key stays theirs.
issue client "$(id -u)" client
chmod 0644 ca.pem ./*/cert.pem
