#!/usr/bin/env bash
# Installs what ccvnorm needs on a clean Debian 12 machine: Mesa 25 lavapipe (Vulkan on the CPU) from
# bookworm-backports, the Vulkan loader, and the Rust toolchain pieces. Safe to run again.
# The backports entry is derived from the machine's own Debian entry, so no mirror host is written here.
set -euo pipefail
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
src=/etc/apt/sources.list.d/debian.sources
bp=/etc/apt/sources.list.d/ccvnorm-backports.sources
if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/ 2>/dev/null; then
  if [ -f "$src" ]; then
    # Keep the first stanza (the main Debian archive) and change its suites to bookworm-backports.
    awk 'BEGIN{RS="";ORS="\n\n"} NR==1{print}' "$src" \
      | sed -E 's/^Suites:.*/Suites: bookworm-backports/' | $SUDO tee "$bp" >/dev/null
  elif [ -f /etc/apt/sources.list ]; then
    grep -E '^deb .* bookworm ' /etc/apt/sources.list | head -n1 \
      | sed -E 's/ bookworm / bookworm-backports /' | $SUDO tee /etc/apt/sources.list.d/ccvnorm-backports.list >/dev/null
  fi
fi
if ! dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | grep -qE '^(2[5-9]|[3-9][0-9])'; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers libvulkan1 >/dev/null
fi
dpkg-query -W -f='mesa-vulkan-drivers ${Version}\n' mesa-vulkan-drivers
if ! command -v cargo >/dev/null 2>&1; then
  echo "cargo not found: install the Rust toolchain (rustup) first" >&2
  exit 1
fi
