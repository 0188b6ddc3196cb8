#!/usr/bin/env bash
# The dashboard's browser tests, as .ci/run calls them: Debian's chromium (installed with
# apt-get when missing; CI runs as root) driven by PyPI's playwright from a venv with the
# versions constraints.txt pins, against the real pendulab-server binary
# (PENDULAB_SERVER_BIN, else $CARGO_TARGET_DIR or target/, debug). PYTHON picks the
# interpreter (>= 3.11). Screenshots and the heap figures land in target/web-artifacts/.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"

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

python="${PYTHON:-}"
if [ -z "$python" ]; then
  for candidate in python3.11 python3 python; do
    if command -v "$candidate" >/dev/null 2>&1; then python="$candidate"; break; fi
  done
fi
[ -n "$python" ] || { echo "ci.sh: no python3 on PATH" >&2; exit 1; }
"$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
  || { echo "ci.sh: $python is $("$python" -V 2>&1); the browser tests need Python >= 3.11" >&2; exit 1; }

target="${CARGO_TARGET_DIR:-target}"
case "$target" in /*) ;; *) target="$root/$target" ;; esac
if [ -z "${PENDULAB_SERVER_BIN:-}" ]; then
  export PENDULAB_SERVER_BIN="$target/debug/pendulab-server"
fi
if [ ! -x "$PENDULAB_SERVER_BIN" ]; then
  # `--workspace --bins --examples`: the feature set `cargo test --workspace` builds, where
  # `-p pendulab-server` alone would rebuild tokio and zenoh with other features.
  echo "== building pendulab-server (cargo build --workspace --bins --examples)"
  (cd "$root" && cargo build --workspace --bins --examples --locked)
fi

# The wheel carries its own node driver; the browser is Debian's, never a download.
export PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1
venv="$target/web-venv"
start=$(date +%s)
if [ ! -x "$venv/bin/python" ]; then
  echo "== venv at $venv ($("$python" -V 2>&1))"
  "$python" -m venv "$venv"
fi
echo "== pip install playwright pytest pytest-timeout (constraints.txt)"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
  -c "$here/constraints.txt" playwright pytest pytest-timeout
echo "== installed in $(( $(date +%s) - start )) s: $("$venv/bin/python" -m pip freeze --disable-pip-version-check \
  | grep -iE '^(playwright|pytest|pytest-timeout|greenlet)==' | tr '\n' ' ')"

/usr/bin/chromium --version 2>/dev/null
echo "== browser tests (server: $PENDULAB_SERVER_BIN)"
cd "$here"
# No bytecode next to the sources: the tree stays as checked out.
export PYTHONDONTWRITEBYTECODE=1
exec "$venv/bin/python" -m pytest -v --durations=0 test_units.py test_dashboard.py test_identify.py test_sites.py
