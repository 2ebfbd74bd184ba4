-- The station service's schema. Times are Unix milliseconds (INTEGER, UTC); physical
-- values are SI with the unit in the column name. JSON columns are checked with
-- json_valid; enums with CHECK, mirroring the Rust enums in server/store/.

CREATE TABLE stations (
    id TEXT PRIMARY KEY NOT NULL CHECK (length(id) BETWEEN 1 AND 64),
    created_at_ms INTEGER NOT NULL,
    -- The interrupted session that locks this station until an operator acknowledges it
    -- (the plug may still be in the car). NULL: unlocked.
    locked_by_session_id TEXT REFERENCES sessions (id)
);

CREATE TABLE api_keys (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL CHECK (length(name) BETWEEN 1 AND 100),
    role TEXT NOT NULL CHECK (role IN ('operator', 'app')),
    -- SHA-256 of the whole presented key; the key itself is never stored.
    sha256 BLOB NOT NULL UNIQUE CHECK (length(sha256) = 32),
    created_at_ms INTEGER NOT NULL,
    revoked_at_ms INTEGER
);

CREATE TABLE sessions (
    id TEXT PRIMARY KEY NOT NULL,
    station_id TEXT NOT NULL REFERENCES stations (id),
    vehicle_id TEXT NOT NULL,
    -- The key that created the session (an app sees only its own); NULL when the service
    -- created it itself.
    owner_key_id INTEGER REFERENCES api_keys (id),
    state TEXT NOT NULL CHECK (state IN (
        'queued', 'preparing', 'approaching', 'plugging_in', 'charging', 'plugging_out',
        'retracting', 'completed', 'failed', 'aborted', 'interrupted')),
    scenario TEXT CHECK (scenario IS NULL OR json_valid(scenario)),
    socket_pose TEXT NOT NULL CHECK (json_valid(socket_pose)),
    result TEXT CHECK (result IS NULL OR json_valid(result)),
    failure_reason TEXT,
    failure_detail TEXT,
    created_at_ms INTEGER NOT NULL,
    updated_at_ms INTEGER NOT NULL
);

CREATE INDEX sessions_by_created ON sessions (created_at_ms DESC, id);
CREATE INDEX sessions_by_state ON sessions (state, created_at_ms DESC);
CREATE INDEX sessions_by_station ON sessions (station_id, state);

CREATE TABLE session_events (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    -- 0 is the creation (from_state NULL, to_state 'queued'); each transition adds one.
    seq INTEGER NOT NULL CHECK (seq >= 0),
    at_ms INTEGER NOT NULL,
    from_state TEXT CHECK (from_state IS NULL OR from_state IN (
        'queued', 'preparing', 'approaching', 'plugging_in', 'charging', 'plugging_out',
        'retracting', 'completed', 'failed', 'aborted', 'interrupted')),
    to_state TEXT NOT NULL CHECK (to_state IN (
        'queued', 'preparing', 'approaching', 'plugging_in', 'charging', 'plugging_out',
        'retracting', 'completed', 'failed', 'aborted', 'interrupted')),
    detail TEXT,
    PRIMARY KEY (session_id, seq)
) WITHOUT ROWID;

-- One row per control cycle of plug-in and plug-out. The values are nullable because
-- SQLite stores a NaN as NULL: a NaN sample is kept (and read back as NaN) rather than
-- failing its whole batch.
CREATE TABLE telemetry (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    t_s REAL NOT NULL,
    -- The session state the sample was taken in ("phase" in the CSV).
    state TEXT NOT NULL CHECK (state IN (
        'queued', 'preparing', 'approaching', 'plugging_in', 'charging', 'plugging_out',
        'retracting', 'completed', 'failed', 'aborted', 'interrupted')),
    fx_n REAL, fy_n REAL, fz_n REAL,
    tx_nm REAL, ty_nm REAL, tz_nm REAL,
    theta_x_rad REAL, theta_y_rad REAL, yaw_rad REAL,
    depth_m REAL,
    vx_m_s REAL, vy_m_s REAL, vz_m_s REAL,
    wx_rad_s REAL, wy_rad_s REAL, wz_rad_s REAL
);

CREATE INDEX telemetry_by_session_time ON telemetry (session_id, t_s);

CREATE TABLE parameter_sets (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL CHECK (length(name) BETWEEN 1 AND 100),
    provenance TEXT NOT NULL CHECK (provenance IN ('paper', 'calibration', 'operator')),
    -- The serialised control::plug::ControllerConfig.
    config TEXT NOT NULL CHECK (json_valid(config)),
    created_at_ms INTEGER NOT NULL,
    active INTEGER NOT NULL DEFAULT 0 CHECK (active IN (0, 1))
);

-- At most one active parameter set.
CREATE UNIQUE INDEX parameter_sets_one_active ON parameter_sets (active) WHERE active = 1;
