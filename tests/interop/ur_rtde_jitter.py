"""The inter-arrival of RTDE packages as SDU's ur_rtde (from PyPI) receives them from the
simulated e-Series controller at 500 Hz: the baseline `benches/rtde_receive.rs` puts our
driver beside. Prints one JSON line: the gaps between the moments new packages were seen
(µs), the controller-time steps that were larger than one period, and how often this
script looked.

ur_rtde receives on a C++ thread of its own and keeps only the latest package; Python
sees a new one when `getTimestamp()` changes. This script looks every POLL_S (with the
thread's timer slack at 1 ns, so that the sleep is that long and not the default
50 µs more); the median look interval it reports is the measurement's resolution.

Usage: python3 ur_rtde_jitter.py HOST SECONDS
"""

import ctypes
import json
import sys
import time

import rtde_receive

POLL_S = 10e-6
PR_SET_TIMERSLACK = 29
PERIOD_S = 1.0 / 500.0


def main():
    host, secs = sys.argv[1], float(sys.argv[2])
    libc = ctypes.CDLL(None, use_errno=True)
    slack_ok = libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    r = rtde_receive.RTDEReceiveInterface(host, 500.0)
    if not r.isConnected():
        sys.exit(f"ur_rtde did not connect to {host}")
    # Wait for the stream to run before timing it.
    first = r.getTimestamp()
    deadline = time.monotonic() + 5.0
    while r.getTimestamp() == first:
        if time.monotonic() > deadline:
            sys.exit("ur_rtde received nothing in 5 s")
        time.sleep(1e-3)

    seen_ns, stamps = [], []
    looks = 0
    last = r.getTimestamp()
    end = time.perf_counter_ns() + int(secs * 1e9)
    while (now := time.perf_counter_ns()) < end:
        ts = r.getTimestamp()
        looks += 1
        if ts != last:
            seen_ns.append(now)
            stamps.append(ts)
            last = ts
        time.sleep(POLL_S)
    r.disconnect()

    gaps_us = [(b - a) / 1e3 for a, b in zip(seen_ns, seen_ns[1:])]
    # A controller-time step over 1.5 periods: packages the client never showed.
    skipped = sum(
        round((b - a) / PERIOD_S) - 1 for a, b in zip(stamps, stamps[1:]) if b - a > 1.5 * PERIOD_S
    )
    print(
        json.dumps(
            {
                "packages_seen": len(seen_ns),
                "gaps_us": gaps_us,
                "skipped_per_controller_time": skipped,
                "look_interval_us": secs * 1e6 / max(looks, 1),
                "timer_slack_1ns": slack_ok,
            }
        )
    )


if __name__ == "__main__":
    main()
