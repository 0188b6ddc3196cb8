#!/usr/bin/env bash
# Builds the lab's zenoh router, zenohd, from crates.io into a cache outside the work tree
# (ZENOHD_ROOT, else ~/.cache/pendulab/zenohd-<version>), once: later calls, from any
# clone on this machine, find it there and return at once. A fresh machine builds it.
#
#   docker/router/build-zenohd.sh        # prints the binary's path on its last line
#
# Only the transports the lab uses: TCP now, TLS for the links between sites (so a
# router built today already speaks tls/…), and user/password for the router's ACL
# subjects. zenoh's default set adds QUIC, WebSocket, UDP, unix sockets, compression,
# multilink and public-key auth: 336 crates instead of 261 and a 22.5 MB binary instead
# of 18.3, for only ~5 % more build time (zenoh's own crates are most of it). A router
# listens on what it was built with, so the lab's has nothing it does not use.
set -euo pipefail
cd "$(dirname "$0")/../.."

VERSION=1.10.2
FEATURES=zenoh/transport_tcp,zenoh/transport_tls,zenoh/auth_usrpwd
ROOT=${ZENOHD_ROOT:-${XDG_CACHE_HOME:-$HOME/.cache}/pendulab/zenohd-$VERSION}
stamp="$ROOT/.features"

if [[ -x $ROOT/bin/zenohd && -f $stamp && $(cat "$stamp") == "$FEATURES" ]]; then
  echo "zenohd $VERSION: cached in $ROOT" >&2
  echo "$ROOT/bin/zenohd"
  exit 0
fi

echo "zenohd $VERSION: cargo install (features $FEATURES) into $ROOT" >&2
start=$SECONDS
# --locked: zenohd's own Cargo.lock, the versions zenoh released and tested together.
# Symbols stripped: a router's panics still print their message, and the image is smaller.
CARGO_PROFILE_RELEASE_STRIP=symbols \
  cargo install zenohd --version "=$VERSION" --locked --force \
    --no-default-features --features "$FEATURES" --root "$ROOT" >&2
echo "$FEATURES" >"$stamp"
echo "zenohd $VERSION: built in $((SECONDS - start)) s, $(du -m "$ROOT/bin/zenohd" | cut -f1) MB" >&2
echo "$ROOT/bin/zenohd"
