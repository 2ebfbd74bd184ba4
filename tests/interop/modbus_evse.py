"""A standard Modbus TCP client (pymodbus) against the simulated station's EVSE.

Reads the ESP32-EVSE register map's state block (100-112) and meter block (200-218) with
function 03 until the control pilot's state is B (a car connected, a plug seated) or a
bound passes, and reads register 300 (outside the served map) to see the exception the
server answers. Prints what it read as one JSON line; exits non-zero, saying why, on any
failure. Used by tests/station/simstation_interop.rs.

Usage: python3 modbus_evse.py HOST:PORT
"""

import json
import sys
import time

from pymodbus.client import ModbusTcpClient

UNIT = 1


def read(client, address, count):
    try:
        return client.read_holding_registers(address=address, count=count, device_id=UNIT)
    except TypeError:  # pymodbus before 3.10 called it `slave`
        return client.read_holding_registers(address=address, count=count, slave=UNIT)


def words(client, address, count):
    rr = read(client, address, count)
    if rr.isError():
        sys.exit(f"reading {count} registers at {address} failed: {rr}")
    return rr.registers


def state_name(word):
    letter, digit = word >> 8, word & 0xFF
    return chr(letter) + (chr(digit) if digit else "")


def pair(block, i):
    return (block[i] << 16) | block[i + 1]


def main():
    host, port = sys.argv[1].rsplit(":", 1)
    client = ModbusTcpClient(host, port=int(port), timeout=2)
    if not client.connect():
        sys.exit(f"cannot connect to {sys.argv[1]}")
    deadline = time.monotonic() + 20
    while True:
        state = words(client, 100, 13)
        name = state_name(state[0])
        if name.startswith("B") or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    meter = words(client, 200, 19)
    outside = read(client, 300, 1)
    client.close()
    print(
        json.dumps(
            {
                "state": name,
                "error_bits": pair(state, 1),
                "enabled": state[3],
                "charging_current_a10": state[6],
                "power_w": meter[0],
                "energy_wh": pair(meter, 5),
                "voltage_mv": [pair(meter, 7), pair(meter, 9), pair(meter, 11)],
                "outside_is_error": outside.isError(),
                "outside_exception_code": getattr(outside, "exception_code", None),
            }
        )
    )


if __name__ == "__main__":
    main()
