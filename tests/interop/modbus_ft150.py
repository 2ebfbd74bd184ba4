"""A standard Modbus RTU client (pymodbus) against the simulated FT-150's serial line.

Reads the firmware version (registers 500-502) and the serial number (510-513) with
function 03, starts the stream by writing 0x0200 to register 410 with function 16, and
checks that CRC-valid 16-byte stream frames then arrive. Prints what it read as one JSON
line; exits non-zero, saying why, on any failure. Used by tests/simstation_interop.rs.

Usage: python3 modbus_ft150.py /dev/pts/N
"""

import json
import sys
import time

from pymodbus.client import ModbusSerialClient

SLAVE = 9


def crc16_modbus(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def read(client, address, count):
    try:
        rr = client.read_holding_registers(address=address, count=count, device_id=SLAVE)
    except TypeError:  # pymodbus before 3.10 called it `slave`
        rr = client.read_holding_registers(address=address, count=count, slave=SLAVE)
    if rr.isError():
        sys.exit(f"reading {count} registers at {address} failed: {rr}")
    return rr.registers


def main():
    port = sys.argv[1]
    client = ModbusSerialClient(
        port=port, baudrate=19200, bytesize=8, parity="N", stopbits=1, timeout=1
    )
    if not client.connect():
        sys.exit(f"cannot open {port}")
    firmware = read(client, 500, 3)
    serial = read(client, 510, 4)
    try:
        wr = client.write_registers(address=410, values=[0x0200], device_id=SLAVE)
    except TypeError:
        wr = client.write_registers(address=410, values=[0x0200], slave=SLAVE)
    # The reply may be lost in the first frames (the sensor starts streaming at once);
    # the frames are the proof.
    reply_ok = not wr.isError()
    line = client.socket
    buf = b""
    frames = 0
    deadline = time.monotonic() + 5.0
    while frames < 10 and time.monotonic() < deadline:
        buf += line.read(64)
        i = 0
        while i + 16 <= len(buf):
            f = buf[i : i + 16]
            if f[0] == 0x20 and f[1] == 0x4E and crc16_modbus(f[:14]) == f[14] | (f[15] << 8):
                frames += 1
                i += 16
            else:
                i += 1
        buf = buf[i:]
    client.close()
    if frames < 10:
        sys.exit(f"only {frames} valid stream frames within 5 s")
    print(json.dumps({"firmware": firmware, "serial": serial, "frames": frames, "start_reply_ok": reply_ok}))


if __name__ == "__main__":
    main()
