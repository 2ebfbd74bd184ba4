"""The baseline of `cargo bench --bench telemetry_store`: a plain Python script writing
the same telemetry samples a row each, into the row-per-sample table and index the
store used before it stored chunks, with the store's pragmas (WAL, synchronous=NORMAL,
foreign keys on), using only the standard library's sqlite3.

Usage: python3 telemetry_baseline.py DB SESSION_ID ROWS_CSV ROWS_PER_TRANSACTION
ROWS_CSV holds one sample a line (t_s, state, then the 20 values in the table's column
order, SI, empty for NULL), as the bench writes it; it is read before the clock starts.
Prints one JSON line: {"rows": N, "seconds": S, "rows_per_s": R}.
"""

import csv
import json
import sqlite3
import sys
import time

# The table and index as the store had them (migrations 1 and 2).
SCHEMA = """
CREATE TABLE telemetry (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    t_s REAL NOT NULL,
    state TEXT NOT NULL CHECK (state IN (
        'queued', 'preparing', 'approaching', 'plugging_in', 'charging', 'plugging_out',
        'retracting', 'completed', 'failed', 'aborted', 'interrupted')),
    fx_n REAL, fy_n REAL, fz_n REAL,
    tx_nm REAL, ty_nm REAL, tz_nm REAL,
    theta_x_rad REAL, theta_y_rad REAL, yaw_rad REAL,
    depth_m REAL,
    vx_m_s REAL, vy_m_s REAL, vz_m_s REAL,
    wx_rad_s REAL, wy_rad_s REAL, wz_rad_s REAL,
    true_theta_x_rad REAL, true_theta_y_rad REAL, true_yaw_rad REAL
);
CREATE INDEX telemetry_by_session_time ON telemetry (session_id, t_s);
"""

INSERT = (
    "INSERT INTO telemetry (session_id, t_s, state, fx_n, fy_n, fz_n, tx_nm, ty_nm, tz_nm, "
    "theta_x_rad, theta_y_rad, yaw_rad, depth_m, vx_m_s, vy_m_s, vz_m_s, "
    "wx_rad_s, wy_rad_s, wz_rad_s, true_theta_x_rad, true_theta_y_rad, true_yaw_rad) "
    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)"
)


def main():
    db, session_id, rows_csv, per_tx = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    with open(rows_csv, newline="") as f:
        rows = [
            (session_id, float(r[0]), r[1], *(float(x) if x else None for x in r[2:]))
            for r in csv.reader(f)
        ]
    conn = sqlite3.connect(db, isolation_level=None)
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    conn.execute("PRAGMA foreign_keys=ON")
    conn.executescript(SCHEMA)
    start = time.perf_counter()
    for at in range(0, len(rows), per_tx):
        conn.execute("BEGIN IMMEDIATE")
        conn.executemany(INSERT, rows[at:at + per_tx])
        conn.execute("COMMIT")
    seconds = time.perf_counter() - start
    conn.close()
    print(json.dumps({"rows": len(rows), "seconds": seconds, "rows_per_s": len(rows) / seconds}))


if __name__ == "__main__":
    main()
