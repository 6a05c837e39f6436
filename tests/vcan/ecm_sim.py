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

    def run(self):
        torque, limits = DB.get_message_by_name("ECM_Torque"), DB.get_message_by_name("ECM_Limits")
        k = 0
        nxt = time.monotonic()
        while not self.stop_flag.is_set():
            msgs = [torque] + ([limits] if k % 10 == 0 else [])
            for m in msgs:
                if m is torque:
                    vals = dict(CRC=0, Counter=k % COUNTER_MODULO, EngineRunning=1, Kickdown=0, EngineTorqueActual=50.0,
                                EngineTorqueDriverDemand=55.0, EngineTorqueLoss=12.5, AcceleratorPedal=20.0)
                else:
                    vals = dict(CRC=0, Counter=(k // 10) % COUNTER_MODULO, EngineTorqueMax=250.0, IdleSpeedTarget=800.0,
                                CoolantTemp=85)
                payload = protect(m, bytearray(m.encode(vals)))
                if self.corrupt and m is torque and k % self.corrupt == self.corrupt - 1:
                    payload[0] ^= 0x5A
                    self.sent_bad += 1
                self.bus.send(can.Message(arbitration_id=m.frame_id, data=payload, is_extended_id=False))
            k += 1
            nxt += 0.010
            time.sleep(max(0.0, nxt - time.monotonic()))
