#!/usr/bin/env bash
# System packages the test suite needs beyond the Python environment (Debian):
# chromium, to load the Rerun web viewer headless in tests/test_ros_viewer.py.
# Idempotent and quiet: installs only what is missing.
set -euo pipefail
packages=(chromium)
missing=()
for pkg in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" \
        || missing+=("$pkg")
done
if [ "${#missing[@]}" -eq 0 ]; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq >/dev/null
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
