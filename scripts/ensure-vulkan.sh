#!/usr/bin/env bash
# Makes sure a Vulkan driver is there. Without a GPU that is Mesa's software
# driver lavapipe (Debian/Ubuntu package mesa-vulkan-drivers); installed here
# when running as root and missing.
set -euo pipefail
have_icd() {
  local f found=""
  for f in /usr/share/vulkan/icd.d/*.json /etc/vulkan/icd.d/*.json; do
    [ -e "$f" ] && found=1
  done
  [ -n "$found" ] && [ -n "$(ldconfig -p 2>/dev/null | grep 'libvulkan.so.1' || true)" ]
}
if have_icd; then
  exit 0
fi
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "installing a Vulkan driver (mesa-vulkan-drivers: lavapipe)..." >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq mesa-vulkan-drivers libvulkan1 >/dev/null
  have_icd && exit 0
fi
echo "no Vulkan driver found: install one, e.g. 'sudo apt-get install mesa-vulkan-drivers' (lavapipe)" >&2
exit 1
