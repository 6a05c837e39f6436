"""What the Python engine ECUs of the skin tests share: the engine law
(written here, not taken from tcu-emu's code) and a periodic peer thread."""
import math
import os
import threading
import time

# Maximum brake torque at the flywheel (rpm, N m).
FULL_LOAD = [(0, 100), (1000, 150), (1500, 200), (2500, 250), (4500, 250), (6000, 210), (6500, 0)]


def max_brake_nm(rpm):
    for (r0, t0), (r1, t1) in zip(FULL_LOAD, FULL_LOAD[1:]):
        if rpm <= r1:
            return t0 + (t1 - t0) * (max(rpm, r0) - r0) / (r1 - r0)
    return 0.0


class EngineLaw:
    """Indicated torque with a first-order lag (70 ms, 20 ms for the TCU's
    interventions), an idle PI controller, a torque limit and speed control."""

    def __init__(self):
        self.torque, self.integral = 0.0, 0.0

    def step(self, dt, rpm, pedal, request=None, limit_nm=0.0, speed_rpm=0.0):
        """`request`: None, "limit" or "speed". Returns (demand, loss, full
        brake torque), N m; `self.torque` is the indicated torque now."""
        loss = 13.4 + 0.078 * rpm * 2 * math.pi / 60
        full = max_brake_nm(rpm)
        demand = pedal / 100 * full + loss if pedal > 0 else 0.0
        err = 800.0 - rpm
        self.integral = min(max(self.integral + 0.6 * err * dt, 0.0), 60.0)
        target, tau = max(demand, 0.15 * err + self.integral), 0.07
        if request == "limit":
            if limit_nm < self.torque:
                tau = 0.02
            target = min(target, max(limit_nm, 0.0))
        elif request == "speed":
            target, tau = min(max(loss + 0.3 * (speed_rpm - rpm), 0.0), full + loss), 0.02
        self.torque += (target - self.torque) * min(dt / tau, 1.0)
        return demand, loss, full


class PeriodicPeer(threading.Thread):
    """Calls `cycle(k, dt)` every `period_s` until `stop_flag`. Runs at
    SCHED_FIFO where allowed: the peer is light and periodic, and under
    QEMU/TCG it would otherwise wait seconds behind the TCU's busy ticks (a
    2.4 s gap was measured). An exception is kept in `error` for the test;
    `worst_gap_s` is the longest cycle."""

    period_s = 0.020

    def __init__(self):
        super().__init__(daemon=True)
        self.stop_flag = threading.Event()
        self.error = None
        self.worst_gap_s = 0.0

    def cycle(self, k, dt):
        raise NotImplementedError

    def run(self):
        try:
            os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(20))
        except (AttributeError, PermissionError, OSError):
            pass
        try:
            k, nxt, last = 0, time.monotonic(), None
            while not self.stop_flag.is_set():
                now = time.monotonic()
                if last is not None:
                    self.worst_gap_s = max(self.worst_gap_s, now - last)
                self.cycle(k, min(now - last, 0.1) if last is not None else self.period_s)
                last = now
                k += 1
                nxt += self.period_s
                time.sleep(max(0.0, nxt - time.monotonic()))
        except Exception as e:  # reported by the test, not lost with the thread
            self.error = repr(e)
            raise
