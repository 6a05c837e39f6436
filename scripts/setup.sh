#!/usr/bin/env bash
# Installs what the tests and the demo need on a fresh Debian/Ubuntu machine:
# apt packages (can-utils, iproute2, kmod; qemu + Debian's kernel when the host
# kernel has no vcan), and a Python venv in .venv (python-can, cantools,
# pytest, autosar-e2e, opendbc; virtme-ng for the VM path). Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

need_vm=0
if ! scripts/vcan.sh probe >/dev/null 2>&1; then need_vm=1; fi

# g++: libFuzzer (scripts/fuzz.sh) is C++.
apt_pkgs=(can-utils iproute2 kmod python3-venv g++)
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
# autosar-e2e and opendbc: the reference implementations the E2E profiles are checked against.
# udsoncan + can-isotp: the UDS client the diagnostics are checked against.
# can-j1939: a J1939 stack in Python (MIT) that reads the DM1/DM2 diagnostics.
# scipy (BSD): the independent gearbox reference (tests/python/gearbox_ref.py).
py_pkgs=(python-can==4.6.1 cantools==45.1.0 pytest matplotlib autosar-e2e==1.0.0 opendbc==0.3.1 udsoncan==1.26.1 can-isotp==2.0.7 can-j1939==2.0.12 scipy==1.17.1)
[ "$need_vm" = 1 ] && py_pkgs+=(virtme-ng)
.venv/bin/pip install -q --disable-pip-version-check "${py_pkgs[@]}"
echo "setup: ok (vm needed: $need_vm)" >&2
