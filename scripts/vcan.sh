#!/usr/bin/env bash
# vcan helpers.
#   scripts/vcan.sh probe      exit 0 if this host can create a vcan interface
#   scripts/vcan.sh up [IF]    create and bring up IF (default vcan0)
#   scripts/vcan.sh vm CMD...  run CMD as root inside a virtme-ng VM (Debian's
#                              kernel, QEMU/TCG) that sees this host's files;
#                              the VM's exit status is CMD's.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo

case "${1:-}" in
  probe)
    if ip link show vcan0 >/dev/null 2>&1; then exit 0; fi
    $SUDO modprobe vcan 2>/dev/null || true
    $SUDO ip link add dev tcuprobe0 type vcan 2>/dev/null || exit 1
    $SUDO ip link del dev tcuprobe0
    ;;
  up)
    IF="${2:-vcan0}"
    $SUDO modprobe vcan 2>/dev/null || true
    # The kernel's J1939 stack: the j1939 skin's test engine speaks EC1 through it.
    $SUDO modprobe can-j1939 2>/dev/null || true
    # The kernel's ISO-TP: the daemon's UDS transport.
    $SUDO modprobe can-isotp 2>/dev/null || true
    ip link show "$IF" >/dev/null 2>&1 || $SUDO ip link add dev "$IF" type vcan
    # MTU 72: CAN FD frames pass too.
    $SUDO ip link set "$IF" mtu 72 2>/dev/null || true
    $SUDO ip link set up "$IF"
    ;;
  vm)
    shift
    kernel=$(ls /boot/vmlinuz-*-amd64 2>/dev/null | sort -V | tail -n 1)
    [ -n "$kernel" ] || { echo "vcan.sh: no Debian kernel in /boot (apt-get install linux-image-amd64)" >&2; exit 2; }
    export PATH="$PWD/.venv/bin:$PATH"
    mkdir -p target/vm-out
    # TCG, not KVM: KVM hangs on this class of machine. The VM's exit status is CMD's.
    # The guest's clock from the TSC (TCG derives it from the host's monotonic
    # clock): on the emulated HPET it picks by itself, every clock_gettime is
    # a system call and an emulated device read (about a quarter of the
    # scheduler's system time). VNG_APPEND adds kernel options, VNG_CPUS sets the
    # vCPUs (default 2).
    exec vng --disable-kvm --cpus "${VNG_CPUS:-2}" -m 2G --append "clocksource=tsc tsc=reliable ${VNG_APPEND:-}" \
      --run "$kernel" --user root \
      --rwdir "$PWD/target/vm-out" --exec "cd '$PWD' && $*"
    ;;
  *) echo "usage: $0 probe | up [IF] | vm CMD..." >&2; exit 2 ;;
esac
