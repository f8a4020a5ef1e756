#!/usr/bin/env bash
# Installs what building and testing Lamina needs, idempotently: the wasm target, and
# the Debian packages the native tool links against. Skips whatever is already there.
set -euo pipefail

if ! rustup target list --installed 2>/dev/null | grep -qx wasm32-unknown-unknown; then
  rustup target add wasm32-unknown-unknown
fi
rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy
rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt

# --- The browser viewer (web/, www/): Vulkan on llvmpipe for the native shader tests,
# headless Chromium + chromedriver for wasm-bindgen-test and the end-to-end tests, the
# pinned wasm-bindgen-cli, and www/'s npm packages (binaryen's wasm-opt, playwright-core).
web_pkgs=()
for p in mesa-vulkan-drivers libvulkan1 chromium chromium-driver nodejs npm; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || web_pkgs+=("$p")
done
if [ ${#web_pkgs[@]} -gt 0 ]; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${web_pkgs[@]}"
fi
WASM_BINDGEN_VERSION=0.2.130 # = the workspace's wasm-bindgen pin
if [ "$(wasm-bindgen --version 2>/dev/null | awk '{print $2}')" != "$WASM_BINDGEN_VERSION" ]; then
  cargo install wasm-bindgen-cli --version "$WASM_BINDGEN_VERSION"
fi
if [ ! -f www/node_modules/.package-lock.json ] || [ www/package-lock.json -nt www/node_modules/.package-lock.json ]; then
  (cd www && npm ci --no-audit --no-fund)
fi
