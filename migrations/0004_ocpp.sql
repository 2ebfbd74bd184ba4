-- Who charges, as the session was asked for: an OCPP id tag (1 to 20 characters), from
-- the REST request's `id_tag` or the central system's RemoteStartTransaction. NULL: the
-- station's default tag (and every session stored before this).
ALTER TABLE sessions ADD COLUMN id_tag TEXT
    CHECK (id_tag IS NULL OR length(id_tag) BETWEEN 1 AND 20);

-- The charge point's outbox: every transaction message (StartTransaction, its
-- MeterValues, StopTransaction) is stored here before it is sent, and sent in `seq`
-- order, once, after any reconnect or restart (OCPP 1.6 §4.7 "Transaction-related
-- messages"). A message is deleted when the central system has answered it.
CREATE TABLE ocpp_outbox (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    station_id TEXT NOT NULL REFERENCES stations (id),
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    action TEXT NOT NULL
        CHECK (action IN ('StartTransaction', 'MeterValues', 'StopTransaction')),
    -- The payload; for MeterValues and StopTransaction without its `transactionId`,
    -- which the central system gives in its answer to the StartTransaction.
    payload TEXT NOT NULL CHECK (json_valid(payload)),
    -- Times a send was not answered with a CALLRESULT (a CALLERROR, a timeout).
    attempts INTEGER NOT NULL DEFAULT 0,
    created_at_ms INTEGER NOT NULL
);

CREATE INDEX ocpp_outbox_by_station ON ocpp_outbox (station_id, seq);

-- One row per session that started an OCPP transaction: its id in the central system
-- (NULL until the StartTransaction is answered), the meter's register as last seen,
-- and whether its StopTransaction is in the outbox (or sent).
CREATE TABLE ocpp_transactions (
    session_id TEXT PRIMARY KEY REFERENCES sessions (id) ON DELETE CASCADE,
    station_id TEXT NOT NULL REFERENCES stations (id),
    id_tag TEXT NOT NULL,
    transaction_id INTEGER,
    meter_start_wh INTEGER NOT NULL,
    last_register_wh INTEGER NOT NULL,
    started_at_ms INTEGER NOT NULL,
    stopped INTEGER NOT NULL DEFAULT 0 CHECK (stopped IN (0, 1))
);
