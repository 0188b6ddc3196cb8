#!/usr/bin/env bash
# Builds the lab's three images from binaries made on this host (no toolchain, and no
# registry unless the base image has to be pulled):
#
#   pendulab-server:TAG     pendulab-server
#   pendulab-emulator:TAG   `pendulab emulate-device` (a rig that speaks the device link)
#   pendulab-zenohd:1.10.2  the zenoh router, zenohd from crates.io
#
#   docker/build-images.sh                          # release binaries, FROM debian:bookworm-slim
#   docker/build-images.sh --base pendulab-base:bookworm   # no registry: a local base image
#   docker/build-images.sh --profile debug --base pendulab-base:bookworm   # CI
#
# --profile release|debug (PROFILE): which cargo profile's binaries go in. release runs
#   `cargo build --release` of the two binaries; debug runs `cargo build --workspace
#   --bins --examples`, the feature set `cargo test --workspace` has already built them with (a
#   no-op then, where `-p` would rebuild tokio, hyper and zenoh with other features).
# --base IMAGE (BASE_IMAGE): the image everything is built FROM. pendulab-base:bookworm
#   is made here first if missing (docker/base/build.sh: debootstrap, needs root).
# --tag TAG (PENDULAB_TAG): the tag of the server and emulator images [release: latest,
#   debug: debug].
# --no-cargo: take the binaries already in target/PROFILE (CARGO_TARGET_DIR/PROFILE),
#   build nothing.
#
# The binaries link against the host's glibc, so the host must be Debian bookworm (or
# have an older glibc). Debug info is stripped on the way into the images.
set -euo pipefail
cd "$(dirname "$0")/.."

profile=${PROFILE:-release}
base=${BASE_IMAGE:-debian:bookworm-slim}
tag=${PENDULAB_TAG:-}
cargo_build=1
while (($#)); do
  case $1 in
    --profile) profile=$2; shift 2 ;;
    --base) base=$2; shift 2 ;;
    --tag) tag=$2; shift 2 ;;
    --no-cargo) cargo_build=; shift ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
done
case $profile in
  release) tag=${tag:-latest} ;;
  debug) tag=${tag:-debug} ;;
  *) echo "--profile must be release or debug, not $profile" >&2; exit 2 ;;
esac
zenohd_version=1.10.2
# Where cargo puts the binaries, as cargo itself reads it.
target_dir=${CARGO_TARGET_DIR:-target}
start=$SECONDS

if [[ $base == pendulab-base:bookworm ]]; then
  docker/base/build.sh
fi

if [[ -n $cargo_build ]]; then
  if [[ $profile == release ]]; then
    cargo build --release --locked -p pendulab-server -p pendulab-cli --bins
  else
    cargo build --locked --workspace --bins --examples
  fi
fi
for bin in pendulab-server pendulab; do
  [[ -x $target_dir/$profile/$bin ]] || {
    echo "$target_dir/$profile/$bin is missing: build it, or drop --no-cargo" >&2
    exit 1
  }
done
zenohd=$(docker/router/build-zenohd.sh)

ctx=$(mktemp -d "${TMPDIR:-/tmp}/pendulab-images.XXXXXX")
trap 'rm -rf "$ctx"' EXIT
mkdir -p "$ctx/server/bin" "$ctx/router"
for bin in pendulab-server pendulab; do
  objcopy --strip-debug "$target_dir/$profile/$bin" "$ctx/server/bin/$bin"
done
cp "$zenohd" "$ctx/router/zenohd"

revision=$(git rev-parse --short=12 HEAD 2>/dev/null || echo unknown)
labels=(--label "org.opencontainers.image.revision=$revision"
        --label "org.opencontainers.image.source=pendulab"
        --label "pendulab.profile=$profile" --label "pendulab.base=$base")
build() { # TAG DOCKERFILE CONTEXT [ARGS…]
  local image=$1 file=$2 dir=$3
  shift 3
  echo "== $image (FROM $base)"
  local before
  before=$(docker image inspect --format '{{.Id}}' "$image" 2>/dev/null || true)
  # The classic builder's deprecation notice (no buildx here) is noise; a failure shows
  # everything.
  if ! docker build --quiet --build-arg "BASE_IMAGE=$base" "${labels[@]}" -f "$file" -t "$image" \
      "$@" "$dir" >"$ctx/build.log" 2>&1; then
    cat "$ctx/build.log" >&2
    exit 1
  fi
  # The image this tag named before: gone with the tag, unless a container still uses it.
  if [[ -n $before && $before != $(docker image inspect --format '{{.Id}}' "$image") ]]; then
    docker rmi "$before" >/dev/null 2>&1 || true
  fi
}
build "pendulab-server:$tag" docker/Dockerfile "$ctx/server" --target server
build "pendulab-emulator:$tag" docker/Dockerfile "$ctx/server" --target emulator
build "pendulab-zenohd:$zenohd_version" docker/router/Dockerfile "$ctx/router"

# The binaries run in the base image's glibc, or this fails here and not in the lab.
docker run --rm --entrypoint pendulab-server "pendulab-server:$tag" --version
docker run --rm --entrypoint pendulab "pendulab-emulator:$tag" --version
docker run --rm "pendulab-zenohd:$zenohd_version" --version | tail -n 1

for image in "pendulab-server:$tag" "pendulab-emulator:$tag" "pendulab-zenohd:$zenohd_version"; do
  size=$(docker image inspect --format '{{.Size}}' "$image")
  printf '%-28s %4d MB\n' "$image" "$((size / 1000000))"
done
echo "images built in $((SECONDS - start)) s"
