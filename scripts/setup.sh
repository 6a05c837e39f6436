#!/usr/bin/env bash
# Installs what the tests and the demo need on a fresh Debian/Ubuntu machine:
# apt packages (can-utils, iproute2, kmod; qemu + Debian's kernel when the host
# kernel has no vcan), and a Python venv in .venv (python-can, cantools,
# pytest, autosar-e2e, opendbc, ...: scripts/constraints.txt). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

need_vm=0
if ! scripts/vcan.sh probe >/dev/null 2>&1; then need_vm=1; fi

# g++: libFuzzer (scripts/fuzz.sh) is C++. chromium + chromium-driver: the
# dashboard's browser tests (selenium drives /usr/bin/chromedriver).
apt_pkgs=(can-utils iproute2 kmod python3-venv g++ chromium chromium-driver fonts-liberation)
if [ "$need_vm" = 1 ]; then apt_pkgs+=(qemu-system-x86 linux-image-amd64 busybox-static); fi
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
  echo "setup: apt-get install ${missing[*]}" >&2
  $SUDO apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
# Every package at the exact version of scripts/constraints.txt (dependencies
# included): a fresh machine gets the versions the tests were written against.
# What they are for: python-can and cantools (the bus and the DBC peer);
# autosar-e2e and opendbc (the E2E references); udsoncan + can-isotp (the UDS
# client); can-j1939 (a J1939 stack that reads DM1/DM2); scipy, numpy (the
# independent gearbox reference); matplotlib (plots); pytest; virtme-ng (the VM);
# pyxcp (an XCP master) and pya2ldb (an A2L parser).
.venv/bin/pip install -q --disable-pip-version-check -r scripts/constraints.txt
echo "setup: ok (vm needed: $need_vm)" >&2
