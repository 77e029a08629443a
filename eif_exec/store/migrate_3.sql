-- Version 2 to 3: a cell's lease (until when its worker holds it, by the database's clock)
-- and its fencing token (one more at each acquisition: every write of a job's progress by
-- a worker checks it). Split on semicolons as schema.sql is.

ALTER TABLE cells ADD COLUMN lease_until_ns INTEGER NOT NULL DEFAULT 0;
ALTER TABLE cells ADD COLUMN token INTEGER NOT NULL DEFAULT 0
