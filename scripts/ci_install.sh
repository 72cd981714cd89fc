#!/usr/bin/env bash
# Installs (only what is missing) every system package the tests need, then
# builds the cached VM image used by scripts/vcan_vm.sh.  Non-interactive;
# meant for .ci/run (root) but harmless to re-run: the second run does nothing.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
export DEBIAN_FRONTEND=noninteractive

# package -> a file that proves it is installed
declare -A probe=(
  [qemu-system-x86]=/usr/bin/qemu-system-x86_64
  [busybox-static]=/bin/busybox
  [cpio]=/usr/bin/cpio
  [kmod]=/usr/bin/kmod
  [can-utils]=/usr/bin/candump
  [iproute2]=/usr/sbin/ip
  [mosquitto]=/usr/sbin/mosquitto       # the MQTT telemetry tests' broker
  [tmux]=/usr/bin/tmux                  # netsusp monitor is tested in a tmux pane
  [chromium]=/usr/bin/chromium          # report.html rendered headless to a PNG
  [fonts-dejavu-core]=/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf
  [podman]=/usr/bin/podman              # the docker/ test (tests/test_docker.py)
  [runc]=/usr/sbin/runc
  [mmdebstrap]=/usr/bin/mmdebstrap      # its base image: no registry is reachable
)
missing=()
for pkg in "${!probe[@]}"; do
  if ! dpkg-query -W -f='${Status}\n' "$pkg" 2>/dev/null | grep -q '^install ok installed$' \
     || [ ! -e "${probe[$pkg]}" ]; then
    missing+=("$pkg")
  fi
done

if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "ci_install.sh: missing packages: ${missing[*]}; run as root or: apt-get install ${missing[*]}" >&2
    exit 1
  fi
  echo "ci_install.sh: installing ${missing[*]}"
  apt-get update -qq
  # busybox (dynamic) conflicts with busybox-static; apt resolves it by replacing.
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
else
  echo "ci_install.sh: system packages already installed"
fi

"$here/vm/build_vm_image.sh"
