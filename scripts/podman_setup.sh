#!/usr/bin/env bash
# Makes podman usable on this project's machines (docker/containers.conf says why):
# installs docker/containers.conf as a containers.conf drop-in. Idempotent: writes only
# when the drop-in is missing or differs. As root only (podman here runs as root); a
# non-root caller is told how to use the file through CONTAINERS_CONF instead.
#
#   scripts/podman_setup.sh           # then: podman info --format '{{.Host.OCIRuntime.Name}}'
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd -P)"
source_conf="$root/docker/containers.conf"
dropin_dir="${NETSUSP_CONTAINERS_CONF_D:-/etc/containers/containers.conf.d}"
dropin="$dropin_dir/50-netsusp.conf"
if ! command -v podman >/dev/null; then
  echo "podman_setup.sh: podman is not installed (apt-get install podman runc)" >&2
  exit 1
fi
if [ -f "$dropin" ] && cmp -s "$source_conf" "$dropin"; then
  echo "podman_setup.sh: $dropin is up to date"
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "podman_setup.sh: not root, $dropin not written; use: export CONTAINERS_CONF=$source_conf" >&2
  exit 1
fi
mkdir -p "$dropin_dir"
cp "$source_conf" "$dropin.tmp"
mv "$dropin.tmp" "$dropin"
echo "podman_setup.sh: wrote $dropin"
