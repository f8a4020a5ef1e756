#!/usr/bin/env bash
# Installs the Debian 12 packages Lamina's native build and tests need, idempotently:
# nothing is downloaded when everything is already there (`apt-get update` runs only when a
# package is missing). Must run as root (CI does).
#
#   libaravis-dev     Aravis 0.8 (GenICam cameras; the `aravis` crate links it; its fake
#                     camera backs the camera tests)
#   libusb-1.0-0-dev  USB3 Vision support Aravis is built against
#   libglib2.0-dev    GLib/GObject headers and .pc files the aravis-sys crate needs
#   pkg-config        how the -sys crates find all of the above
set -euo pipefail

PACKAGES=(pkg-config libaravis-dev libusb-1.0-0-dev libglib2.0-dev)

missing=()
for p in "${PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done

if [ "${#missing[@]}" -eq 0 ]; then
    echo "install-deps: all packages present (${PACKAGES[*]})"
    exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
    echo "install-deps: missing packages ${missing[*]} and not root: run as root" >&2
    exit 1
fi

echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
