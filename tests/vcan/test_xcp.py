"""Measurement and calibration over XCP with pyxcp, an XCP master we did not
write, and the A2L read by pya2ldb, an A2L parser we did not write.

On UDP (XCP on Ethernet) natively with the TCU on the socketcand hub, and
on vcan0: a session (GET_ID, the A2L by upload, seed and key, every
measurement read at its A2L address, refused writes and uploads), DAQ
lists on the 10 ms and 1 ms events during a drive checked against the
TCU's own CAN frames, and a DOWNLOAD of the 1->2 upshift speed that moves
the shift in that drive. On CAN (vcan0, the kernel; in the VM here):
pyxcp's CAN transport with its own configuration names, and the bus load
of a DAQ list."""
import socket
import struct
import subprocess as sp
import threading
import time

import cantools
import pytest

from conftest import IFACE, OUT, open_bus
from tcu_ref import BIN, DBC, ROOT

DB = cantools.database.load_file(str(DBC))
STATUS = DB.get_message_by_name("TCU_Status")
SPEEDS = DB.get_message_by_name("TCU_Speeds")
CYCLE = ROOT / "tests" / "cycles" / "launch.toml"
SIZES = {"UBYTE": 1, "SBYTE": 1, "UWORD": 2, "SWORD": 2, "ULONG": 4, "SLONG": 4, "FLOAT32_IEEE": 4}
DAQ_TYPES = {"UBYTE": "U8", "UWORD": "U16", "SWORD": "I16", "ULONG": "U32", "SLONG": "I32", "FLOAT32_IEEE": "F32"}


def key_for_seed(resource, seed):
    """The key of docs/xcp.md, written from its description: the seed as a
    little-endian u32, XOR 0x58435000 | resource, rotated left by 11."""
    s = int.from_bytes(bytes(seed[:4]), "little") ^ (0x58435000 | resource)
    return (((s << 11) | (s >> 21)) & 0xFFFFFFFF).to_bytes(4, "little")


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def xcp_config(tmp_path, port, extra=""):
    cfg = tmp_path / "xcp.toml"
    cfg.write_text(f'[xcp]\nudp = "127.0.0.1:{port}"\ntcp = "127.0.0.1:{port}"\n{extra}')
    return cfg


def a2l_text(cfg):
    r = sp.run([str(BIN), "a2l", "--config", str(cfg), "--dbc", str(DBC)], capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr.decode()
    return r.stdout.decode("ascii")


def import_a2l(text, tmp_path):
    """The A2L through pya2ldb: {name: (datatype, address)} of the
    measurements and characteristics, and the EPK."""
    import pya2l
    from pya2l import model
    path = tmp_path / "tcu_emu.a2l"
    path.write_text(text)
    s = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    meas = {m.name: (m.datatype, m.ecu_address.address) for m in s.query(model.Measurement).all()}
    chars = {c.name: c.address for c in s.query(model.Characteristic).all()}
    epk = s.query(model.ModPar).one().epk.identifier
    return meas, chars, epk


def udp_app(port, protocol="UDP"):
    """pyxcp's configuration for XCP on UDP (or TCP), made its application
    (pyxcp's DAQ policies read it; without one they parse the command line)."""
    from pyxcp.config import create_application_from_config, set_application
    app = create_application_from_config({
        "Transport": {"Eth": {"host": "127.0.0.1", "port": port, "protocol": protocol}},
        "General": {"seed_n_key_function": key_for_seed},
    })
    app.transport.layer = "ETH"
    set_application(app)
    return app


def master(app, policy=None):
    from pyxcp import Master
    return Master(app.transport.layer.lower(), config=app, policy=policy)


def xcp_error(call):
    """The XCP error a command got, by name (ERR_OUT_OF_RANGE, ...): pyxcp's
    error handler raises its own SystemExit for those it does not retry."""
    from pyxcp.master.errorhandler import SystemExit as XcpExit
    from pyxcp.types import XcpResponseError
    with pytest.raises((XcpResponseError, XcpExit)) as e:
        call()
    return str(getattr(e.value, "error_code", "")) + " " + str(e.value)


def daq_list(name, event, names, meas):
    """A pyxcp DAQ list of A2L measurements `names` (timestamped)."""
    from pyxcp.daq_stim import DaqList
    return DaqList(name=name, event_num=event, stim=False, enable_timestamps=True,
                   measurements=[(n, meas[n][1], 0, DAQ_TYPES[meas[n][0]]) for n in names], priority=0, prescaler=1)


def collector(lists):
    """A pyxcp DAQ policy for `lists` that keeps every sample: `samples[k]`
    holds list k's (host time, slave timestamp ns, {name: value})."""
    from pyxcp.daq_stim import DaqOnlinePolicy

    class Collect(DaqOnlinePolicy):
        def initialize(self):
            pass

        def finalize(self):
            pass

        def on_daq_list(self, daq_list, timestamp0, timestamp1, payload):
            # By name: pyxcp packs the ODTs its own way (largest first).
            names = [h[0] for h in self.daq_lists[daq_list].headers]
            self.samples[daq_list].append((time.time(), timestamp1, dict(zip(names, payload))))

    policy = Collect(lists)
    policy.samples = {k: [] for k in range(len(lists))}
    return policy


def test_a_pyxcp_session_over_udp_reads_the_a2l_and_every_measurement(daemon_factory, tmp_path):
    port = free_udp_port()
    cfg = xcp_config(tmp_path, port)
    text = a2l_text(cfg)
    meas, chars, epk = import_a2l(text, tmp_path)
    assert len(meas) > 50 and "Strategy.Upshift_kmh" in chars, (len(meas), list(chars))
    d = daemon_factory(config=cfg)
    with master(udp_app(port)) as x:
        x.connect()
        assert x.slaveProperties.maxCto == 255 and x.slaveProperties.byteOrder == "INTEL"
        assert x.identifier(1) == "tcu_emu"
        t0 = time.monotonic()
        fetched = x.identifier(4)
        print(f"\nGET_ID 4: the A2L, {len(fetched)} bytes by UPLOAD in {time.monotonic() - t0:.2f} s")
        assert fetched == text, "the A2L by GET_ID equals `tcu-emu a2l`'s"
        # The EPK at its address equals the A2L's: the A2L is not stale.
        x.setMta(0x0003_0000)
        assert x.upload(len(epk)).decode() == epk
        prot = x.getCurrentProtectionStatus()
        assert prot["calpag"] and prot["daq"], prot
        x.cond_unlock()
        prot = x.getCurrentProtectionStatus()
        assert not prot["calpag"] and not prot["daq"], prot
        # Every measurement at its A2L address, with its size.
        for name, (dtype, addr) in meas.items():
            got = x.shortUpload(SIZES[dtype], addr)
            assert len(got) == SIZES[dtype], name
        # Refused, and nothing changed: a write to a measurement, a value
        # out of its limits, an upload past the measurement segment.
        gear = meas["Strategy.Gear"][1]
        x.setMta(gear)
        assert "WRITE_PROTECTED" in xcp_error(lambda: x.download(b"\x03"))
        up = chars["Strategy.Upshift_kmh"]
        before = x.shortUpload(8, up)
        x.setMta(up)
        assert "OUT_OF_RANGE" in xcp_error(lambda: x.download(struct.pack("<f", 400.0)))
        assert x.shortUpload(8, up) == before
        last = max(a + SIZES[t] for t, a in meas.values())
        x.setMta(last - 2)
        assert xcp_error(lambda: x.upload(8))
        # A second master on another port is ignored while this session runs.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.settimeout(0.3)
            other.sendto(bytes([2, 0, 0, 0, 0xFD, 0x00]), ("127.0.0.1", port))
            with pytest.raises(socket.timeout):
                other.recvfrom(100)
        assert x.shortUpload(1, gear) in (bytes([g]) for g in range(8))
        x.disconnect()
    # A second start with the same configuration: its XCP cannot bind and
    # says so; it runs on, and the first's session is not disturbed.
    d2 = daemon_factory(config=cfg)
    code2, err2 = d2.stop()
    assert code2 == 0, err2[-2000:]
    assert "XCP on UDP is off: cannot bind 127.0.0.1:" in err2 and "XCP on TCP is off" in err2, err2[-2000:]
    code, err = d.stop()
    assert code == 0, err[-2000:]
    assert "not the connected master" in err, err[-2000:]


def test_a_pyxcp_session_over_tcp_with_daq(daemon_factory, tmp_path):
    """XCP on TCP: the same slave, the stream's messages split where TCP
    splits them; a DAQ list on the 10 ms event; the EPK."""
    port = free_udp_port()
    cfg = xcp_config(tmp_path, port)
    text = a2l_text(cfg)
    assert f"XCP_ON_TCP_IP 0x0100 {port}" in text or f"XCP_ON_TCP_IP 0x100 {port}" in text
    meas, _, epk = import_a2l(text, tmp_path)
    app = udp_app(port, "TCP")
    daq = collector([daq_list("ten_ms", 1, ["Plant.w_e_rad_s", "Strategy.Gear"], meas)])
    d = daemon_factory(config=cfg)
    with master(app, policy=daq) as x:
        x.connect()
        assert x.identifier(1) == "tcu_emu"
        x.cond_unlock()
        x.setMta(0x0003_0000)
        assert x.upload(len(epk)).decode() == epk
        daq.setup()
        daq.start()
        time.sleep(2.0)
        daq.stop()
        x.disconnect()
    got = [ts for _, ts, _ in daq.samples[0]]
    code, err = d.stop()
    assert code == 0, err[-2000:]
    assert "XCP on TCP on 127.0.0.1" in err, err[-2000:]
    print(f"\nXCP on TCP: {len(got)} DAQ samples on the 10 ms event in 2 s")
    assert 180 <= len(got) <= 210, len(got)
    assert all(b - a == 10_000_000 for a, b in zip(got, got[1:])), "every sample, 10 ms apart"


def _bus_reader(stop, out):
    """TCU_Status and TCU_Speeds from the bus, with the host's time."""
    with open_bus() as bus:
        while not stop.is_set():
            m = bus.recv(timeout=0.05)
            if m is None:
                continue
            if m.arbitration_id == STATUS.frame_id:
                v = DB.decode_message(m.arbitration_id, m.data, decode_choices=False)
                out.append((time.time(), "gear", v["GearActual"], v["GearTarget"]))
            elif m.arbitration_id == SPEEDS.frame_id:
                v = DB.decode_message(m.arbitration_id, m.data, decode_choices=False)
                out.append((time.time(), "speed", v["VehicleSpeed"], None))


def _first_shift_start_kmh(bus):
    """The vehicle speed when GearTarget first goes from 1 to 2."""
    speed, target = None, None
    for _, kind, a, b in bus:
        if kind == "speed":
            speed = a
        elif kind == "gear":
            if target == 1 and b == 2:
                return speed
            target = b
    return None


def _offline_shift_start_kmh(tmp_path):
    out = tmp_path / "offline.csv"
    sp.run([str(BIN), "simulate", "--drive", str(CYCLE), "--out", str(out), "--quiet"], check=True,
           capture_output=True, timeout=120)
    import csv
    prev = None
    for r in csv.DictReader(out.open()):
        if prev == "1" and r["gear_target"] == "2":
            return float(r["vehicle_kmh"])
        prev = r["gear_target"]
    return None


def test_daq_lists_and_a_calibrated_upshift_in_a_drive(daemon_factory, tmp_path):
    """DAQ of 20 signals on the 10 ms event and one on the 1 ms event for
    10 s of a drive, against the TCU's frames; the 1->2 upshift speed
    written over XCP before the drive moves the shift."""
    port = free_udp_port()
    cfg = xcp_config(tmp_path, port)
    meas, chars, _ = import_a2l(a2l_text(cfg), tmp_path)
    floats = [n for n, (t, _) in meas.items() if t == "FLOAT32_IEEE" and n.startswith(("Plant.", "Strategy."))]
    names = ["Plant.VehicleSpeed_kmh", "Strategy.Gear"] + [n for n in floats if n != "Plant.VehicleSpeed_kmh"][:18]
    assert len(names) == 20
    app = udp_app(port)
    daq = collector([daq_list("ten_ms", 1, names, meas), daq_list("one_ms", 0, ["Plant.VehicleSpeed_kmh"], meas)])
    samples = daq.samples
    d = daemon_factory(config=cfg)
    ecm = sp.Popen([str(BIN), "ecm", "--can", IFACE, "--dbc", str(DBC)], stderr=sp.PIPE, text=True)
    stop = threading.Event()
    bus = []
    reader = threading.Thread(target=_bus_reader, args=(stop, bus))
    reader.start()
    try:
        with master(app, policy=daq) as x:
            x.connect()
            x.cond_unlock()
            # The 1->2 upshift at light and full pedal: 26 and 36 km/h (the
            # default 15 and 32); at the cycle's 60 % pedal, 32 km/h.
            up = chars["Strategy.Upshift_kmh"]
            x.setMta(up)
            x.download(struct.pack("<2f", 26.0, 36.0))
            assert struct.unpack("<2f", x.shortUpload(8, up)) == (26.0, 36.0)
            daq.setup()
            drive = sp.Popen([str(BIN), "drive", "--can", IFACE, "--dbc", str(DBC), "--cycle", str(CYCLE)],
                             stderr=sp.PIPE, text=True)
            daq.start()
            t0 = time.time()
            time.sleep(10.0)
            daq.stop()
            t1 = time.time()
            drive_err = drive.communicate(timeout=60)[1]
            x.disconnect()
    finally:
        stop.set()
        reader.join()
        ecm.send_signal(2)
        ecm.wait(timeout=20)
    code, err = d.stop()
    (OUT / "xcp_drive_tcu.log").write_text(err)
    assert code == 0 and drive.returncode == 0, (err[-2000:], drive_err[-2000:])
    assert "XCP: calibration Strategy.Upshift_kmh[0] 15 -> 26" in err, err[-3000:]

    # Sample counts, timestamps.
    span = t1 - t0
    ten, one = samples[0], samples[1]
    print(f"\nDAQ over UDP for {span:.1f} s: {len(ten)} samples of 20 signals on the 10 ms event, "
          f"{len(one)} of 1 on the 1 ms event")
    assert 0.9 * span / 0.010 <= len(ten) <= 1.05 * span / 0.010, len(ten)
    assert 0.9 * span / 0.001 <= len(one) <= 1.05 * span / 0.001, len(one)
    for got, period_ns in ((ten, 10_000_000), (one, 1_000_000)):
        ts = [s[1] for s in got]
        steps = [b - a for a, b in zip(ts, ts[1:])]
        assert all(s > 0 for s in steps), "monotonic slave timestamps"
        assert sorted(steps)[len(steps) // 2] == period_ns, sorted(steps)[len(steps) // 2]
    # Values against the TCU's own frames: each frame's speed and gear
    # found in a DAQ sample of the 10 ms list within 20 ms (host time) of
    # it, to the DBC's resolution (0.25 km/h) plus one period of change.
    speeds = [(t, v) for t, k, v, _ in bus if k == "speed" and t0 + 0.5 < t < t1 - 0.5]
    gears = [(t, v) for t, k, v, _ in bus if k == "gear" and t0 + 0.5 < t < t1 - 0.5]
    assert len(speeds) > 100 and len(gears) > 100, (len(speeds), len(gears))

    def near(t):
        return [s[2] for s in ten if abs(s[0] - t) <= 0.020]

    speed_ok = sum(any(abs(p["Plant.VehicleSpeed_kmh"] - v) <= 0.25 + 0.1 for p in near(t)) for t, v in speeds)
    gear_ok = sum(any(int(p["Strategy.Gear"]) == v for p in near(t)) for t, v in gears)
    print(f"bus frames matched by a DAQ sample: speed {speed_ok}/{len(speeds)}, gear {gear_ok}/{len(gears)}")
    assert speed_ok >= 0.95 * len(speeds) and gear_ok >= 0.95 * len(gears)
    assert max(p["Plant.VehicleSpeed_kmh"] for _, _, p in one) > 20.0, "the drive moved"

    live = _first_shift_start_kmh(bus)
    offline = _offline_shift_start_kmh(tmp_path)
    print(f"1->2 upshift starts at {live} km/h with the calibration downloaded, {offline} km/h offline "
          f"with the default schedule (table at 60 % pedal: 32.0 and 25.2)")
    assert offline is not None and 24.0 <= offline <= 26.5, offline
    assert live is not None and 31.0 <= live <= 34.0, live


def _can_app(channel):
    from pyxcp.config import create_application_from_config, set_application
    # pyxcp's names as its docs give them: CAN_ID_MASTER is the ID the
    # master sends on (the TCU's [xcp] can_id_master), CAN_ID_SLAVE the
    # one the slave answers on (can_id_slave).
    app = create_application_from_config({
        "Transport": {"CAN": {"interface": "socketcan", "channel": channel, "can_id_master": 0x7F0,
                              "can_id_slave": 0x7F1}},
        "General": {"seed_n_key_function": key_for_seed},
    })
    app.transport.layer = "CAN"
    set_application(app)
    return app


@pytest.mark.kernel
def test_pyxcp_over_can_on_vcan0(daemon_factory, tmp_path):
    port = free_udp_port()
    cfg = xcp_config(tmp_path, port, "can_id_master = 0x7F0\ncan_id_slave = 0x7F1\n")
    meas, chars, epk = import_a2l(a2l_text(cfg), tmp_path)
    app = _can_app(IFACE)
    d = daemon_factory(config=cfg)
    daq = collector([daq_list("ten_ms", 1, ["Plant.VehicleSpeed_kmh", "Strategy.Gear", "Plant.w_e_rad_s"], meas)])
    stop = threading.Event()
    counts = {"res": 0, "bits": 0}

    def count():
        with open_bus() as bus:
            while not stop.is_set():
                m = bus.recv(timeout=0.05)
                if m is not None and m.arbitration_id == 0x7F1:
                    counts["res"] += 1
                    # A classic standard frame's bits without stuffing:
                    # 47 of frame, 8 per data byte.
                    counts["bits"] += 47 + 8 * m.dlc

    with master(app, policy=daq) as x:
        x.connect()
        assert x.slaveProperties.maxCto == 8 and x.slaveProperties.maxDto == 8
        assert x.identifier(1) == "tcu_emu"
        x.cond_unlock()
        x.setMta(0x0003_0000)
        assert x.fetch(len(epk)).decode() == epk, "UPLOADs over CAN, 7 bytes a frame"
        k = chars["Strategy.LockSlip_rad_s"]
        x.setMta(k)
        x.download(struct.pack("<f", 4.5))
        assert struct.unpack("<f", x.shortUpload(4, k))[0] == 4.5
        daq.setup()
        counter = threading.Thread(target=count)
        counter.start()
        daq.start()
        time.sleep(3.0)
        daq.stop()
        stop.set()
        counter.join()
        x.disconnect()
    got = [ts for _, ts, _ in daq.samples[0]]
    code, err = d.stop()
    assert code == 0, err[-2000:]
    assert "XCP: calibration Strategy.LockSlip_rad_s[0]" in err, err[-2000:]
    print(f"\nXCP on CAN: {len(got)} DAQ samples of 3 signals on the 10 ms event in 3 s; the slave's ID "
          f"carried {counts['res']} frames, {counts['bits'] / 3.0 / 1000:.1f} kbit/s "
          f"({counts['bits'] / 3.0 / 5000:.1f} % of 500 kbit/s)")
    assert len(got) >= 0.8 * 300, len(got)
    assert all(b > a for a, b in zip(got, got[1:]))
