#!/usr/bin/env bash
# Installs the system packages vksplat needs on Debian/Ubuntu (idempotent): lavapipe
# (mesa-vulkan-drivers), the Khronos validation layer, the Vulkan loader, and the
# shaderc/glslang/SPIRV-Tools static libraries build.rs links, and for `vksplat view` and its test
# the X libraries winit loads, Xvfb (a display without a screen) and xwd (screen grabs). Needs
# root or sudo.
set -euo pipefail
packages=(mesa-vulkan-drivers vulkan-validationlayers libvulkan1 libvulkan-dev vulkan-tools
          libshaderc-dev glslang-dev spirv-tools pkg-config build-essential
          libx11-6 libx11-xcb1 libxcursor1 libxrandr2 libxi6 libxkbcommon-x11-0 xvfb x11-apps)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  echo "installing: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
command -v cargo >/dev/null || { echo "cargo not found: install Rust from rustup.rs" >&2; exit 1; }
echo "system packages ready"
