#!/usr/bin/env bash
# System packages videomocap needs on Debian 12 (what STACK.md measured): libusb for open3d,
# libOpenNI2 (+ -dev for the `openni` bindings' libOpenNI2.so), v4l-utils, EGL/Mesa for the
# CPU renderer, chromium for the viewer's browser tests. Idempotent; skips what is present.
set -euo pipefail
packages=(libusb-1.0-0 libopenni2-0 libopenni2-dev v4l-utils libegl1 libegl-mesa0 libgl1-mesa-dri chromium fonts-liberation)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then exit 0; fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
echo "installing system packages: ${missing[*]}"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
