"""Reference helpers written from the README's text alone (not from the Rust
code): the Counter/CRC rule, and paths."""
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]
DBC = ROOT / "dbc" / "tcu.dbc"
BIN = pathlib.Path(os.environ.get("TCU_EMU_BIN", ROOT / "target" / "release" / "tcu-emu"))
CORPUS = pathlib.Path(os.environ.get("TCU_DBC_CORPUS", ROOT.parent / "shared" / "dbc-corpus"))


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850, bit by bit: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def e2e_crc(data_id: int, payload: bytes) -> int:
    """CRC of our contract: data ID low byte, high byte, then payload bytes 1..7."""
    return crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + bytes(payload[1:]))


def data_id(message) -> int | None:
    attr = message.dbc.attributes.get("E2EDataID") if message.dbc else None
    return attr.value if attr is not None and attr.value else None


def protect(message, payload: bytearray) -> bytearray:
    """Fills byte 0 with the CRC (payload must already hold the counter)."""
    did = data_id(message)
    payload[0] = e2e_crc(did, payload)
    return payload
