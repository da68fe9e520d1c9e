#!/usr/bin/env bash
# Install what the firmware build and the simavr tests need, when missing.
#
#   bash firmware/setup_toolchain.sh        # as root: apt-get installs; else prints the command
#
# Packages: the AVR cross compiler and C library, Debian's Arduino core,
# arduino-mk and arduino-builder (the Arduino builds of the sketch), simavr with its library and
# headers (the harness links against libsimavr), libelf and pkg-config (the
# harness build), make and a host C compiler (the host build of the C core).
# In CI (CI=true) a package still missing afterwards is a failure.
set -u
PACKAGES=(gcc-avr avr-libc binutils-avr simavr libsimavr-dev arduino-core-avr arduino-mk arduino-builder
          libelf-dev pkg-config make gcc)
missing=()
for pkg in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "firmware toolchain: all packages present" >&2
  exit 0
fi
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing: ${missing[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2 || true
  if apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2; then
    exit 0
  fi
  echo "error: apt-get could not install: ${missing[*]}" >&2
  exit 1
fi
echo "missing packages: ${missing[*]}" >&2
echo "run:  sudo apt-get install ${missing[*]}" >&2
if [ "${CI:-}" = "true" ]; then
  exit 1
fi
exit 0
