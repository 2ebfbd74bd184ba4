-- Telemetry in chunks: one row per run of up to 500 consecutive samples of a session,
-- their values in one BLOB, column by column, as fixed-point deltas (the encoding is
-- server/store/chunk.rs). A row per sample took about 270 bytes a sample; a chunk takes
-- a tenth of that. The writer appends to a session's last chunk until it is full, so
-- every commit (each 100 ms) stays durable.
CREATE TABLE telemetry_chunks (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    -- 0, 1, ... in time order within the session.
    seq INTEGER NOT NULL CHECK (seq >= 0),
    -- The earliest and latest t_s of its samples, for time-range reads.
    min_t_s REAL NOT NULL,
    max_t_s REAL NOT NULL,
    samples INTEGER NOT NULL CHECK (samples BETWEEN 1 AND 500),
    data BLOB NOT NULL,
    PRIMARY KEY (session_id, seq)
);

-- The rows of the old table are converted by the store when it opens the file (the
-- encoding is not SQL), session by session, and the table is then dropped.
ALTER TABLE telemetry RENAME TO telemetry_rows_v1;
