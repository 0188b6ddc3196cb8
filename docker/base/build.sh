#!/usr/bin/env bash
# Makes the lab's base image, pendulab-base:bookworm, from Debian's own mirror with
# debootstrap, for machines that can reach no container registry. A user who can pull
# debian:bookworm-slim never needs it.
#
#   sudo docker/base/build.sh            # once; later calls return at once
#   PENDULAB_BASE_REBUILD=1 docker/base/build.sh   # make it again (a new point release)
#
# Needs root (debootstrap chroots and creates device nodes), debootstrap (installed with
# apt-get when missing) and a Debian mirror (DEBIAN_MIRROR, default deb.debian.org).
# The image is the minbase variant: Debian's required packages and apt, with bash (the
# servers' HEALTHCHECK speaks HTTP through bash's /dev/tcp) and passwd (useradd for the
# images' non-root users).
set -euo pipefail

IMAGE=${PENDULAB_BASE_IMAGE:-pendulab-base:bookworm}
SUITE=bookworm
MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}

if [[ -z ${PENDULAB_BASE_REBUILD:-} ]] && docker image inspect "$IMAGE" >/dev/null 2>&1; then
  echo "base image $IMAGE: present"
  exit 0
fi

[[ $(id -u) == 0 ]] || { echo "debootstrap needs root" >&2; exit 1; }
if ! command -v debootstrap >/dev/null; then
  echo "base image $IMAGE: installing debootstrap (apt-get)"
  apt-get install -y -qq debootstrap >/dev/null ||
    { apt-get update -qq && apt-get install -y -qq debootstrap >/dev/null; }
fi

root=$(mktemp -d "${TMPDIR:-/tmp}/pendulab-base.XXXXXX")
trap 'rm -rf --one-file-system "$root"' EXIT

start=$SECONDS
echo "base image $IMAGE: debootstrap --variant=minbase $SUITE from $MIRROR"
debootstrap --variant=minbase "$SUITE" "$root" "$MIRROR" >"$root.log" 2>&1 || {
  tail -n 30 "$root.log" >&2
  echo "debootstrap failed (full log: $root.log)" >&2
  exit 1
}
rm -f "$root.log"

# What an image never reads again: the package lists and the downloaded .debs (apt-get
# update brings the lists back for whoever derives from it), documentation, and the
# locales of a C-locale server.
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb \
       "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* \
       "$root"/usr/share/locale/* "$root"/var/log/*.log "$root"/var/log/apt/*
# The host's resolver and hostname must not ship in the image: docker writes its own.
: >"$root/etc/resolv.conf"
: >"$root/etc/hostname"

tar --numeric-owner --xattrs -C "$root" -c . |
  docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["bash"]' \
    --message "debootstrap --variant=minbase $SUITE $MIRROR" \
    - "$IMAGE" >/dev/null

size=$(docker image inspect --format '{{.Size}}' "$IMAGE")
echo "base image $IMAGE: made in $((SECONDS - start)) s, $((size / 1000000)) MB"
