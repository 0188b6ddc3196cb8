#!/usr/bin/env bash
# The dashboard's browser tests, as .ci/run calls them: Debian's chromium (installed with
# apt-get when missing; CI runs as root), playwright-core from the lockfile, and the real
# pendulab-server binary (PENDULAB_SERVER_BIN, else $CARGO_TARGET_DIR or target/, debug).
# Screenshots and the heap figures land in target/web-artifacts/.
set -euo pipefail
cd "$(dirname "$0")"

if [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "== installing Debian's chromium"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null
  else
    echo "the browser tests need /usr/bin/chromium: apt-get install -y chromium" >&2
    exit 1
  fi
fi
command -v npm >/dev/null || { echo "the browser tests need node and npm" >&2; exit 1; }

root="$(cd ../.. && pwd)"
if [ -z "${PENDULAB_SERVER_BIN:-}" ]; then
  export PENDULAB_SERVER_BIN="${CARGO_TARGET_DIR:-$root/target}/debug/pendulab-server"
fi
if [ ! -x "$PENDULAB_SERVER_BIN" ]; then
  echo "== building pendulab-server"
  (cd "$root" && cargo build --locked -p pendulab-server --bin pendulab-server)
fi

export PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1
echo "== npm ci (playwright-core; no browser download)"
npm ci --no-audit --no-fund --loglevel=error
/usr/bin/chromium --version
echo "== browser tests"
exec node --test --test-concurrency=1 --test-timeout=300000 units.test.mjs dashboard.test.mjs
