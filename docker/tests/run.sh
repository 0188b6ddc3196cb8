#!/usr/bin/env bash
# The container lab under faults: builds the images, brings docker/compose.yaml up under
# a project name of its own, runs docker/tests/lab.py against it from the host, and takes
# it down (volumes included) whatever happens. No docker engine: SKIPPED, exit 0.
#
#   docker/tests/run.sh                    # debug binaries (what `cargo test` built)
#   PROFILE=release docker/tests/run.sh
#
# PROFILE (debug): whose binaries go into the images; PENDULAB_TAG (the profile, latest for
# release) the images' tag, so runs on one engine keep apart. BASE_IMAGE (pendulab-base:bookworm,
# made here with debootstrap when missing): the images' base. PENDULAB_NO_CARGO=1: take
# the binaries in target/PROFILE as they are. The zenoh client runs in a venv under
# target/ (eclipse-zenoh from PyPI, the version of the lab's router), with playwright
# driving Debian's /usr/bin/chromium for the dashboard check.
# Then the TLS variant (docker/compose.tls.yaml, checks in docker/tests/tls.py) with the
# same images. The last line is `N passed, M failed` over both; any failure exits 1.
set -euo pipefail
cd "$(dirname "$0")/../.."
start=$SECONDS

if ! docker info >/dev/null 2>&1; then
  echo "SKIPPED: no docker engine (docker info failed)"
  exit 0
fi
# Before the checks, anything that fails is one failed check, with the summary line.
fail() {
  echo "FAIL $*"
  echo "0 passed, 1 failed"
  exit 1
}
if docker compose version >/dev/null 2>&1; then
  compose=(docker compose)
elif command -v docker-compose >/dev/null; then
  compose=(docker-compose)
else
  fail "neither \`docker compose\` nor docker-compose is installed"
fi

profile=${PROFILE:-debug}
base=${BASE_IMAGE:-pendulab-base:bookworm}
case $profile in release) tag=${PENDULAB_TAG:-latest} ;; *) tag=${PENDULAB_TAG:-$profile} ;; esac
docker/build-images.sh --profile "$profile" --base "$base" --tag "$tag" ${PENDULAB_NO_CARGO:+--no-cargo} ||
  fail "the images did not build (docker/build-images.sh, above)"

# An engine that runs under low limits itself cannot raise a container's (runc refuses to
# start it): the nodes then run without an RLIMIT_RTPRIO, under normal scheduling, as
# their /healthz → rt reports.
if ! docker run --rm --ulimit rtprio=99 --ulimit memlock=-1 "$base" true >/dev/null 2>&1; then
  memlock=$(docker run --rm "$base" bash -c 'ulimit -Hl')
  if [[ $memlock == unlimited ]]; then memlock=-1; else memlock=$((memlock * 1024)); fi
  export PENDULAB_RTPRIO=0 PENDULAB_MEMLOCK=$memlock
  echo "the engine cannot grant rtprio 99 and unlimited memlock: the nodes get rtprio 0, memlock $PENDULAB_MEMLOCK"
fi

venv=target/docker-venv
if [[ ! -x $venv/bin/python ]] || ! "$venv/bin/python" -c 'import zenoh, playwright' 2>/dev/null; then
  # playwright (its own driver; the browser is Debian's chromium, never a download) for the
  # dashboard check, at the version the browser tests pin.
  { python3 -m venv "$venv" && PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD=1 "$venv/bin/pip" install --quiet \
      --disable-pip-version-check -c web/tests/constraints.txt eclipse-zenoh==1.10.2 playwright; } ||
    fail "the checks' zenoh client and playwright did not install into $venv"
fi

# Free loopback ports for the published services: fixed per run, so a restarted container
# keeps its port (an ephemeral mapping may move on restart).
read -r router_port rig_a_port rig_b_port < <(python3 - <<'EOF'
import socket
socks = [socket.socket() for _ in range(3)]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))
EOF
)

export PENDULAB_COMPOSE="${compose[*]}"
export PENDULAB_PROJECT=pendulab-test-$$-$RANDOM
export PENDULAB_SERVER_IMAGE=pendulab-server:$tag
export PENDULAB_EMULATOR_IMAGE=pendulab-emulator:$tag
export PENDULAB_ROUTER_IMAGE=pendulab-zenohd:1.10.2
export PENDULAB_ROUTER_PORT=$router_port PENDULAB_RIG_A_PORT=$rig_a_port PENDULAB_RIG_B_PORT=$rig_b_port

# The lab as the checks run it: compose.faults.yaml makes the rigs forgiving of a busy
# machine (see that file).
lab=("${compose[@]}" -f docker/compose.yaml -f docker/tests/compose.faults.yaml -p "$PENDULAB_PROJECT")
teardown() {
  "${lab[@]}" down -v --remove-orphans -t 5 >/dev/null 2>&1 || true
}
trap teardown EXIT

echo "== the lab: project $PENDULAB_PROJECT, router on 127.0.0.1:$router_port, rig-a :$rig_a_port, rig-b :$rig_b_port"
log=target/docker-lab.log
status=0
timeout 900 "$venv/bin/python" docker/tests/lab.py | tee "$log" || status=$?
summary=$(tail -n 1 "$log" | grep -E '^[0-9]+ passed, [0-9]+ failed$') || {
  summary="0 passed, 1 failed"
  echo "lab.py ended without its summary (exit $status)"
  status=1
}
if [[ $status != 0 ]]; then
  # The containers' own words explain a failure; they go before the summary line.
  echo "== compose logs (last lines of each service)"
  "${lab[@]}" logs --no-color --tail 40 2>&1 | tail -n 300 || true
fi
teardown

# The TLS variant: the same images with docker/compose.tls.yaml on top, certificates made
# here by docker/tls/make-certs.sh, under a project of its own.
tls_start=$SECONDS
tls_dir=$PWD/target/docker-tls-certs
rm -rf "$tls_dir"
tls_status=0
if docker/tls/make-certs.sh "$tls_dir" >/dev/null; then
  export PENDULAB_TLS_DIR=$tls_dir
  export PENDULAB_PROJECT=pendulab-tls-$$-$RANDOM
  lab=("${compose[@]}" -f docker/compose.yaml -f docker/tests/compose.faults.yaml -f docker/compose.tls.yaml
       -p "$PENDULAB_PROJECT")
  echo "== the TLS lab: project $PENDULAB_PROJECT, certificates in $tls_dir"
  tls_log=target/docker-tls.log
  timeout 300 "$venv/bin/python" docker/tests/tls.py | tee "$tls_log" || tls_status=$?
  tls_summary=$(tail -n 1 "$tls_log" | grep -E '^[0-9]+ passed, [0-9]+ failed$') || {
    tls_summary="0 passed, 1 failed"
    echo "tls.py ended without its summary (exit $tls_status)"
    tls_status=1
  }
  if [[ $tls_status != 0 ]]; then
    echo "== compose logs of the TLS lab (last lines of each service)"
    "${lab[@]}" logs --no-color --tail 40 2>&1 | tail -n 300 || true
  fi
else
  echo "FAIL the TLS lab's certificates (docker/tls/make-certs.sh, above)"
  tls_summary="0 passed, 1 failed"
  tls_status=1
fi
echo "docker/tests/run.sh: the TLS lab took $((SECONDS - tls_start)) s"
read -r p1 _ f1 _ <<<"$summary"
read -r p2 _ f2 _ <<<"$tls_summary"
echo "docker/tests/run.sh: $((SECONDS - start)) s in all, lab.py exited $status, tls.py exited $tls_status"
echo "$((p1 + p2)) passed, $((f1 + f2)) failed"
[[ $status == 0 && $tls_status == 0 ]]
