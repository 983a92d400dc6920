#!/usr/bin/env bash
# Install the AVR toolchain and simavr (Debian/Ubuntu) needed to build the firmware and run it in the
# simulator. Idempotent: a no-op when everything is present. Needs root (or sudo) only when installing.
set -euo pipefail

PKGS=(gcc-avr avr-libc binutils-avr simavr libsimavr-dev libsimavrparts1 libelf-dev pkg-config make gcc)

missing=()
for p in "${PKGS[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done

if [ ${#missing[@]} -eq 0 ]; then
    echo "firmware deps: all present (${PKGS[*]})"
    exit 0
fi

echo "firmware deps: installing ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
        echo "firmware deps: need root to install ${missing[*]}" >&2
        exit 1
    fi
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "firmware deps: done"
