-- The PostgreSQL job store's schema at version 3 (eif_schema.version, SCHEMA_VERSION in
-- postgres.py), run once, in one transaction, to create a new store. The tables are those
-- of schema.sql (SQLite's, at its version 2) with PostgreSQL's types: docs/store.md.
--
-- postgres.py splits this file on every semicolon, so no semicolon may appear inside a
-- comment or a string literal. The CHECKs list eif_exec.events.JobState and DefectKind
-- (the tests compare them).

CREATE TABLE eif_schema (
    application TEXT NOT NULL,
    version     INTEGER NOT NULL
);

CREATE TABLE jobs (
    id              TEXT PRIMARY KEY,
    state           TEXT NOT NULL CHECK (state IN ('queued', 'running', 'paused', 'completed', 'failed', 'cancelled', 'interrupted')),
    plan            TEXT NOT NULL,
    source_format   TEXT NOT NULL,
    options_json    TEXT NOT NULL,
    cell            TEXT,
    created_ns      BIGINT NOT NULL,
    updated_ns      BIGINT NOT NULL,
    started_ns      BIGINT,
    finished_ns     BIGINT,
    queue_pos       INTEGER,
    steps_total     INTEGER NOT NULL CHECK (steps_total >= 0),
    bricks_total    INTEGER NOT NULL CHECK (bricks_total >= 0),
    bricks_done     INTEGER NOT NULL DEFAULT 0,
    cursor          INTEGER NOT NULL DEFAULT 0 CHECK (cursor >= 0),
    current_step    TEXT,
    current_step_ns BIGINT,
    reason          TEXT,
    error           TEXT,
    servo_iterations BIGINT NOT NULL DEFAULT 0,
    defects_json    TEXT NOT NULL DEFAULT '{}',
    for_cell        TEXT,
    worker          TEXT,
    control         TEXT CHECK (control IN ('pause', 'resume', 'cancel')),
    priority        INTEGER NOT NULL DEFAULT 0,
    ord             BIGSERIAL,
    CHECK ((state = 'queued') = (queue_pos IS NOT NULL))
);
CREATE INDEX jobs_by_created ON jobs (created_ns);
CREATE INDEX jobs_by_state ON jobs (state);
CREATE INDEX jobs_in_queue ON jobs (queue_pos) WHERE queue_pos IS NOT NULL;

CREATE TABLE job_texts (
    job_id       TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    source_text  TEXT NOT NULL,
    program_json TEXT NOT NULL
);

CREATE TABLE events (
    job_id  TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    seq     BIGINT NOT NULL CHECK (seq >= 1),
    t_ns    BIGINT NOT NULL,
    kind    TEXT NOT NULL,
    json    TEXT NOT NULL,
    PRIMARY KEY (job_id, seq)
);

CREATE TABLE steps (
    job_id      TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    seq         BIGINT NOT NULL,
    step_id     TEXT NOT NULL,
    step_index  INTEGER NOT NULL CHECK (step_index >= 0),
    kind        TEXT NOT NULL CHECK (kind IN ('peek', 'pick', 'place', 'inspect')),
    brick       TEXT NOT NULL,
    ok          BOOLEAN NOT NULL,
    iterations  INTEGER NOT NULL CHECK (iterations >= 0),
    duration_s  DOUBLE PRECISION NOT NULL CHECK (duration_s >= 0),
    offset_json TEXT,
    site        TEXT,
    site_offset_json TEXT,
    measured_json TEXT NOT NULL,
    error       TEXT,
    started_ns  BIGINT,
    finished_ns BIGINT NOT NULL,
    PRIMARY KEY (job_id, seq)
);
CREATE INDEX steps_placed ON steps (job_id, brick) WHERE kind = 'place' AND ok;

CREATE TABLE offsets (
    job_id  TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    site    TEXT NOT NULL,
    x_mm    DOUBLE PRECISION NOT NULL,
    y_mm    DOUBLE PRECISION NOT NULL,
    yaw_deg DOUBLE PRECISION NOT NULL,
    step_id TEXT NOT NULL,
    seq     BIGINT NOT NULL,
    t_ns    BIGINT NOT NULL,
    PRIMARY KEY (job_id, site)
);

CREATE TABLE defects (
    id          TEXT PRIMARY KEY,
    job_id      TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    seq         BIGINT NOT NULL,
    t_ns        BIGINT NOT NULL,
    kind        TEXT NOT NULL CHECK (kind IN ('loose', 'misplaced', 'pick_failed', 'place_failed')),
    brick       TEXT NOT NULL,
    step_id     TEXT NOT NULL,
    values_json TEXT NOT NULL,
    action      TEXT NOT NULL,
    message     TEXT NOT NULL,
    plan        TEXT NOT NULL,
    has_frame   BOOLEAN NOT NULL,
    ord         BIGSERIAL
);
CREATE INDEX defects_by_time ON defects (t_ns);
CREATE INDEX defects_by_job ON defects (job_id, t_ns);
CREATE INDEX defects_by_kind ON defects (kind, t_ns);
CREATE INDEX defects_by_plan ON defects (plan, t_ns);

CREATE TABLE defect_frames (
    defect_id TEXT PRIMARY KEY REFERENCES defects (id) ON DELETE CASCADE,
    jpeg      BYTEA NOT NULL
);

CREATE TABLE cells (
    name         TEXT PRIMARY KEY,
    worker       TEXT NOT NULL,
    state        TEXT NOT NULL,
    job_id       TEXT,
    started_ns   BIGINT NOT NULL,
    last_seen_ns BIGINT NOT NULL,
    lease_until_ns BIGINT NOT NULL DEFAULT 0,
    token        BIGINT NOT NULL DEFAULT 0
);

CREATE TABLE audit (
    t_ns     BIGINT NOT NULL,
    key_name TEXT,
    role     TEXT NOT NULL,
    method   TEXT NOT NULL,
    path     TEXT NOT NULL,
    status   INTEGER NOT NULL,
    client   TEXT,
    ord      BIGSERIAL
);
CREATE INDEX audit_by_time ON audit (t_ns);
CREATE TABLE deliveries (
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
CREATE INDEX deliveries_by_time ON deliveries (created_ns)
