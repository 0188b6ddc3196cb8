#!/usr/bin/env bash
# Fuzzes the API contract with schemathesis (v4) against a real debug server on loopback.
# Not part of CI: a bounded run takes about four minutes on two cores. Usage:
#   bash tests/fuzz/schemathesis.sh [MAX_TIME_S]      (default 240)
# Needs python3 with venv; installs schemathesis into /tmp/st on first use.
set -euo pipefail
cd "$(dirname "$0")/../.."
max_time="${1:-240}"
port="${PORT:-18731}"
target="${CARGO_TARGET_DIR:-target}"
[ -x /tmp/st/bin/schemathesis ] || { python3 -m venv /tmp/st && /tmp/st/bin/pip install -q schemathesis; }
cargo build -p pendulab-server --bin pendulab-server
data="$(mktemp -d)"
# Short runs only: a fuzzer asks for long batch runs, which the limit turns into 422s.
"$target/debug/pendulab-server" --listen "127.0.0.1:$port" --data-dir "$data" \
  --zenoh-listen tcp/127.0.0.1:0 --max-run-steps 20000 >"$data/server.log" 2>&1 &
server=$!
trap 'kill "$server"; rm -rf "$data"' EXIT
for _ in $(seq 50); do curl -sf "http://127.0.0.1:$port/healthz" >/dev/null && break; sleep 0.2; done
# positive_data_acceptance (ST202) is expected to report the rules JSON Schema cannot say
# (covariances, poles, the final equilibrium, Ts against the deadline): those are 422s by
# design. Every other check must pass: no 5xx, every status, media type and body as documented.
/tmp/st/bin/schemathesis run "http://127.0.0.1:$port/api/v1/openapi.json" \
  --checks all --exclude-checks positive_data_acceptance \
  --max-examples 30 --max-time "$max_time" --request-timeout 20 --workers 2
