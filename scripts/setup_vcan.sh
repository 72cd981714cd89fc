#!/usr/bin/env bash
# Creates and raises a virtual CAN interface (idempotent).
#
#   scripts/setup_vcan.sh [--strict] [NAME]      NAME defaults to vcan0
#
# Exit status: 0 = NAME exists and is up, or this kernel has no SocketCAN at all (one
# line says so: make run and scripts/vcan_vm.sh then boot a VM kernel that has it);
# with --strict the latter is status 2; 1 = other error.
# Works on the host (when its kernel has vcan) and inside the VM of vcan_vm.sh.
set -euo pipefail

strict_rc=0
if [ "${1:-}" = "--strict" ]; then strict_rc=2; shift; fi
name="${1:-vcan0}"
me="setup_vcan.sh"
export PATH="$PATH:/usr/sbin:/sbin"

if ! [[ "$name" =~ ^[A-Za-z0-9_.-]{1,15}$ ]]; then
  echo "$me: error: '$name' is not a valid interface name" >&2
  exit 1
fi
command -v ip >/dev/null || { echo "$me: error: 'ip' not found (apt-get install iproute2)" >&2; exit 1; }

no_socketcan() {
  # One clear line. Exit 0 by default so that `scripts/setup_vcan.sh && make run` works
  # here too (make run then uses the VM by itself); --strict makes it an error (2).
  echo "$me: this kernel ($(uname -r)) has no SocketCAN (vcan); make run and scripts/vcan_vm.sh CMD... use a qemu VM that has it" >&2
  exit "$strict_rc"
}

if ! ip link show dev "$name" >/dev/null 2>&1; then
  # vcan may be built in, loaded already, or loadable; a failing modprobe is not fatal yet
  modprobe vcan 2>/dev/null || true
  if ! err="$(ip link add dev "$name" type vcan 2>&1)"; then
    case "$err" in
      *"Unknown device type"*|*"Operation not supported"*|*"not supported"*) no_socketcan ;;
      *"File exists"*) ;;  # created concurrently
      *) echo "$me: error: ip link add dev $name type vcan: $err" >&2; exit 1 ;;
    esac
  fi
fi

if ! err="$(ip link set dev "$name" up 2>&1)"; then
  echo "$me: error: ip link set dev $name up: $err" >&2
  exit 1
fi
echo "$me: $name is up"
