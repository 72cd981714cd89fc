#!/usr/bin/env bash
# Runs CMD inside a throwaway qemu VM whose kernel has real SocketCAN.
#
#   scripts/vcan_vm.sh CMD [ARG...]
#
# Inside the VM: vcan0 and vcan1 up, lo up, the host's / visible read-only,
# the repo read-write at its host path, tmpfs on /tmp, /run and /dev/shm,
# cwd = the caller's cwd if inside the repo, else the repo root, stdin = /dev/null,
# NETSUSP_IN_VM=1, the wall clock set from the host's (within ~50 ms).  CMD's stdout/stderr stream to this script's stdout/stderr (the
# kernel console goes to .cache/vm/last-console.log instead); the exit status is
# CMD's, 124 on timeout, 125 if the VM failed before reporting one.
#
# Environment passed into the VM: PATH HOME VIRTUAL_ENV PYTHONPATH CI LANG LC_ALL TZ
# MPLCONFIGDIR, every NETSUSP_* and CAN_*, and the names listed in NETSUSP_VM_ENV.
# Knobs (all optional):
#   NETSUSP_VM_MEM=2048        guest memory, MiB        NETSUSP_VM_CPUS=2  vCPUs
#   NETSUSP_VM_TIMEOUT=1200    seconds from start; then the VM is killed, exit 124
#   NETSUSP_VM_VCANS="vcan0 vcan1"   interfaces created and raised before CMD
#   NETSUSP_VM_TIMING=1        print boot-to-command / command / total seconds to stderr
#   NETSUSP_VM_RO_DIRS=.venv   project subdirs served read-only from the cached share
#   NETSUSP_VM_CACHE           image cache (default <repo>/.cache/vm)
#   NETSUSP_VM_KERNEL, NETSUSP_VM_KERNEL_ARGS, NETSUSP_VM_CPU_MODEL (max),
#   NETSUSP_VM_ROOT_9P_OPTS, NETSUSP_VM_PROJECT_9P_OPTS   for debugging (docs/vm.md)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
root="$(cd "$here/.." && pwd -P)"
cache="${NETSUSP_VM_CACHE:-$root/.cache/vm}"
me="vcan_vm.sh"

die() { echo "$me: error: $1" >&2; exit "${2:-125}"; }

if [ "$#" -eq 0 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
  sed -n '2,/^set -euo/{/^#/s/^# \{0,1\}//p}' "$0" >&2
  [ "$#" -eq 0 ] && exit 2 || exit 0
fi

mem="${NETSUSP_VM_MEM:-2048}"
cpus="${NETSUSP_VM_CPUS:-2}"
tmo="${NETSUSP_VM_TIMEOUT:-1200}"
vcans="${NETSUSP_VM_VCANS:-vcan0 vcan1}"
[[ "$mem" =~ ^[0-9]+$ ]] || die "NETSUSP_VM_MEM must be MiB (a number), got '$mem'" 2
[[ "$cpus" =~ ^[0-9]+$ ]] || die "NETSUSP_VM_CPUS must be a number, got '$cpus'" 2
[[ "$tmo" =~ ^[0-9]+$ ]] || die "NETSUSP_VM_TIMEOUT must be seconds (a number), got '$tmo'" 2
[[ "$vcans" =~ ^[A-Za-z0-9_\ ]*$ ]] || die "NETSUSP_VM_VCANS must be interface names, got '$vcans'" 2
ro_dirs="${NETSUSP_VM_RO_DIRS-.venv}"
for d in $ro_dirs; do
  [[ "$d" =~ ^[A-Za-z0-9_.][A-Za-z0-9_./-]*$ && "$d" != *..* ]] \
    || die "NETSUSP_VM_RO_DIRS must list project-relative directories, got '$d'" 2
done

qemu="$(command -v qemu-system-x86_64 || true)"
[ -n "$qemu" ] || die "qemu-system-x86_64 not found: apt-get install qemu-system-x86 (or run scripts/ci_install.sh as root)"
[ -x /bin/bash ] || die "the VM runs CMD with the host's /bin/bash, which is missing"

# Build the image on first use (its progress lines go to stderr, never to CMD's stdout).
"$here/vm/build_vm_image.sh" --quiet >&2 || die "building the VM image failed (scripts/vm/build_vm_image.sh)"

# cwd inside the VM
cwd="$(pwd -P)"
case "$cwd/" in
  "$root"/*) ;;
  *) cwd="$root" ;;
esac

tmpbase="${TMPDIR:-/tmp}"
# Run directories of harnesses that were killed (SIGKILL leaves them): each live run
# holds a lock on its .lock file, so one whose lock is free is stale.
for d in "$tmpbase"/netsusp-vm.*; do
  [ -f "$d/.lock" ] || continue
  if flock -n "$d/.lock" true 2>/dev/null; then rm -rf "$d"; fi
done
run="$(mktemp -d "$tmpbase/netsusp-vm.XXXXXX")"
exec {lockfd}>"$run/.lock.new"
flock -n "$lockfd"
mv "$run/.lock.new" "$run/.lock"   # appears only once locked
qpid=""
# shellcheck disable=SC2317  # invoked by the EXIT trap
cleanup() {
  if [ -n "$qpid" ] && kill -0 "$qpid" 2>/dev/null; then
    kill -TERM "$qpid" 2>/dev/null || true
    for _ in 1 2 3 4 5 6 7 8 9 10; do kill -0 "$qpid" 2>/dev/null || break; sleep 0.2; done
    kill -KILL "$qpid" 2>/dev/null || true
    wait "$qpid" 2>/dev/null || true
  fi
  [ -f "$run/console.log" ] && cp -f "$run/console.log" "$cache/last-console.log" 2>/dev/null
  rm -rf "$run"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
trap 'exit 129' HUP

# --- what the VM's /init reads (config) and runs (cmd.sh) -------------------
sq() { printf "'%s'" "${1//\'/\'\\\'\'}"; }   # single-quote for busybox sh
{
  echo "PROJECT=$(sq "$root")"
  echo "VCANS=$(sq "$vcans")"
  # Host root: read-only, page-cached (cache=loose) since it does not change under a
  # short-lived VM.  Project: no cache, so host and VM see each other's writes at once.
  echo "ROOT_OPTS=$(sq "${NETSUSP_VM_ROOT_9P_OPTS:-msize=262144,cache=loose}")"
  echo "PROJECT_OPTS=$(sq "${NETSUSP_VM_PROJECT_9P_OPTS:-msize=262144}")"
  # Project subdirectories served from the cached read-only share (fast imports);
  # writes to them fail inside the VM.
  echo "RO_DIRS=$(sq "$ro_dirs")"
} >"$run/config"

names=(PATH HOME VIRTUAL_ENV PYTHONPATH CI LANG LC_ALL TZ MPLCONFIGDIR)
while IFS= read -r n; do
  case "$n" in NETSUSP_*|CAN_*) names+=("$n") ;; esac
done < <(compgen -e)
# shellcheck disable=SC2206
[ -n "${NETSUSP_VM_ENV:-}" ] && names+=(${NETSUSP_VM_ENV})
{
  echo '# generated by scripts/vcan_vm.sh'
  for n in "${names[@]}"; do
    [[ "$n" =~ ^[A-Za-z_][A-Za-z0-9_]*$ ]] || continue
    [ -n "${!n+x}" ] || continue
    printf 'export %s=%q\n' "$n" "${!n}"
  done
  echo 'export NETSUSP_IN_VM=1'
  # HOME is read-only in the VM: give matplotlib a persistent writable config/font
  # cache (building the font cache costs ~20 s under emulation) unless one is set.
  if [ -z "${MPLCONFIGDIR+x}" ]; then
    case "$cache/" in
      "$root"/*) mkdir -p "$cache/mplconfig"; printf 'export MPLCONFIGDIR=%q\n' "$cache/mplconfig" ;;
      *) echo 'export MPLCONFIGDIR=/tmp/matplotlib' ;;
    esac
  fi
  # The guest's clock comes from the emulated CMOS clock at boot, in whole seconds (up to
  # ~1 s off the host's: bus.log time stamps are the VM's).  The host writes its own time
  # to "clock" every 50 ms until the guest says it has set its clock from it (GNU date of
  # the host root; a torn or missing read leaves the clock as it is).
  echo 'read -r t </run/netsusp-vm/clock 2>/dev/null && [[ "$t" =~ ^[0-9]+\.[0-9]+$ ]] && date -s "@$t" >/dev/null 2>&1'
  echo ': >/run/netsusp-vm/clock_set'
  printf 'cd -- %q || exit 125\n' "$cwd"
  printf 'exec'; printf ' %q' "$@"; printf '\n'
} >"$run/cmd.sh"
: >"$run/stdout"; : >"$run/stderr"

# the uncompressed PVH kernel boots 2-5 s faster than the bzImage under TCG
kernel="${NETSUSP_VM_KERNEL:-}"
if [ -z "$kernel" ]; then
  if [ -s "$cache/vmlinux" ]; then kernel="$cache/vmlinux"; else kernel="$cache/vmlinuz"; fi
fi

append="console=ttyS0 quiet loglevel=3 panic=-1 mitigations=off rdinit=/init"
append+=" random.trust_cpu=on cryptomgr.notests i8042.noaux i8042.nokbd i8042.nopnp"
append+="${NETSUSP_VM_KERNEL_ARGS:+ $NETSUSP_VM_KERNEL_ARGS}"

# qemu splits -fsdev options at commas: a literal comma is written twice
q_run="${run//,/,,}" q_root="${root//,/,,}"
# setpriv --pdeathsig: if this script dies (even by SIGKILL) the kernel kills qemu.
pdeath=()
if command -v setpriv >/dev/null 2>&1; then pdeath=(setpriv --pdeathsig KILL --); fi

t0="$EPOCHREALTIME"
"${pdeath[@]}" "$qemu" \
  -accel tcg -machine pc -cpu "${NETSUSP_VM_CPU_MODEL:-max}" -m "$mem" -smp "$cpus" \
  -nodefaults -no-user-config -display none -no-reboot \
  -serial "file:$run/console.log" \
  -kernel "$kernel" -initrd "$cache/initramfs.cpio.gz" -append "$append" \
  -fsdev "local,id=vmrun,path=$q_run,security_model=none" \
  -device virtio-9p-pci,fsdev=vmrun,mount_tag=vmrun \
  -fsdev "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap" \
  -device virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot \
  -fsdev "local,id=project,path=$q_root,security_model=none,multidevs=remap" \
  -device virtio-9p-pci,fsdev=project,mount_tag=project \
  </dev/null >"$run/qemu.log" 2>&1 &
qpid=$!

# --- stream stdout/stderr while the VM runs; enforce the timeout ----------
# shellcheck disable=SC2034  # set through printf -v in pump
off_out=0 off_err=0
pump() {  # file fd offset-variable
  local size
  size="$(stat -c %s "$1" 2>/dev/null)" || return 0
  local off="${!3}"
  if [ "$size" -gt "$off" ]; then
    dd if="$1" bs=65536 iflag=skip_bytes,count_bytes skip="$off" count=$((size - off)) \
      status=none >&"$2" || true
    printf -v "$3" %s "$size"
  fi
}
timed_out=0 t_started=""
deadline=$(( ${t0%.*} + tmo ))
while kill -0 "$qpid" 2>/dev/null; do
  pump "$run/stdout" 1 off_out
  pump "$run/stderr" 2 off_err
  if [ -z "$t_started" ] && [ -s "$run/started" ]; then t_started="$EPOCHREALTIME"; fi
  clock_set=0; [ -e "$run/clock_set" ] && clock_set=1
  [ "$clock_set" = 1 ] || echo "$EPOCHREALTIME" >"$run/clock"   # the guest's clock (cmd.sh)
  if [ "${EPOCHREALTIME%.*}" -ge "$deadline" ]; then
    timed_out=1
    kill -TERM "$qpid" 2>/dev/null || true
    for _ in 1 2 3 4 5 6 7 8 9 10; do kill -0 "$qpid" 2>/dev/null || break; sleep 0.2; done
    kill -KILL "$qpid" 2>/dev/null || true
    break
  fi
  if [ -z "$t_started" ] || [ "$clock_set" = 0 ]; then sleep 0.05; else sleep 0.2; fi
done
qrc=0
wait "$qpid" || qrc=$?
qpid=""
t_end="$EPOCHREALTIME"
pump "$run/stdout" 1 off_out
pump "$run/stderr" 2 off_err

if [ "${NETSUSP_VM_TIMING:-0}" = 1 ] && [ -n "$t_started" ]; then
  awk -v a="$t0" -v b="$t_started" -v c="$t_end" -v g="$(cat "$run/started")" \
      -v f="$(cat "$run/finished" 2>/dev/null || echo nan)" 'BEGIN {
    printf "%s: timing: boot-to-command %.2f s (guest kernel uptime %.2f s), command %.2f s, total %.2f s\n",
      "vcan_vm.sh", b - a, g, f - g, c - a }' >&2
fi

if [ "$timed_out" -eq 1 ]; then
  echo "$me: timeout: VM killed after ${tmo} s (NETSUSP_VM_TIMEOUT); console log: $cache/last-console.log" >&2
  exit 124
fi
if [ -s "$run/init_error" ]; then
  die "VM init failed: $(head -n1 "$run/init_error") (console log: $cache/last-console.log)"
fi
if [ ! -s "$run/rc" ] && sig="$(sed -n 's/.*terminating on signal \([0-9]*\).*/\1/p' "$run/qemu.log" | head -n1)" \
   && [ -n "$sig" ]; then
  echo "$me: interrupted: qemu got signal $sig" >&2
  exit $((128 + sig))
fi
if [ ! -s "$run/rc" ]; then
  qmsg="$(grep -v '^$' "$run/qemu.log" | tail -n1 || true)"
  die "VM ended (qemu status $qrc) without reporting CMD's exit code${qmsg:+: $qmsg} (console log: $cache/last-console.log)"
fi
rc="$(cat "$run/rc")"
[[ "$rc" =~ ^[0-9]+$ ]] || die "bad exit code '$rc' from the VM"
exit "$rc"
