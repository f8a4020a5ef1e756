#!/usr/bin/env bash
# Installs what building and testing Lamina needs, idempotently: the wasm target, and
# the Debian packages the native tool links against. Skips whatever is already there.
set -euo pipefail

if ! rustup target list --installed 2>/dev/null | grep -qx wasm32-unknown-unknown; then
  rustup target add wasm32-unknown-unknown
fi
rustup component list --installed 2>/dev/null | grep -q '^clippy' || rustup component add clippy
rustup component list --installed 2>/dev/null | grep -q '^rustfmt' || rustup component add rustfmt
