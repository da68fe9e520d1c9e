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
# The install-or-instruct logic is the test setup's (.ci/system-deps.sh, `make system-deps`).
exec bash "$(dirname "$0")/../.ci/system-deps.sh" "${PACKAGES[@]}"
