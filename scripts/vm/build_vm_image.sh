#!/usr/bin/env bash
# Builds (once) the kernel + initramfs that scripts/vcan_vm.sh boots under qemu.
#
#   scripts/vm/build_vm_image.sh [--quiet] [--force]
#
# Cache (git-ignored): $NETSUSP_VM_CACHE, default <repo>/.cache/vm/
#   vmlinuz             Debian's packaged kernel (has vcan, can-*, 9p, virtio as modules)
#   modules/            only the .ko files the VM needs + load.list (insmod order)
#   initramfs.cpio.gz   busybox-static + modules + scripts/vm/init as /init
#   image.stamp         what the image was built from; a mismatch rebuilds what changed
#
# Idempotent: each step runs only when its output is missing or stale, and prints
# one line.  --quiet prints nothing when the image is already up to date.
# Installs missing tools with apt-get when run as root; otherwise says what to install.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
root="$(cd "$here/../.." && pwd -P)"
cache="${NETSUSP_VM_CACHE:-$root/.cache/vm}"
init_src="$here/init"
format=3   # bump when the layout of the image changes

quiet=0 force=0
for a in "$@"; do
  case "$a" in
    --quiet) quiet=1 ;;
    --force) force=1 ;;
    -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
    *) echo "build_vm_image.sh: unknown argument: $a" >&2; exit 2 ;;
  esac
done

step() { echo "build_vm_image: $*"; }
die() { echo "build_vm_image: error: $*" >&2; exit 1; }

[ -f "$init_src" ] || die "missing $init_src"
mkdir -p "$cache"

# One build at a time (parallel first uses of vcan_vm.sh wait here).
exec 9>"$cache/.build.lock"
flock 9

# Modules to load in the VM (dependencies are added by modprobe --show-depends).
# Optional ones are skipped silently if the kernel lacks them.
modules_required=(virtio_pci 9pnet_virtio 9p vcan can_raw can_bcm can_gw)
modules_optional=(can_isotp can_j1939)

init_sum="$(sha256sum "$init_src" | cut -d' ' -f1)"
busybox_bin=/bin/busybox

up_to_date() {
  [ "$force" -eq 0 ] && [ -s "$cache/vmlinuz" ] && [ -s "$cache/initramfs.cpio.gz" ] \
    && [ -s "$cache/modules/load.list" ] && [ -f "$cache/image.stamp" ] \
    && grep -qx "format=$format" "$cache/image.stamp" \
    && grep -qx "init=$init_sum" "$cache/image.stamp" \
    && { [ -s "$cache/vmlinux" ] || grep -qx "pvh=no" "$cache/image.stamp"; }
}
if up_to_date; then
  [ "$quiet" -eq 1 ] || step "up to date ($(sed -n 's/^kernel=//p' "$cache/image.stamp")) in $cache"
  exit 0
fi

# --- step 1: tools ---------------------------------------------------------
declare -A tool_pkg=(
  [qemu-system-x86_64]=qemu-system-x86 [cpio]=cpio [depmod]=kmod [modprobe]=kmod
  [candump]=can-utils [cansend]=can-utils [dpkg-deb]=dpkg [apt-get]=apt [gzip]=gzip
  [flock]=util-linux
)
need=()
for t in "${!tool_pkg[@]}"; do
  command -v "$t" >/dev/null 2>&1 || PATH="$PATH:/usr/sbin:/sbin" command -v "$t" >/dev/null 2>&1 \
    || need+=("${tool_pkg[$t]}")
done
# the initramfs needs a *static* busybox (package busybox-static, not busybox)
bb_ldd="$(LC_ALL=C ldd "$busybox_bin" 2>&1 || true)"
if [ ! -x "$busybox_bin" ] || [[ "$bb_ldd" != *"not a dynamic executable"* ]]; then
  need+=(busybox-static)
fi
if [ "${#need[@]}" -gt 0 ]; then
  mapfile -t need < <(printf '%s\n' "${need[@]}" | sort -u)
  if [ "$(id -u)" -ne 0 ]; then
    die "missing packages: ${need[*]} (install them: sudo apt-get install ${need[*]}, or run scripts/ci_install.sh as root)"
  fi
  step "installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
else
  step "tools present (qemu, busybox-static, cpio, kmod, can-utils)"
fi
export PATH="$PATH:/usr/sbin:/sbin"

# --- step 2: which kernel --------------------------------------------------
kpkg="${NETSUSP_VM_KERNEL_PKG:-}"
if [ -z "$kpkg" ] && [ "$force" -eq 0 ] && [ -s "$cache/vmlinuz" ] && [ -s "$cache/modules/kver" ]; then
  kpkg="linux-image-$(cat "$cache/modules/kver")"   # already extracted: no apt look-up
fi
kpkg_of_meta() {
  { apt-cache depends linux-image-amd64 2>/dev/null || true; } \
    | sed -n '/^ *Depends: linux-image-[0-9][^ ]*-amd64$/{s/^ *Depends: //p;q;}'
}
if [ -z "$kpkg" ]; then
  kpkg="$(kpkg_of_meta)"
  if [ -z "$kpkg" ] && [ "$(id -u)" -eq 0 ]; then
    apt-get update -qq
    kpkg="$(kpkg_of_meta)"
  fi
  [ -n "$kpkg" ] || die "cannot find the kernel package linux-image-amd64 depends on (run apt-get update as root, or set NETSUSP_VM_KERNEL_PKG)"
fi
kver="${kpkg#linux-image-}"
step "kernel package $kpkg"

# --- step 3: kernel + modules ---------------------------------------------
have_kernel() {
  [ "$force" -eq 0 ] && [ -s "$cache/vmlinuz" ] && [ -s "$cache/modules/load.list" ] \
    && [ "$(cat "$cache/modules/kver" 2>/dev/null)" = "$kver" ]
}
if have_kernel; then
  step "kernel $kver and modules already extracted"
else
  work="$(mktemp -d "$cache/.extract.XXXXXX")"
  trap 'rm -rf "$work"' EXIT
  fetch() { ( cd "$work" && apt-get download -qq "$kpkg" ) >/dev/null 2>"$work/apt.err"; }
  if ! fetch; then
    # stale package lists (the archive moved on): refresh once and look again
    [ "$(id -u)" -eq 0 ] || die "apt-get download $kpkg failed: $(grep -v '^W:' "$work/apt.err" | tail -n1)"
    apt-get update -qq
    if [ -z "${NETSUSP_VM_KERNEL_PKG:-}" ]; then
      kpkg="$(kpkg_of_meta)"; kver="${kpkg#linux-image-}"
      [ -n "$kpkg" ] || die "linux-image-amd64 has no kernel package after apt-get update"
    fi
    fetch || die "apt-get download $kpkg failed: $(grep -v '^W:' "$work/apt.err" | tail -n1)"
  fi
  deb="$(ls "$work"/*.deb)"
  dpkg-deb -x "$deb" "$work/root"
  kroot="$work/root"
  # Debian bookworm (6.1) puts modules in /lib/modules; later releases in /usr/lib/modules.
  if [ -d "$kroot/lib/modules/$kver" ]; then mbase="$kroot"; else mbase="$kroot/usr"; fi
  [ -d "$mbase/lib/modules/$kver" ] || die "no lib/modules/$kver in $kpkg"
  depmod -b "$mbase" "$kver"
  rm -rf "$cache/modules.new"; mkdir -p "$cache/modules.new"
  order=()
  add_deps() {  # $1 module, $2 required(1)/optional(0)
    local out line path
    if ! out="$(modprobe -d "$mbase" -S "$kver" --show-depends "$1" 2>/dev/null)"; then
      [ "$2" -eq 1 ] && die "kernel $kver has no module $1"
      return 0
    fi
    while IFS= read -r line; do
      case "$line" in
        insmod\ *) path="${line#insmod }"; path="${path%% *}"; order+=("$path") ;;
        builtin\ *) ;;
      esac
    done <<<"$out"
  }
  for m in "${modules_required[@]}"; do add_deps "$m" 1; done
  for m in "${modules_optional[@]}"; do add_deps "$m" 0; done
  : >"$cache/modules.new/load.list"
  declare -A seen=()
  for p in "${order[@]}"; do
    b="$(basename "$p")"
    [ -n "${seen[$b]:-}" ] && continue
    seen[$b]=1
    case "$b" in
      *.ko) cp "$p" "$cache/modules.new/$b" ;;
      *.ko.xz) xz -dc "$p" >"$cache/modules.new/${b%.xz}"; b="${b%.xz}" ;;
      *.ko.zst) zstd -qdc "$p" >"$cache/modules.new/${b%.zst}"; b="${b%.zst}" ;;
      *.ko.gz) gzip -dc "$p" >"$cache/modules.new/${b%.gz}"; b="${b%.gz}" ;;
      *) die "unexpected module file $b" ;;
    esac
    echo "$b" >>"$cache/modules.new/load.list"
  done
  echo "$kver" >"$cache/modules.new/kver"
  cp "$kroot/boot/vmlinuz-$kver" "$cache/vmlinuz.new"
  cp "$kroot/boot/config-$kver" "$cache/config"
  rm -rf "$cache/modules"; mv "$cache/modules.new" "$cache/modules"
  rm -f "$cache/vmlinux"
  mv "$cache/vmlinuz.new" "$cache/vmlinuz"
  rm -rf "$work"; trap - EXIT
  step "extracted kernel $kver and $(wc -l <"$cache/modules/load.list") modules"
fi

# --- step 3b: uncompressed kernel for PVH boot --------------------------------
# qemu boots an ELF vmlinux with a PVH entry note directly, skipping the BIOS
# real-mode path and the in-guest xz decompression (2-5 s under TCG).
if [ -s "$cache/vmlinux" ] && [ "$force" -eq 0 ]; then
  step "PVH kernel already extracted"
elif grep -qx 'CONFIG_PVH=y' "$cache/config" 2>/dev/null; then
  rm -f "$cache/vmlinux.new"
  # the payload of a bzImage is one compressed stream; try the usual formats
  for fmt in 'xz:\xfd7zXZ\x00' 'zstd:\x28\xb5\x2f\xfd' 'gzip:\x1f\x8b\x08'; do
    tool="${fmt%%:*}" magic="${fmt#*:}"
    command -v "$tool" >/dev/null 2>&1 || continue
    while IFS=: read -r off _; do
      case "$tool" in
        xz) dec=(xz -dcq --single-stream) ;;
        zstd) dec=(zstd -dcq) ;;
        gzip) dec=(gzip -dcq) ;;
      esac
      tail -c +$((off + 1)) "$cache/vmlinuz" | "${dec[@]}" >"$cache/vmlinux.new" 2>/dev/null || true
      if [ "$(head -c4 "$cache/vmlinux.new" 2>/dev/null | od -An -tx1 | tr -d ' \n')" = 7f454c46 ]; then
        break 2
      fi
      rm -f "$cache/vmlinux.new"
    done < <(LC_ALL=C grep -obUaP "$magic" "$cache/vmlinuz" | head -n 3)
  done
  if [ -s "$cache/vmlinux.new" ]; then
    mv "$cache/vmlinux.new" "$cache/vmlinux"
    step "extracted PVH kernel vmlinux ($(( $(stat -c %s "$cache/vmlinux") / 1048576 )) MiB)"
  else
    step "could not extract vmlinux from vmlinuz (boot will use the slower bzImage path)"
  fi
else
  step "kernel has no CONFIG_PVH (boot will use the slower bzImage path)"
fi

# --- step 4: initramfs -----------------------------------------------------
stage="$(mktemp -d "$cache/.initramfs.XXXXXX")"
trap 'rm -rf "$stage"' EXIT
mkdir -p "$stage"/{bin,dev,proc,sys,newroot,vmrun,lib/modules,tmp}
cp "$busybox_bin" "$stage/bin/busybox"
cp "$init_src" "$stage/init"; chmod 755 "$stage/init"
cp "$cache/modules/"*.ko "$cache/modules/load.list" "$stage/lib/modules/"

# newc entry for the char device dev/console (5,1), written by hand so that no
# mknod (root) is needed; the kernel unpacks concatenated cpio archives in order.
newc() {  # name mode rdevmajor rdevminor
  local name="$1" nsz=$((${#1} + 1)) pad
  printf '070701%08x%08x%08x%08x%08x%08x%08x%08x%08x%08x%08x%08x%08x' \
    1 "$2" 0 0 1 0 0 0 0 "$3" "$4" "$nsz" 0
  printf '%s\0' "$name"
  pad=$(( (4 - (110 + nsz) % 4) % 4 ))
  [ "$pad" -eq 0 ] || head -c "$pad" /dev/zero
}
{
  ( cd "$stage" && find . -mindepth 1 | LC_ALL=C sort | cpio -o -H newc -R 0:0 --quiet )
  newc dev/console $((0020600)) 5 1
  newc 'TRAILER!!!' 0 0 0
} | gzip -1 >"$cache/initramfs.cpio.gz.new"
mv "$cache/initramfs.cpio.gz.new" "$cache/initramfs.cpio.gz"
rm -rf "$stage"; trap - EXIT
step "initramfs built ($(du -k "$cache/initramfs.cpio.gz" | cut -f1) KiB)"

{
  echo "format=$format"
  echo "kernel=$kpkg"
  echo "init=$init_sum"
  if [ -s "$cache/vmlinux" ]; then echo "pvh=yes"; else echo "pvh=no"; fi
} >"$cache/image.stamp"
step "image ready in $cache"
