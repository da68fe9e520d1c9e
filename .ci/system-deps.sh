#!/usr/bin/env bash
# Install the Debian packages the tests need, if they are missing.
# As root: apt-get installs them. Otherwise: print the one command to run.
# In CI (CI=true) a package still missing afterwards is a failure.
set -u
missing=()
for pkg in "$@"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing system packages: ${missing[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2 || true
  if apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2; then
    exit 0
  fi
  echo "error: apt-get could not install: ${missing[*]}" >&2
  exit 1
fi
echo "missing system packages: ${missing[*]}" >&2
echo "run:  sudo apt-get install ${missing[*]}" >&2
if [ "${CI:-}" = "true" ]; then
  exit 1
fi
# Outside CI the suite still runs; the tests that need these packages fail
# with the same instruction.
exit 0
