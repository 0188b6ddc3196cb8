#!/usr/bin/env bash
# CI for the Python package: a venv, the package with its test extras (versions pinned by
# constraints.txt; the install builds the native core, pendulab.core, with maturin in
# release mode: the crates it needs only, into the workspace's target/), and pytest
# against the workspace's debug server and CLI binaries.
#
#   bash clients/python/ci.sh [VENV_DIR]        # default: <repo>/target/py-venv
#
# PENDULAB_SERVER_BIN picks the server binary (PENDULAB_CLI_BIN the CLI, default: the one
# beside it, which the emulated rig's test runs); otherwise both are built first with
# `cargo build --workspace --bins --examples --locked` (the feature set `cargo test --workspace`
# builds: a no-op after the Rust tests, where `-p pendulab-server` alone would rebuild
# tokio, hyper and zenoh with other features). PYTHON picks the interpreter (>= 3.11).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="${1:-$root/target/py-venv}"

python="${PYTHON:-}"
if [ -z "$python" ]; then
  for candidate in python3.11 python3 python; do
    if command -v "$candidate" >/dev/null 2>&1; then python="$candidate"; break; fi
  done
fi
[ -n "$python" ] || { echo "ci.sh: no python3 on PATH" >&2; exit 1; }
"$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "ci.sh: $python is $("$python" -V 2>&1); pendulab needs Python >= 3.11" >&2; exit 1; }

if [ -z "${PENDULAB_SERVER_BIN:-}" ]; then
  target="${CARGO_TARGET_DIR:-target}"
  case "$target" in /*) ;; *) target="$root/$target" ;; esac
  echo "== building the server (cargo build --workspace --bins --examples)"
  (cd "$root" && cargo build --workspace --bins --examples --locked)
  export PENDULAB_SERVER_BIN="$target/debug/pendulab-server"
fi
export PENDULAB_CLI_BIN="${PENDULAB_CLI_BIN:-$(dirname "$PENDULAB_SERVER_BIN")/pendulab}"
[ -x "$PENDULAB_SERVER_BIN" ] || { echo "ci.sh: no server binary at $PENDULAB_SERVER_BIN" >&2; exit 1; }

start=$(date +%s)
if [ ! -x "$venv/bin/python" ]; then
  echo "== venv at $venv ($("$python" -V 2>&1))"
  "$python" -m venv "$venv"
fi
echo "== pip install clients/python[test] (builds pendulab.core: cargo, release, the module's crates)"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
  -c "$here/constraints.txt" "$here[test]"
echo "== installed in $(( $(date +%s) - start )) s: $("$venv/bin/python" -m pip freeze --disable-pip-version-check \
  | grep -iE '^(httpx|websockets|numpy|eclipse-zenoh|control|scipy|matplotlib|pandas|gymnasium|ray|pytest)==' | tr '\n' ' ')"

echo "== pytest (server: $PENDULAB_SERVER_BIN)"
cd "$here"
# The src/ layout keeps the source tree off sys.path: the tests import the installed package.
exec "$venv/bin/python" -m pytest -p no:cacheprovider -q tests
