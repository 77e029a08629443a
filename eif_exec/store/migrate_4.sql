-- Version 3 to 4: a job's priority (higher runs first: create_job places it in the queue
-- after the jobs of its priority or higher), the audit log of the API's state changes by
-- key name, and the log of notification deliveries (one row per target and event: the
-- API process that inserts it delivers it). Split on semicolons as schema.sql is.

ALTER TABLE jobs ADD COLUMN priority INTEGER NOT NULL DEFAULT 0;
CREATE TABLE IF NOT EXISTS audit (
    t_ns     INTEGER NOT NULL,
    key_name TEXT,
    role     TEXT NOT NULL,
    method   TEXT NOT NULL,
    path     TEXT NOT NULL,
    status   INTEGER NOT NULL,
    client   TEXT
);
CREATE INDEX IF NOT EXISTS audit_by_time ON audit (t_ns);
CREATE TABLE IF NOT EXISTS deliveries (
    id         TEXT PRIMARY KEY,
    target     TEXT NOT NULL,
    topic      TEXT NOT NULL,
    job_id     TEXT NOT NULL,
    seq        INTEGER NOT NULL,
    outcome    TEXT NOT NULL CHECK (outcome IN ('pending', 'delivered', 'failed')),
    attempts   INTEGER NOT NULL DEFAULT 0,
    status     INTEGER,
    error      TEXT,
    created_ns INTEGER NOT NULL,
    updated_ns INTEGER NOT NULL,
    UNIQUE (target, topic, job_id, seq)
);
CREATE INDEX IF NOT EXISTS deliveries_by_time ON deliveries (created_ns)
