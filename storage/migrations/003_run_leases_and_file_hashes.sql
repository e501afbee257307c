-- Catalog schema version 3 (issue 13): who runs a calibration, and until when its lease holds;
-- the SHA-256 of each stored trial file, so `magcal store check` can tell a damaged file.

ALTER TABLE calibration_runs ADD COLUMN owner_host VARCHAR;          -- host of the process running it
ALTER TABLE calibration_runs ADD COLUMN owner_pid INTEGER;           -- its process id on that host
ALTER TABLE calibration_runs ADD COLUMN lease_expires_at TIMESTAMP;  -- renewed while the process lives
ALTER TABLE trials ADD COLUMN file_sha256 VARCHAR;                   -- of part-0.parquet as stored (NULL: older)
