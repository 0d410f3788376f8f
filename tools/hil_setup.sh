#!/usr/bin/env bash
# One-time set-up for `icoil hil` on a kernel without AF_CAN: the VM's tools and a kernel with
# vcan.ko. Idempotent; everything fetched lands in .hil/ (git-ignored) and the kernel's modules
# under /lib/modules/<version> (virtme-ng boots the host's file system and loads modules there).
# Needs root (apt-get). Usage: tools/hil_setup.sh [CACHE_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
cache="${1:-.hil}"
mkdir -p "$cache"
cache="$(cd "$cache" && pwd)"
export DEBIAN_FRONTEND=noninteractive
need=()
command -v qemu-system-x86_64 >/dev/null || need+=(qemu-system-x86)
command -v modprobe >/dev/null || need+=(kmod)
[ -x /bin/busybox ] || need+=(busybox-static)
command -v ip >/dev/null || need+=(iproute2)
if [ ${#need[@]} -gt 0 ]; then
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
py="${PYTHON:-.venv/bin/python}"
"$py" -c 'import virtme_ng' 2>/dev/null || "$py" -m pip install -q 'virtme-ng>=1.30'
if ! ls "$cache"/kernel/boot/vmlinuz-* >/dev/null 2>&1; then
  pkg="$(apt-cache search --names-only '^linux-image-6\.1\.0-[0-9]+-amd64$' | awk '{print $1}' | sort -V | tail -1)"
  if [ -z "$pkg" ]; then apt-get update -qq; pkg="$(apt-cache search --names-only '^linux-image-6\.1\.0-[0-9]+-amd64$' | awk '{print $1}' | sort -V | tail -1)"; fi
  [ -n "$pkg" ] || { echo "hil setup: no linux-image-6.1.0-*-amd64 package found" >&2; exit 1; }
  (cd "$cache" && rm -f linux-image-*.deb && apt-get download -q "$pkg")
  rm -rf "$cache/kernel" && dpkg -x "$cache"/linux-image-*.deb "$cache/kernel"
fi
vmlinuz="$(ls "$cache"/kernel/boot/vmlinuz-* | head -1)"
ver="${vmlinuz##*/vmlinuz-}"
if [ ! -e "/lib/modules/$ver/modules.dep" ]; then
  mkdir -p /lib/modules
  rm -rf "/lib/modules/$ver" && cp -a "$cache/kernel/lib/modules/$ver" "/lib/modules/$ver"
  depmod "$ver"
fi
echo "$vmlinuz" > "$cache/kernel.path"
echo "hil setup: kernel $ver at $vmlinuz; vng $("$py" -m virtme_ng.run --version 2>/dev/null || echo ?)"
