"""The vw_mqb skin's frames checked by opendbc, which we did not write: its
CANParser validates VW's checksum on every Getriebe_11 the TCU sent and the
checksum and counter of every Motor_20 the simulated engine ECU sent, and
its CANPacker, given the decoded values, reproduces each Motor_20 byte for
byte. The frames come from tests/skin_vw_mqb.rs (the demo cycle through the
skin, in memory), which scripts/test.sh runs first into TCU_SKIN_LOG.

What this does not cover yet: opendbc's packer and parser as a live engine
ECU on vcan (issue 15 asks for that closed loop)."""
import os
import pathlib

import pytest
from opendbc.can.packer import CANPacker
from opendbc.can.parser import CANParser

LOG = os.environ.get("TCU_SKIN_LOG")


def frames():
    out = []
    for line in pathlib.Path(LOG).read_text().splitlines():
        ts, _, frame = line.split(" ")
        ident, _, data = frame.partition("#")
        out.append((int(float(ts.strip("()")) * 1e9), int(ident, 16), bytes.fromhex(data)))
    return out


@pytest.mark.skipif(not LOG or not pathlib.Path(LOG).is_file(),
                    reason="NOT RUN: no TCU_SKIN_LOG from tests/skin_vw_mqb.rs (scripts/test.sh makes it)")
def test_opendbc_validates_every_protected_frame_of_the_skin():
    fs = frames()
    checked = {}
    for name in ("Getriebe_11", "Motor_20"):
        parser = CANParser("vw_mqb", [(name, 0)], 0)
        state = next(iter(parser.message_states.values()))
        mine = [(t, d) for t, i, d in fs if i == state.address]
        assert len(mine) > 1000, f"{name}: only {len(mine)} frames"
        bad = sum(1 for t, d in mine if not state.parse(t, d))
        checked[name] = (len(mine) - bad, len(mine))
        assert bad == 0, f"{name}: opendbc refused {bad} of {len(mine)} frames"
        # The check is live: one flipped payload bit is refused.
        t, d = mine[-1]
        assert not state.parse(t + 1, bytes([d[0], d[1], d[2] ^ 0x10]) + d[3:]), name
    # The packer, given the values the parser decoded, reproduces Motor_20
    # (its checksum from the packer's own code, its counter from the frame).
    packer = CANPacker("vw_mqb")
    parser = CANParser("vw_mqb", [("Motor_20", 0)], 0)
    state = next(iter(parser.message_states.values()))
    same = 0
    motor = [(t, d) for t, i, d in fs if i == state.address]
    for t, d in motor:
        assert state.parse(t, d)
        values = {s.name: v for s, v in zip(state.signals, state.vals) if s.name != "CHECKSUM"}
        if bytes(packer.pack(state.address, values)) == d:
            same += 1
    assert same == len(motor), f"packer reproduces {same} of {len(motor)} Motor_20 frames"
    print(f"\nopendbc agreement: Getriebe_11 {checked['Getriebe_11'][0]}/{checked['Getriebe_11'][1]}, "
          f"Motor_20 {checked['Motor_20'][0]}/{checked['Motor_20'][1]} parsed, {same}/{len(motor)} repacked")
