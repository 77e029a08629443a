-- Version 1 to 2: a cell's lease (until when its worker holds it, by the server's clock)
-- and its fencing token (one more at each acquisition: every write of a job's progress by
-- a worker checks it). Split on semicolons as postgres_schema.sql is.

ALTER TABLE cells ADD COLUMN IF NOT EXISTS lease_until_ns BIGINT NOT NULL DEFAULT 0;
ALTER TABLE cells ADD COLUMN IF NOT EXISTS token BIGINT NOT NULL DEFAULT 0
