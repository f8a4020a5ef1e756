#!/usr/bin/env bash
# Installs what building and testing Lamina needs, idempotently: the wasm target, the
# Rust components, and the Debian 12 packages the native tool links against. Skips
# whatever is already there (`apt-get update` runs only when a package is missing).
# Installing Debian packages needs root (CI runs as root).
#
#   libaravis-dev     Aravis 0.8 (GenICam cameras; the `aravis` crate links it; its
#                     in-process fake camera backs the camera tests)
#   libusb-1.0-0-dev  USB3 Vision support Aravis is built against
#   libglib2.0-dev    GLib/GObject headers and .pc files the aravis-sys crate needs
#   pkg-config        how the -sys crates find all of the above
set -euo pipefail

if ! rustup target list --installed 2>/dev/null | grep -qx wasm32-unknown-unknown; then
  rustup target add wasm32-unknown-unknown
fi
rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy
rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt

# Debian packages: Aravis and libusb for the cameras (native-capture); Vulkan on llvmpipe
# for the native shader tests; headless Chromium + chromedriver for wasm-bindgen-test and
# the browser end-to-end tests. Node.js and npm only where the machine has none.
PACKAGES=(pkg-config libaravis-dev libusb-1.0-0-dev libglib2.0-dev
  mesa-vulkan-drivers libvulkan1 chromium chromium-driver)
command -v node >/dev/null 2>&1 || PACKAGES+=(nodejs)
command -v npm >/dev/null 2>&1 || PACKAGES+=(npm)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if [ "${#missing[@]}" -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "install-deps: missing Debian packages ${missing[*]}; run as root to install them" >&2
    exit 1
  fi
  echo "install-deps: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "install-deps: Debian packages present"
fi

# The pinned wasm-bindgen-cli (= the workspace's wasm-bindgen pin), and www/'s npm
# packages (binaryen's wasm-opt, playwright-core).
WASM_BINDGEN_VERSION=0.2.130
if [ "$(wasm-bindgen --version 2>/dev/null | awk '{print $2}')" != "$WASM_BINDGEN_VERSION" ]; then
  cargo install wasm-bindgen-cli --version "$WASM_BINDGEN_VERSION"
fi
if [ ! -f www/node_modules/.package-lock.json ] || [ www/package-lock.json -nt www/node_modules/.package-lock.json ]; then
  (cd www && npm ci --no-audit --no-fund)
fi
