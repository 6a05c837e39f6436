"""The tcu.dbc bench's engine ECU in Python: cantools encodes, autosar-e2e
(through tcu_ref.protect) seals with P11."""
import threading
import time

import can
import cantools

from tcu_ref import COUNTER_MODULO, DBC, protect

DB = cantools.database.load_file(str(DBC))


class EcmSim(threading.Thread):
    """An ECM built from the DBC with cantools, sending ECM_Torque (10 ms) and
    ECM_Limits (100 ms), Counter and CRC by autosar-e2e's Profile 11."""

    def __init__(self, bus, corrupt_crc_every=0):
        super().__init__(daemon=True)
        self.bus, self.stop_flag, self.corrupt = bus, threading.Event(), corrupt_crc_every
        self.sent_bad = 0

    def frames(self):
        """Every payload the ECM sends, by cantools and autosar-e2e, made
        once: its values are constant, so a frame depends only on its
        counter. (Encoding per frame took most of a vCPU under QEMU/TCG.)"""
        torque, limits = DB.get_message_by_name("ECM_Torque"), DB.get_message_by_name("ECM_Limits")
        t_vals = dict(CRC=0, EngineRunning=1, Kickdown=0, EngineTorqueActual=50.0,
                      EngineTorqueDriverDemand=55.0, EngineTorqueLoss=12.5, AcceleratorPedal=20.0)
        l_vals = dict(CRC=0, EngineTorqueMax=250.0, IdleSpeedTarget=800.0, CoolantTemp=85)
        enc = lambda m, vals, c: bytes(protect(m, bytearray(m.encode(dict(vals, Counter=c)))))
        return (torque.frame_id, [enc(torque, t_vals, c) for c in range(COUNTER_MODULO)],
                limits.frame_id, [enc(limits, l_vals, c) for c in range(COUNTER_MODULO)])

    def run(self):
        t_id, t_frames, l_id, l_frames = self.frames()
        k = 0
        nxt = time.monotonic()
        while not self.stop_flag.is_set():
            out = [(t_id, bytearray(t_frames[k % COUNTER_MODULO]))]
            if self.corrupt and k % self.corrupt == self.corrupt - 1:
                out[0][1][0] ^= 0x5A
                self.sent_bad += 1
            if k % 10 == 0:
                out.append((l_id, l_frames[(k // 10) % COUNTER_MODULO]))
            try:
                for ident, payload in out:
                    self.bus.send(can.Message(arbitration_id=ident, data=payload, is_extended_id=False))
            except (OSError, ValueError, can.CanError):
                if self.stop_flag.is_set() or self.bus is None:
                    return
                raise
            k += 1
            nxt += 0.010
            time.sleep(max(0.0, nxt - time.monotonic()))
