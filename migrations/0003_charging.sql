-- While a session charges, each change of the EVSE's control pilot (IEC 61851-1 state
-- A..F) is an event of its history: from_state = to_state = 'charging', the pilot's new
-- state here. NULL on every state transition and in sessions stored before this.
ALTER TABLE session_events ADD COLUMN cp_state TEXT
    CHECK (cp_state IS NULL OR cp_state IN ('A', 'B', 'C', 'D', 'E', 'F'));

-- What the session was asked to charge to, as the API took it ({"energy_wh": N} or
-- {"soc_pct": N}); NULL: until the car is full or the station's maximum duration.
ALTER TABLE sessions ADD COLUMN target TEXT CHECK (target IS NULL OR json_valid(target));

-- One row per EVSE poll while a session charges (10 a second): the pilot, the meter and,
-- where the station knows it (a simulated car), the state of charge.
CREATE TABLE charging_samples (
    session_id TEXT NOT NULL REFERENCES sessions (id) ON DELETE CASCADE,
    -- Since charging began.
    t_s REAL NOT NULL,
    cp_state TEXT NOT NULL CHECK (cp_state IN ('A', 'B', 'C', 'D', 'E', 'F')),
    pwm INTEGER NOT NULL CHECK (pwm IN (0, 1)),
    -- NULL while the meter does not answer.
    power_w REAL,
    energy_wh INTEGER,
    current_l1_a REAL, current_l2_a REAL, current_l3_a REAL,
    soc_pct REAL
);

CREATE INDEX charging_samples_by_session_time ON charging_samples (session_id, t_s);
