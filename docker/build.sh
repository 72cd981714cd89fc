#!/usr/bin/env bash
# Builds netsusp's two images with podman, on a machine with or without an image registry:
#
#   docker/build.sh                          # BASE from Debian's packages (docker/base_image.sh)
#   BASE=python:3.11-slim docker/build.sh    # where a registry is reachable
#
# 1. scripts/podman_setup.sh (the containers.conf this project's machines need);
# 2. without BASE: docker/base_image.sh makes localhost/netsusp-base:bookworm (cached);
# 3. docker/wheels.sh fetches the wheels for the base image's own python3 version;
# 4. podman build of the runtime image ($NETSUSP_IMAGE, default localhost/netsusp:latest)
#    and of the broker ($NETSUSP_MOSQUITTO_IMAGE, default localhost/netsusp-mosquitto:latest).
# --network host: only the mosquitto stage of an official slim base uses it (apt-get).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
image="${NETSUSP_IMAGE:-localhost/netsusp:latest}"
mosquitto_image="${NETSUSP_MOSQUITTO_IMAGE:-localhost/netsusp-mosquitto:latest}"
"$root/scripts/podman_setup.sh" || echo "build.sh: podman_setup.sh failed; going on with podman's own configuration" >&2
if [ -z "${BASE:-}" ]; then
  BASE=localhost/netsusp-base:bookworm
  "$root/docker/base_image.sh" "$BASE"
fi
# the wheels must match the image's interpreter, not the host's
pyver="$(podman run --rm --network none "$BASE" python3 -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
"$root/docker/wheels.sh" "$pyver"
cd "$root"
for target in runtime mosquitto; do
  tag="$image"; [ "$target" = mosquitto ] && tag="$mosquitto_image"
  echo "build.sh: podman build --target $target -t $tag (BASE=$BASE, python $pyver)"
  podman build --quiet --network host --ignorefile docker/Dockerfile.dockerignore \
    -f docker/Dockerfile --target "$target" --build-arg BASE="$BASE" -t "$tag" . >/dev/null
done
echo "build.sh: built $image and $mosquitto_image"
