"""The baseline of `cargo bench --bench telemetry_store`: a plain Python script writing
the same telemetry rows into the same table and index, with the store's pragmas (WAL,
synchronous=NORMAL, foreign keys on), using only the standard library's sqlite3.

Usage: python3 telemetry_baseline.py DB SESSION_ID ROWS ROWS_PER_TRANSACTION FIRST_INDEX
Prints one JSON line: {"rows": N, "seconds": S, "rows_per_s": R}.
"""

import json
import sqlite3
import sys
import time

INSERT = (
    "INSERT INTO telemetry (session_id, t_s, state, fx_n, fy_n, fz_n, tx_nm, ty_nm, tz_nm, "
    "theta_x_rad, theta_y_rad, yaw_rad, depth_m, vx_m_s, vy_m_s, vz_m_s, "
    "wx_rad_s, wy_rad_s, wz_rad_s, true_theta_x_rad, true_theta_y_rad, true_yaw_rad) "
    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
)


def row(session_id, i):
    # The values of the Rust bench's `sample(i)`.
    t_s = i * 0.002
    return (session_id, t_s, "plugging_in", 0.1, -0.2, -30.0 + t_s, 0.01, 0.02, 0.0,
            0.01, -0.01, 0.0, 0.001 * t_s, 0.0, 0.0, 0.005, 0.0, 0.0, 0.0,
            0.002, -0.001, 0.0)


def main():
    db, session_id, rows, per_tx, first = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:6])
    conn = sqlite3.connect(db, isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    conn.execute("PRAGMA foreign_keys=ON")
    start = time.perf_counter()
    done = 0
    while done < rows:
        n = min(per_tx, rows - done)
        conn.execute("BEGIN IMMEDIATE")
        conn.executemany(INSERT, (row(session_id, first + done + k) for k in range(n)))
        conn.execute("COMMIT")
        done += n
    seconds = time.perf_counter() - start
    conn.close()
    print(json.dumps({"rows": rows, "seconds": seconds, "rows_per_s": rows / seconds}))


if __name__ == "__main__":
    main()
