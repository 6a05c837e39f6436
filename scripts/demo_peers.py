#!/usr/bin/env python3
"""Stand-in peers for the demo until `tcu-emu ecm` / `tcu-emu drive` land:
an ECM and a driver built from dbc/tcu.dbc with cantools, plus a live
one-line status decoded from the TCU's frames. Uses only the DBC contract."""
import pathlib
import sys
import time

import can
import cantools

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests" / "python"))
from tcu_ref import DBC, protect  # noqa: E402

iface = sys.argv[1] if len(sys.argv) > 1 else "vcan0"
duration_s = float(sys.argv[2]) if len(sys.argv) > 2 else 15.0
db = cantools.database.load_file(str(DBC))
torque, limits, drv = (db.get_message_by_name(n) for n in ("ECM_Torque", "ECM_Limits", "DRV_Controls"))
status, speeds = db.get_message_by_name("TCU_Status"), db.get_message_by_name("TCU_Speeds")
# Driver script: (time s, selector, brake); the ECM goes silent for 2 s near the end
# to show the missing-peer diagnosis.
script = [(0.0, "P", 1), (2.0, "N", 1), (4.0, "D", 0), (8.0, "M", 0), (11.0, "N", 1)]
silent = (duration_s - 4.0, duration_s - 2.0)
state = {}
with can.Bus(interface="socketcan", channel=iface) as bus:
    t0 = time.monotonic()
    k = 0
    last_drv = None
    while (now := time.monotonic() - t0) < duration_s:
        sel, brake = next((s, b) for t, s, b in reversed(script) if now >= t)
        if not (silent[0] <= now < silent[1]):
            pedal = 0.0 if sel in "PN" else 20.0
            v = dict(CRC=0, Counter=k % 16, EngineRunning=1, Kickdown=0, EngineTorqueActual=pedal * 1.5,
                     EngineTorqueDriverDemand=pedal * 1.5, EngineTorqueLoss=12.0, AcceleratorPedal=pedal)
            bus.send(can.Message(arbitration_id=torque.frame_id, is_extended_id=False,
                                 data=protect(torque, bytearray(torque.encode(v)))))
            if k % 10 == 0:
                v = dict(CRC=0, Counter=(k // 10) % 16, EngineTorqueMax=250.0, IdleSpeedTarget=800.0, CoolantTemp=85)
                bus.send(can.Message(arbitration_id=limits.frame_id, is_extended_id=False,
                                     data=protect(limits, bytearray(limits.encode(v)))))
        if k % 10 == 0 or (sel, brake) != last_drv:
            bus.send(can.Message(arbitration_id=drv.frame_id, is_extended_id=False, data=drv.encode(
                dict(SelectorRequest=sel, PaddleUp=0, PaddleDown=0, BrakePressed=brake, Counter=k % 16))))
            last_drv = (sel, brake)
        while (m := bus.recv(timeout=0)) is not None:
            if m.arbitration_id in (status.frame_id, speeds.frame_id):
                state.update(db.decode_message(m.arbitration_id, m.data))
        if state and k % 10 == 0:
            print(f"\rt={now:5.1f}s selector={state.get('SelectorPosition')} gear={state.get('GearActual')} "
                  f"phase={state.get('ShiftPhase')} clutch={state.get('ClutchState')} "
                  f"limp={state.get('LimpHome')} w_in={state.get('InputShaftSpeed')} rpm "
                  f"v={state.get('VehicleSpeed')} km/h   ", end="", flush=True)
        k += 1
        time.sleep(max(0.0, t0 + k * 0.01 - time.monotonic()))
print()
