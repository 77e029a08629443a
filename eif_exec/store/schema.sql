-- The job store's schema at version 4 (PRAGMA user_version, SCHEMA_VERSION in sqlite.py),
-- run once to create a new store (migrate_N.sql takes a version N - 1 store to N).
-- docs/store.md describes the tables.
--
-- sqlite.py splits this file on every semicolon and runs the pieces in its BEGIN IMMEDIATE
-- transaction, so no semicolon may appear inside a comment or a string literal.
-- The CHECK on jobs.state lists eif_exec.events.JobState, and the one on defects.kind
-- DefectKind (the tests compare them).

CREATE TABLE IF NOT EXISTS jobs (
    id              TEXT PRIMARY KEY,
    state           TEXT NOT NULL CHECK (state IN ('queued', 'running', 'paused', 'completed', 'failed', 'cancelled', 'interrupted')),
    plan            TEXT NOT NULL,
    source_format   TEXT NOT NULL,
    options_json    TEXT NOT NULL,
    cell            TEXT,
    created_ns      INTEGER NOT NULL,
    updated_ns      INTEGER NOT NULL,
    started_ns      INTEGER,
    finished_ns     INTEGER,
    queue_pos       INTEGER,
    steps_total     INTEGER NOT NULL CHECK (steps_total >= 0),
    bricks_total    INTEGER NOT NULL CHECK (bricks_total >= 0),
    bricks_done     INTEGER NOT NULL DEFAULT 0,
    cursor          INTEGER NOT NULL DEFAULT 0 CHECK (cursor >= 0),
    current_step    TEXT,
    current_step_ns INTEGER,
    reason          TEXT,
    error           TEXT,
    servo_iterations INTEGER NOT NULL DEFAULT 0,
    defects_json    TEXT NOT NULL DEFAULT '{}',
    for_cell        TEXT,
    worker          TEXT,
    control         TEXT CHECK (control IN ('pause', 'resume', 'cancel')),
    priority        INTEGER NOT NULL DEFAULT 0,
    CHECK ((state = 'queued') = (queue_pos IS NOT NULL))
);
CREATE INDEX IF NOT EXISTS jobs_by_created ON jobs (created_ns);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state);
CREATE INDEX IF NOT EXISTS jobs_in_queue ON jobs (queue_pos) WHERE queue_pos IS NOT NULL;

-- apart from jobs: SQLite rewrites a whole row (overflow pages too) on every UPDATE, and
-- the job row is updated by every event
CREATE TABLE IF NOT EXISTS job_texts (
    job_id       TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    source_text  TEXT NOT NULL,
    program_json TEXT NOT NULL
);

CREATE TABLE IF NOT EXISTS events (
    job_id  TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    seq     INTEGER NOT NULL CHECK (seq >= 1),
    t_ns    INTEGER NOT NULL,
    kind    TEXT NOT NULL,
    json    TEXT NOT NULL,
    PRIMARY KEY (job_id, seq)
) WITHOUT ROWID;  -- one b-tree, not a table and an index: fewer pages written per event

CREATE TABLE IF NOT EXISTS steps (
    job_id      TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    seq         INTEGER NOT NULL,
    step_id     TEXT NOT NULL,
    step_index  INTEGER NOT NULL CHECK (step_index >= 0),
    kind        TEXT NOT NULL CHECK (kind IN ('peek', 'pick', 'place', 'inspect')),
    brick       TEXT NOT NULL,
    ok          INTEGER NOT NULL CHECK (ok IN (0, 1)),
    iterations  INTEGER NOT NULL CHECK (iterations >= 0),
    duration_s  REAL NOT NULL CHECK (duration_s >= 0),
    offset_json TEXT,
    site        TEXT,
    site_offset_json TEXT,
    measured_json TEXT NOT NULL,
    error       TEXT,
    started_ns  INTEGER,
    finished_ns INTEGER NOT NULL,
    PRIMARY KEY (job_id, seq)
) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS steps_placed ON steps (job_id, brick) WHERE kind = 'place' AND ok = 1;

CREATE TABLE IF NOT EXISTS offsets (
    job_id  TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    site    TEXT NOT NULL,
    x_mm    REAL NOT NULL,
    y_mm    REAL NOT NULL,
    yaw_deg REAL NOT NULL,
    step_id TEXT NOT NULL,
    seq     INTEGER NOT NULL,
    t_ns    INTEGER NOT NULL,
    PRIMARY KEY (job_id, site)
) WITHOUT ROWID;

CREATE TABLE IF NOT EXISTS defects (
    id          TEXT PRIMARY KEY,
    job_id      TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    seq         INTEGER NOT NULL,
    t_ns        INTEGER NOT NULL,
    kind        TEXT NOT NULL CHECK (kind IN ('loose', 'misplaced', 'pick_failed', 'place_failed')),
    brick       TEXT NOT NULL,
    step_id     TEXT NOT NULL,
    values_json TEXT NOT NULL,
    action      TEXT NOT NULL,
    message     TEXT NOT NULL,
    plan        TEXT NOT NULL,
    has_frame   INTEGER NOT NULL CHECK (has_frame IN (0, 1))
);
CREATE INDEX IF NOT EXISTS defects_by_time ON defects (t_ns);
CREATE INDEX IF NOT EXISTS defects_by_job ON defects (job_id, t_ns);
CREATE INDEX IF NOT EXISTS defects_by_kind ON defects (kind, t_ns);
CREATE INDEX IF NOT EXISTS defects_by_plan ON defects (plan, t_ns);

CREATE TABLE IF NOT EXISTS defect_frames (
    defect_id TEXT PRIMARY KEY REFERENCES defects (id) ON DELETE CASCADE,
    jpeg      BLOB NOT NULL
);

-- the cells whose workers share this store: what each last said and when (version 2)
CREATE TABLE IF NOT EXISTS cells (
    name         TEXT PRIMARY KEY,
    worker       TEXT NOT NULL,
    state        TEXT NOT NULL,
    job_id       TEXT,
    started_ns   INTEGER NOT NULL,
    last_seen_ns INTEGER NOT NULL,
    lease_until_ns INTEGER NOT NULL DEFAULT 0,
    token        INTEGER NOT NULL DEFAULT 0
);

-- the audit log and the notification deliveries (version 4)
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
