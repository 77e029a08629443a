-- Version 2 to 3: a job's priority, the audit log and the notification deliveries (as
-- SQLite's migrate_4.sql). Split on semicolons as postgres_schema.sql is.

ALTER TABLE jobs ADD COLUMN IF NOT EXISTS priority INTEGER NOT NULL DEFAULT 0;
CREATE TABLE IF NOT EXISTS audit (
    t_ns     BIGINT NOT NULL,
    key_name TEXT,
    role     TEXT NOT NULL,
    method   TEXT NOT NULL,
    path     TEXT NOT NULL,
    status   INTEGER NOT NULL,
    client   TEXT,
    ord      BIGSERIAL
);
CREATE INDEX IF NOT EXISTS audit_by_time ON audit (t_ns);
CREATE TABLE IF NOT EXISTS deliveries (
    id         TEXT PRIMARY KEY,
    target     TEXT NOT NULL,
    topic      TEXT NOT NULL,
    job_id     TEXT NOT NULL,
    seq        BIGINT NOT NULL,
    outcome    TEXT NOT NULL CHECK (outcome IN ('pending', 'delivered', 'failed')),
    attempts   INTEGER NOT NULL DEFAULT 0,
    status     INTEGER,
    error      TEXT,
    created_ns BIGINT NOT NULL,
    updated_ns BIGINT NOT NULL,
    ord        BIGSERIAL,
    UNIQUE (target, topic, job_id, seq)
);
CREATE INDEX IF NOT EXISTS deliveries_by_time ON deliveries (created_ns)
