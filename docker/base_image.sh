#!/usr/bin/env bash
# A Debian 12 base image with python3, python3-venv and mosquitto, made from Debian's
# packages (mmdebstrap) for machines that reach no image registry; on one that does,
# the Dockerfile's default BASE (the official python slim image) needs none of this.
#
#   docker/base_image.sh [IMAGE]      # default localhost/netsusp-base:bookworm
#
# The root file system is cached as .cache/docker/<suite>-base.tar (about 230 MB):
# a second run only re-imports it, or does nothing when the image exists.
# Needs root (mmdebstrap's default mode and podman here), mmdebstrap and podman.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
image="${1:-localhost/netsusp-base:bookworm}"
suite="${NETSUSP_BASE_SUITE:-bookworm}"
# python3-venv: ensurepip for the builder stage's venv; mosquitto: the compose broker
packages="python3,python3-venv,mosquitto"
cache="${NETSUSP_DOCKER_CACHE:-$root/.cache/docker}"
tarball="$cache/$suite-base.tar"
"$root/scripts/podman_setup.sh" >/dev/null
if podman image exists "$image"; then
  echo "base_image.sh: $image exists"
  exit 0
fi
mkdir -p "$cache"
if [ ! -s "$tarball" ]; then
  echo "base_image.sh: mmdebstrap $suite ($packages) -> $tarball"
  # minbase: no man pages, no recommends; the apt lists are dropped (the image's
  # users run apt-get update first, as with any slim image)
  mmdebstrap --quiet --format=tar --variant=minbase --include="$packages" \
    --customize-hook='rm -rf "$1"/var/lib/apt/lists/* "$1"/var/cache/apt/*.bin' \
    "$suite" "$tarball.part"
  mv "$tarball.part" "$tarball"
fi
echo "base_image.sh: podman import $tarball $image"
podman import --quiet "$tarball" "$image" >/dev/null
