"""A third-party RTDE client (SDU's ur_rtde, from PyPI) against the simulated e-Series
controller: it negotiates protocol v2 and sets up its own large output recipe of
e-Series variables at 500 Hz. Prints what it received as one JSON line; exits non-zero,
saying why, on any failure. Used by tests/simstation_interop.rs.

ur_rtde always connects to port 30004, so the station serves the standard ports on a
127.x.y.z address of its own.

Usage: python3 ur_rtde_receive.py HOST
"""

import json
import math
import sys
import time

import rtde_receive


def main():
    host = sys.argv[1]
    r = rtde_receive.RTDEReceiveInterface(host, 500.0)
    if not r.isConnected():
        sys.exit(f"ur_rtde did not connect to {host}")
    t0 = r.getTimestamp()
    time.sleep(0.5)
    t1 = r.getTimestamp()
    pose = r.getActualTCPPose()
    q = r.getActualQ()
    out = {
        "timestamp_advanced_s": t1 - t0,
        "tcp_pose": pose,
        "q": q,
        "robot_mode": r.getRobotMode(),
        "safety_mode": r.getSafetyMode(),
        "speed_scaling": r.getSpeedScaling(),
    }
    r.disconnect()
    if not all(math.isfinite(v) for v in pose + q):
        sys.exit(f"non-finite pose or joints: {out}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
